"""The Modelica subset the exporter accepts, checked on the source text.

pymoca either fails with an unhelpful message or, worse, translates some
constructs silently wrong (see ``fmus/README.md``).  So before
pymoca sees a file, every ``.mo`` file is scanned, with comments and string
literals blanked out (line numbers kept), for constructs outside the subset.
Each hit is reported with ``file:line``, the construct and a fix.

Rejected here:

* discrete-time and event constructs: ``when``, ``pre``, ``reinit``,
  ``edge``, ``change``, ``sample``, ``initial()``, ``terminal()`` -- the
  exported FMU has no event handling;
* ``initial equation`` / ``initial algorithm`` -- pymoca keeps them but the
  explicit-ODE route would drop them; use ``start`` + ``fixed=true``;
* ``assert`` and ``terminate`` -- pymoca cannot translate them;
* ``inner`` / ``outer`` -- not flattened by pymoca;
* references to the Modelica Standard Library (``Modelica.``) -- it is not
  available here and pymoca could not flatten it;
* a record bound by its constructor (``parameter R P = R(k=3)``) -- pymoca
  keeps the record's defaults without a word;
* short-class connectors (``connector X = input Real``) used in
  ``connect()`` -- pymoca cannot connect them; use a long connector
  (``connector X input Real v; end X;``);
* in the exported model itself, ``input``/``output`` declared with a derived
  type (``input Units.Speed u``) -- pymoca 0.12 drops the causality without a
  word, so the FMU would lose that input or output; write ``input Real
  u(unit=...)`` (inside components the prefix only documents intent, so it
  is left alone there);
* a modifier whose value is the modified name itself (``drive(T = T)``) --
  pymoca 0.12 resolves the right-hand side inside the component, binding
  ``drive.T`` to itself; rename the outer variable.
"""

from __future__ import annotations

import re
from pathlib import Path

from ilc.errors import ModelicaError

_COMMENT_OR_STRING = re.compile(r'//[^\n]*|/\*.*?\*/|"(?:\\.|[^"\\])*"', re.DOTALL)

# (pattern, construct, fix); patterns run on blanked text, so words inside
# comments and descriptions never match.
_UNSUPPORTED = [
    (r"(?<!end )\bwhen\b", "when-clause", "the FMU has no events; write the behaviour as a smooth equation"),
    (r"\bpre\s*\(", "pre()", "the FMU has no discrete states"),
    (r"\breinit\s*\(", "reinit()", "the FMU has no events"),
    (r"\bedge\s*\(", "edge()", "the FMU has no discrete states"),
    (r"\bchange\s*\(", "change()", "the FMU has no discrete states"),
    (r"\bsample\s*\(", "sample()", "the FMU has no clocks or time events"),
    (r"\binitial\s*\(\s*\)", "initial()", "the FMU has no events"),
    (r"\bterminal\s*\(\s*\)", "terminal()", "the FMU has no events"),
    (r"\binitial\s+(equation|algorithm)\b", "initial equation/algorithm section",
     "give initial values as start=... with fixed=true"),
    (r"\bassert\s*\(", "assert()", "check the condition in Python after simulation"),
    (r"\bterminate\s*\(", "terminate()", "stop the simulation from Python"),
    (r"\binner\b", "inner", "pass the shared quantity as a parameter or connector"),
    (r"\bouter\b", "outer", "pass the shared quantity as a parameter or connector"),
    (r"(?<![\w.])Modelica\s*\.", "a Modelica Standard Library reference",
     "the MSL is not available to the exporter; define the class in the package"),
]

_ANNOTATION = re.compile(r"\bannotation\s*\(")
_RECORD_DEF = re.compile(r"\brecord\s+(\w+)")
_SHORT_CONNECTOR = re.compile(r"\bconnector\s+(\w+)\s*=")
_DERIVED_CAUSALITY = re.compile(r"\b(input|output)\s+(?!(?:Real|Integer|Boolean|String)\b)([A-Za-z_][\w.]*)\s+(\w+)")
_SAME_NAME_MODIFIER = re.compile(r"\b(\w+)\s*\(([^;()]*?[(,]?\s*)?\b(\w+)\s*=\s*\3\s*[,)]")
_CONNECT = re.compile(r"\bconnect\s*\(\s*([\w.\[\]]+)\s*,\s*([\w.\[\]]+)\s*\)")


def blank_comments_and_strings(text: str) -> str:
    """``text`` with comments and string literals replaced by spaces, newlines kept."""
    return _COMMENT_OR_STRING.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), text)


