"""A non-editable install works outside the repository (issue 7, item 3).

The slow test builds the wheel from a copy of the sources, installs it into a
fresh venv (its dependencies as pip finds them: its cache, the machine's
index, PyPI) and runs a campaign from a working directory outside the repo:
the shipped moulds and campaigns come from the package, the default FMU is
built into the user cache, the run goes to ``./runs``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
#: what a wheel is built from: pyproject.toml's inputs (everything else stays behind)
SOURCES = ("pyproject.toml", "README.md", "ilc", "campaigns", "modelica")


def test_every_package_of_ilc_is_listed_in_pyproject():
    """The packages are listed by hand (the mapped ilc.shipped.* folders defeat a finder):
    a new subpackage that is not listed would be missing from the wheel."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "ilc").rglob("__init__.py")}
    assert found - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"
    mapped = PYPROJECT["tool"]["setuptools"]["package-dir"]
    assert mapped == {"ilc.shipped.campaigns": "campaigns", "ilc.shipped.modelica": "modelica"}
    assert listed - found == set(mapped)


def _shipped(rel: str, pattern: str) -> bool:
    """Whether setuptools' package-data ``pattern`` takes the file ``rel`` (``**/`` = any folder)."""
    from fnmatch import fnmatch

    if pattern.startswith("**/"):
        return fnmatch(rel.rsplit("/", 1)[-1], pattern[3:])
    return rel.count("/") == pattern.count("/") and fnmatch(rel, pattern)


def test_every_shipped_file_is_package_data():
    """Every file of campaigns/ and modelica/ goes into the wheel: a new mould, sweep or
    Modelica class that no glob takes would be missing from an installed package."""
    data = PYPROJECT["tool"]["setuptools"]["package-data"]
    for package, folder in PYPROJECT["tool"]["setuptools"]["package-dir"].items():
        files = [p.relative_to(ROOT / folder).as_posix() for p in (ROOT / folder).rglob("*") if p.is_file()]
        missed = [f for f in files if not any(_shipped(f, g) for g in data[package])]
        assert files and not missed, f"{folder}/: not in package-data {data[package]}: {missed}"


def _run(cmd, cwd, env, timeout=900) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r


SHORT = """
    # written by the user, beside nothing: the mould comes from the installed package
    name: short
    trajectories:
      duration: 1.6 s
      x: {start: 0 mm, segments: [{ramp: 55 mm/s, until: 1.6 s}], smooth: 50 ms}
      p: {start: 77 bar, steps: [{t: 1.38 s, value: 96 bar}], rise: 80 ms}
    ilc: {cycles: 2}
    expect: {no_failed_trial: true}
"""


