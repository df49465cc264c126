"""Modelica source → pymoca model (implicit DAE in casadi MX).

A *source* is either one ``.mo`` file or a package directory laid out as in
the Modelica Standard Library (``package.mo`` + ``package.order``, one class
per file, sub-packages in sub-folders).  Every ``.mo`` file is parsed on its
own, so a syntax error names its file and line, and the parsed trees are
merged through their ``within`` clauses.

pymoca 0.12 needs a few shims to work with casadi 3.8 (installed once, by
:func:`_install_pymoca_shims`; they only *add* names casadi lacks):

* ``MX.__div__``: pymoca maps ``/`` to it; casadi 3.8 only has ``__truediv__``;
* ``noEvent``, ``smooth``, ``homotopy``, ``atan2``: pymoca calls a Modelica
  built-in ``f(a)`` / ``f(a, b)`` as the MX method ``a.f()`` / ``a.f(b)``
  when one exists, so registering them as methods is enough;
* ``semiLinear`` has three arguments, so it goes through pymoca's function
  lookup: it is added as a Modelica function to the tree;
* user functions: pymoca names the casadi Function after the dotted
  Modelica name (``Pkg.f``), which casadi rejects; names are sanitised on
  the flattened tree before code generation.
"""

from __future__ import annotations

import logging
from pathlib import Path

import casadi as ca

from ilc.errors import ModelicaError

from .subset import check_subset

#: pymoca options: scalarise arrays and expand to plain MX so that the DAE
#: is a flat list of scalar residuals (``fmus/README.md``, "Traps handled").
PYMOCA_OPTIONS = {"expand_vectors": True, "expand_mx": True, "check_balanced": True}

_SEMILINEAR = """
function semiLinear "Modelica built-in semiLinear(x, k_pos, k_neg), as a function"
  input Real x;
  input Real k_pos;
  input Real k_neg;
  output Real y;
algorithm
  y := if x >= 0 then k_pos*x else k_neg*x;
end semiLinear;
"""


def _install_pymoca_shims() -> None:
    """Add the MX methods pymoca 0.12 expects; idempotent, never overrides."""
    shims = {
        "__div__": ca.MX.__truediv__,
        "noEvent": lambda self: self,
        # smooth(order, expr): pymoca calls order.smooth(expr)
        "smooth": lambda self, expr: expr,
        # homotopy(actual, simplified): the FMU always uses the actual model
        "homotopy": lambda self, simplified: self,
        "atan2": lambda self, other: ca.atan2(self, other),
    }
    for name, fn in shims.items():
        if not hasattr(ca.MX, name):
            setattr(ca.MX, name, fn)


def source_files(source: Path) -> list[Path]:
    """The Modelica files of ``source`` (a ``.mo`` file or a package directory), sorted."""
    source = Path(source)
    if source.is_file():
        if source.suffix != ".mo":
            raise ModelicaError(f"{source}: expected a .mo file or a package directory, "
                                f"found a '{source.suffix}' file")
        return [source]
    if not source.is_dir():
        raise ModelicaError(f"{source}: no such Modelica file or package directory")
    files = sorted(p for p in source.rglob("*.mo") if p.is_file())
    if not files:
        raise ModelicaError(f"{source}: the directory holds no .mo files")
    return files


def _parse_file(path: Path):
    from pymoca import parser  # slow import (ANTLR), only when building

    text = path.read_text(encoding="utf-8")
    try:
        return parser.parse(text)
    except parser.ModelicaSyntaxError as exc:
        line, col = exc.lineno, (exc.offset or 0)
        shown = text.splitlines()[line - 1].strip() if line and line <= len(text.splitlines()) else ""
        raise ModelicaError(f"{path}:{line}:{col}: Modelica syntax error: {exc.msg} "
                            f"(in: {shown!r})") from exc


def load_tree(source: Path, model_name: str | None = None):
    """Parse every file of ``source`` and merge them into one pymoca AST tree."""
    _install_pymoca_shims()
    from pymoca import parser

    files = source_files(source)
    check_subset(files, model_name)
    # Merge through each file's `within` clause, as pymoca's own loader does.
    tree = parser.parse(_SEMILINEAR)
    for path in files:
        tree.extend(_parse_file(path))
    return tree


def _literal(attribute) -> str | None:
    """A string attribute (``unit``, ``displayUnit``) as written, or None if absent or empty."""
    value = getattr(attribute, "value", attribute)
    return value.strip('"') or None if isinstance(value, str) else None