def _blank_annotations(text: str) -> str:
    """Blank ``annotation(...)`` blocks: graphics there never reach the equations."""
    out = list(text)
    for m in _ANNOTATION.finditer(text):
        depth, i = 0, m.end() - 1
        while i < len(text):
            if text[i] == "(":
                depth += 1
            elif text[i] == ")":
                depth -= 1
                if depth == 0:
                    break
            i += 1
        for j in range(m.start(), min(i + 1, len(text))):
            if out[j] != "\n":
                out[j] = " "
    return "".join(out)


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def check_subset(files: list[Path], model_name: str | None = None) -> None:
    """Raise :class:`ModelicaError` listing every construct outside the subset.

    ``model_name`` (the model to export) selects the file whose declarations
    become the FMU's interface, for the derived-type causality check.

    All files are scanned before raising so that one run reports every
    problem.
    """
    texts = {f: _blank_annotations(blank_comments_and_strings(f.read_text(encoding="utf-8")))
             for f in files}
    problems: list[str] = []
    for f, text in texts.items():
        for pattern, construct, fix in _UNSUPPORTED:
            for m in re.finditer(pattern, text):
                problems.append(f"{f}:{_line_of(text, m.start())}: {construct} is not supported "
                                f"by the FMU exporter ({fix})")

    last = model_name.split(".")[-1] if model_name else None
    top = re.compile(r"\b(?:model|block|class)\s+" + re.escape(last) + r"\b") if last else None
    for f, text in texts.items():
        for m in (_DERIVED_CAUSALITY.finditer(text) if top is not None and top.search(text) else ()):
            problems.append(
                f"{f}:{_line_of(text, m.start())}: {m.group(1)} '{m.group(3)}' is declared with the "
                f"derived type {m.group(2)}; pymoca 0.12 silently drops its {m.group(1)} causality. "
                f"Declare it as '{m.group(1)} Real {m.group(3)}(unit=...)'")
    for f, text in texts.items():
        for m in _SAME_NAME_MODIFIER.finditer(text):
            comp, name = m.group(1), m.group(3)
            if comp in ("annotation", "der", "connect"):
                continue
            problems.append(
                f"{f}:{_line_of(text, m.start())}: modifier {comp}({name} = {name}) binds {comp}.{name} "
                f"to itself in pymoca 0.12 (it resolves the right-hand side inside {comp}); "
                f"rename the outer '{name}', e.g. {comp}({name} = {name}_{comp})")

    records = {name for text in texts.values() for name in _RECORD_DEF.findall(text)}
    short_connectors = {name for text in texts.values() for name in _SHORT_CONNECTOR.findall(text)}
    for f, text in texts.items():
        for name in sorted(records):
            # `R P = R(...)` or `Pkg.R P(...) = Pkg.R(...)`: a record-typed
            # component bound to a call of a record constructor.
            decl = re.compile(r"\b[\w.]*\b" + r"\s+(\w+)\s*(?:\([^;]*?\))?\s*=\s*(?:[\w.]*\.)?"
                              + re.escape(name) + r"\s*\(")
            for m in decl.finditer(text):
                problems.append(
                    f"{f}:{_line_of(text, m.start())}: record '{m.group(1)}' is bound by the "
                    f"record constructor {name}(...); pymoca would silently keep the record's "
                    f"defaults. Write a modifier instead: {name} {m.group(1)}(field=value)")
    # Component names declared with a short-class connector type, in any file
    # (the connect() usually sits in another file than the declaration).
    short_comps = {c for text in texts.values() for n in short_connectors
                   for c in re.findall(r"(?<![\w.])" + re.escape(n) + r"\s+(\w+)", text)}
    for f, text in texts.items():
        for m in _CONNECT.finditer(text):
            for arg in m.groups():
                if arg.split(".")[-1].split("[")[0] in short_comps:
                    problems.append(
                        f"{f}:{_line_of(text, m.start())}: connect() of '{arg}', whose type "
                        f"is a short-class connector ({', '.join(sorted(short_connectors))}); "
                        f"pymoca cannot connect these. Declare the connector as "
                        f"'connector X input Real v; end X;'")
    if problems:
        n = len(problems)
        raise ModelicaError(f"{n} unsupported construct{'s' if n != 1 else ''} in the Modelica "
                            "source:\n" + "\n".join(f"  * {p}" for p in problems))