def _sources_copied(tmp_path):
    """The repository's sources copied to tmp_path/src, the folders the wheel tests use, and an
    environment without this venv's paths whose user cache is the test's own."""
    src, dist, venv, work, cache = (tmp_path / d for d in ("src", "dist", "venv", "work", "cache"))
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
        else:
            shutil.copy2(ROOT / name, src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["XDG_CACHE_HOME"] = str(cache)          # the user cache of this test only
    return src, dist, venv, work, cache, env


@pytest.mark.slow
def test_the_wheel_installed_in_a_fresh_venv_runs_a_campaign_outside_the_repo(tmp_path):
    src, dist, venv, work, cache, env = _sources_copied(tmp_path)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", dist, src], tmp_path, env)
    [wheel] = dist.glob("ilc-*.whl")
    _run([sys.executable, "-m", "venv", venv], tmp_path, env)     # fresh: no site packages
    _run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", wheel], tmp_path, env)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    work.mkdir()
    ilc = venv / "bin" / "ilc"

    # the package that runs is the installed one, with its shipped data
    r = _run([venv / "bin" / "python", "-c", "import json, ilc, ilc.paths as p; print(json.dumps("
              "[ilc.__file__, p.SOURCE_TREE, str(p.CAMPAIGNS), str(p.DEFAULT_FMU)]))"], work, env)
    module, source_tree, campaigns, fmu = json.loads(r.stdout)
    assert Path(module).is_relative_to(venv) and source_tree is False
    assert Path(campaigns).is_relative_to(venv) and Path(fmu).parent == cache / "ilc" / "fmus"

    # the shipped campaigns, moulds and sweeps, copied to edit; checked without the FMU
    _run([ilc, "campaigns", "--copy", "mine"], work, env)
    for sub in ("", "moulds", "sweeps"):
        assert {p.name for p in (work / "mine" / sub).glob("*.yaml")} == \
            {p.name for p in (ROOT / "campaigns" / sub).glob("*.yaml")}, sub
    assert (work / "mine" / "moulds" / "technical_part.yaml").read_bytes() == \
        (ROOT / "campaigns" / "moulds" / "technical_part.yaml").read_bytes()
    assert "make fmu" not in (work / "mine" / "paper.yaml").read_text()    # comments that fit a tool install
    _run([ilc, "validate", "--no-fmu", "mine/thin_wall.yaml"], work, env)
    _run([ilc, "validate", "--no-fmu", "mine/sweeps/robustness_small.yaml"], work, env)

    # a campaign of the user's own: the FMU is built into the cache, the run goes to ./runs
    (work / "short.yaml").write_text(textwrap.dedent(SHORT).lstrip())
    r = _run([ilc, "run", "short.yaml", "--quiet", "--junit", "short.xml"], work, env)
    assert Path(fmu).is_file() and list((cache / "ilc").glob("kernel-*.so"))
    [run_dir] = (work / "runs" / "short").iterdir()
    assert (run_dir / "summary.csv").read_text().count("\n") == 3       # header + 2 cycles
    assert (run_dir / "report.html").is_file() and f"report: {run_dir / 'report.html'}" in r.stdout
    suite = ET.parse(work / "short.xml").getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures")) == ("2", "0")

    # the shipped model as `ilc inspect default` shows it: a plant: block that says `fmu: default`
    r = _run([ilc, "inspect", "default"], work, env)
    assert "  fmu: default" in r.stdout and "relative to the campaign" not in r.stdout
    assert "der(ram.x)" not in r.stdout and "Bulk modulus of the melt" in r.stdout

    # the Python API of the installed package, in memory: the same FMU, nothing built again
    r = _run([venv / "bin" / "python", "-c", "import ilc; r = ilc.run('short.yaml', cycles=1); "
              "print(len(r.summary), r.run_dir, r.campaign.mould.source)"], work, env)
    n, run_dir, mould = r.stdout.split()
    assert (n, run_dir) == ("1", "None") and Path(mould).is_relative_to(venv)


def _requirements(text: str) -> dict[str, str]:
    """``name -> version`` of the exact pins of a constraints file (names lower-case)."""
    out = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            out[name.strip().lower()] = version.strip()
    return out


def _lower_bounds() -> dict[str, str]:
    import re

    out = {}
    for req in PYPROJECT["project"]["dependencies"]:
        m = re.fullmatch(r"([A-Za-z0-9_.-]+)\s*>=\s*([^,]+)(,.*)?", req)
        assert m, f"pyproject.toml: {req!r}: expected a range with a lower bound (name>=X[,<Y])"
        out[m.group(1).lower()] = m.group(2).strip()
    return out


def test_dependencies_are_ranges_and_the_constraints_files_agree_with_them():
    """pyproject.toml declares ranges; constraints-lowest.txt is exactly their lower bounds (so the
    slow test below installs what we claim to support), constraints.txt pins versions inside them."""
    from packaging.specifiers import SpecifierSet

    from packaging.version import Version

    lowest = {k: Version(v) for k, v in _requirements((ROOT / "constraints-lowest.txt").read_text()).items()}
    assert lowest == {k: Version(v) for k, v in _lower_bounds().items()}
    exact = _requirements((ROOT / "constraints.txt").read_text())
    for req in PYPROJECT["project"]["dependencies"] + PYPROJECT["project"]["optional-dependencies"]["test"]:
        name, spec = req.split(">=", 1)[0].strip().lower(), ">=" + req.split(">=", 1)[1]
        assert name in exact, f"constraints.txt lacks {name}"
        assert exact[name] in SpecifierSet(spec), f"constraints.txt: {name}=={exact[name]} is outside {spec}"
    assert "-c constraints.txt" in (ROOT / "Makefile").read_text()


@pytest.mark.slow
def test_the_wheel_runs_a_campaign_with_the_lowest_supported_versions(tmp_path):
    """The lower bounds of pyproject.toml, installed exactly (constraints-lowest.txt), run a campaign."""
    src, dist, venv, work, cache, env = _sources_copied(tmp_path)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", dist, src], tmp_path, env)
    [wheel] = dist.glob("ilc-*.whl")
    _run([sys.executable, "-m", "venv", venv], tmp_path, env)
    _run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", "-c", ROOT / "constraints-lowest.txt",
          wheel], tmp_path, env, timeout=1800)
    r = _run([venv / "bin" / "python", "-m", "pip", "freeze"], tmp_path, env)
    installed = {k.lower(): v for k, v in _requirements(r.stdout).items()}
    from packaging.version import Version

    for name, version in _lower_bounds().items():
        assert name in installed and Version(installed[name]) == Version(version), \
            f"{name}: installed {installed.get(name)}, lowest is {version}"
    work.mkdir()
    (work / "short.yaml").write_text(textwrap.dedent(SHORT).lstrip())
    _run([venv / "bin" / "ilc", "run", "short.yaml", "--quiet", "--junit", "short.xml"], work, env)
    suite = ET.parse(work / "short.xml").getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("2", "0", "0")
    [run_dir] = (work / "runs" / "short").iterdir()
    assert (run_dir / "summary.csv").read_text().count("\n") == 3 and (run_dir / "report.html").is_file()