def variable_units(flat, model_name: str) -> dict[str, tuple[str, str | None]]:
    """``{flattened name: (unit, displayUnit or None)}`` of every variable that declares a unit.

    Flattening applies the types' modifiers (``Units.Pressure`` is
    ``Real(unit="Pa", displayUnit="bar")``), so each symbol carries its own.
    """
    units = {"time": ("s", None)}
    for name, symbol in flat.classes[model_name].symbols.items():
        unit = _literal(symbol.unit)
        if unit:
            units[name] = (unit, _literal(symbol.displayUnit))
    return units


def variable_descriptions(tree, flat, model_name: str) -> dict[str, str]:
    """``{flattened name: description string}`` of every variable that has one.

    pymoca's flattening keeps the description strings of the top-level
    model's own variables only, so those of components (``mould.K_melt``,
    ``"Bulk modulus of the melt ..."``) are read from the component classes
    of the unflattened ``tree``, their type names resolved as Modelica
    looks them up (from the enclosing package outwards).
    """
    classes: dict[str, object] = {}

    def index(node, prefix: str) -> None:
        for name, cls in getattr(node, "classes", {}).items():
            full = f"{prefix}.{name}" if prefix else name
            classes[full] = cls
            index(cls, full)

    index(tree, "")

    def lookup(type_name: str, scope: str):
        parts = scope.split(".")
        for i in range(len(parts), -1, -1):
            full = ".".join(parts[:i] + [type_name])
            if full in classes:
                return full
        return None

    out: dict[str, str] = {}

    def walk(class_name: str, prefix: str, depth: int = 0) -> None:
        cls = classes.get(class_name)
        if cls is None or depth > 20:
            return
        scope = class_name.rsplit(".", 1)[0] if "." in class_name else ""
        for name, sym in getattr(cls, "symbols", {}).items():
            text = (getattr(sym, "comment", "") or "").strip().strip('"')
            if text:
                out.setdefault(prefix + name, text)
            type_name = str(getattr(sym, "type", "") or "")     # a ComponentRef prints dotted
            target = lookup(type_name, scope) if type_name else None
            if target is not None and getattr(classes[target], "type", "") not in ("type", "function"):
                walk(target, f"{prefix}{name}.", depth + 1)

    walk(model_name, "")
    for name, symbol in flat.classes[model_name].symbols.items():
        text = (getattr(symbol, "comment", "") or "").strip().strip('"')
        if text:
            out.setdefault(name, text)
    return out


def generate(source: Path, model_name: str):
    """The pymoca casadi model of ``model_name`` in ``source``, and the units and descriptions of its variables.

    Returns ``(model, units, descriptions)``, as :func:`variable_units` and :func:`variable_descriptions`.  Any
    failure inside pymoca becomes a :class:`ModelicaError` naming the
    model, since pymoca raises bare exceptions and ``KeyError`` for an
    unknown class.
    """
    from pymoca import ast
    from pymoca.backends.casadi.generator import Generator
    from pymoca.backends.casadi._options import _merge_default_options
    from pymoca.backends.casadi.generator import GeneratorWalker
    from pymoca.tree import ModelicaError as PymocaError
    from pymoca.tree import flatten

    tree = load_tree(Path(source), model_name)
    options = _merge_default_options(dict(PYMOCA_OPTIONS))
    # pymoca logs "not balanced" as a warning; we check structure ourselves.
    logging.getLogger("pymoca").setLevel(logging.ERROR)
    try:
        flat = flatten(tree, ast.ComponentRef.from_string(model_name))
    except PymocaError as exc:
        raise ModelicaError(f"{source}: cannot flatten model '{model_name}': {exc} "
                            f"(give the full dotted name, e.g. Package.Model)") from exc
    except Exception as exc:  # pymoca raises bare Exception; re-raise it as ours
        raise ModelicaError(f"{source}: pymoca cannot flatten '{model_name}': "
                            f"{type(exc).__name__}: {exc}") from exc
    units = variable_units(flat, model_name)
    descriptions = variable_descriptions(tree, flat, model_name)
    for cls in flat.classes.values():
        if cls.type == "function":
            cls.name = cls.name.replace(".", "_")
    try:
        gen = Generator(flat, model_name, options)
        GeneratorWalker().walk(gen, flat)
        model = gen.model
        model.simplify(options)
    except Exception as exc:  # pymoca raises bare Exception/AssertionError
        raise ModelicaError(f"{source}: pymoca cannot translate '{model_name}': "
                            f"{type(exc).__name__}: {exc}") from exc
    return model, units, descriptions
