"""The package's layering: no module imports one above it in the data flow.

The flow, bottom to top (a package or base module may import from its own
layer or below): the base modules, the exporter, the plant (what an FMU is
and how it is stepped), what a campaign says, one closed-loop trial, its
linearisation, the update along it and the learning policy, a run and its storage,
and the faces of it all (figures and reports, sweeps, the API and the CLI).
"""

from __future__ import annotations

import ast
from pathlib import Path

ILC = Path(__file__).resolve().parents[1] / "ilc"

LAYERS = [
    ["errors", "units", "paths", "shipped", "memory"],
    ["export"],
    ["plant"],
    ["campaign"],
    ["loop"],
    ["linear"],             # the closed loop linearised along a trial
    ["update"],             # the norm-optimal step along a linearisation
    ["learning"],
    ["runs", "machine"],     # machine: a plant the runner drives, and the virtual machine it simulates
    ["report"],
    ["api", "sweep"],
    ["cli"],
]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _top(module: str) -> str:
    return module.split(".")[1] if module.startswith("ilc.") else ""


def _imports(path: Path, package: str) -> set[str]:
    """The ``ilc`` modules (first component below ``ilc``) that ``path`` imports, anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {_top(a.name) for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the importing module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
                if mod == "ilc":
                    out |= {a.name for a in node.names}
                else:
                    out.add(_top(mod))
            elif node.module == "ilc":
                out |= {a.name for a in node.names}
            elif node.module:
                out.add(_top(node.module))
    return {m for m in out if m and m != "__version__"}


def test_the_import_reader_sees_absolute_relative_and_local_imports():
    # runner: absolute imports; plots: relative ones; cli: imports inside functions
    assert {"learning", "loop", "plant"} <= _imports(ILC / "runs" / "runner.py", "ilc.runs")
    assert {"runs", "loop", "errors"} <= _imports(ILC / "report" / "figures.py", "ilc.report")
    assert {"report", "runs"} <= _imports(ILC / "cli.py", "ilc")
    assert "plant" in _imports(ILC / "campaign" / "checks.py", "ilc.campaign")


def test_every_module_has_a_layer():
    modules = {p.stem if p.parent == ILC else p.relative_to(ILC).parts[0]
               for p in ILC.rglob("*.py") if p.stem != "__init__" or p.parent != ILC}
    modules.discard("__main__")
    missing = sorted(modules - set(RANK))
    assert not missing, f"modules without a layer in tests/test_layers.py: {missing}"


def test_no_module_imports_one_above_it():
    wrong = []
    for path in ILC.rglob("*.py"):
        rel = path.relative_to(ILC)
        if rel == Path("__init__.py"):
            continue  # the package's lazy public names point anywhere by design
        me = rel.parts[0].removesuffix(".py")
        for other in _imports(path, ".".join(["ilc", *rel.parts[:-1]])):
            if other == me or other not in RANK:
                continue
            if RANK[other] > RANK[me]:
                wrong.append(f"ilc/{rel} ({me}, layer {RANK[me]}) imports {other} (layer {RANK[other]})")
    assert not wrong, "\n".join(wrong)
