"""Campaign files as YAML with line numbers, ``extends`` chains and deep merges.

Each file is composed once with PyYAML and every key path is mapped to the
line of its key; when files are merged (``extends``, overrides) each path
keeps the location of the file that defined its value, so every problem can
be reported as ``FILE:LINE: key.path: expected ..., found ...``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ilc.paths import display_path

from .quantities import show_quantity

KeyPath = tuple  # of str (mapping keys) and int (list indices)


@dataclass(frozen=True)
class Loc:
    """Where a key was written."""

    file: str           # as displayed
    line: int | None    # 1-based; None for overrides
    path: Path | None   # absolute path of the file (relative paths in it are relative to it)


def format_path(path: KeyPath) -> str:
    """``('trajectories', 'p', 'steps', 1, 't')`` → ``trajectories.p.steps[1].t``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        elif re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", str(part)):
            out += f".{part}" if out else str(part)
        else:
            out += f'["{part}"]'
    return out


class ProblemList:
    """Collects problems as ``FILE:LINE: key.path: message``, each once."""

    def __init__(self, locs: dict[KeyPath, Loc]):
        self.locs = locs
        self.items: list[str] = []
        self._order: dict[str, tuple[int, int]] = {}  # text -> (file's first appearance, line)
        self._files: dict[str, int] = {}

    def sorted(self) -> list[str]:
        """The problems by file (in the order files were read) and line."""
        return sorted(self.items, key=lambda t: self._order.get(t, (len(self._files), 0)))

    def loc(self, path: KeyPath, locs: dict | None = None) -> Loc:
        """The location of ``path``, or of its nearest ancestor that was written."""
        locs = self.locs if locs is None else locs
        p = tuple(path)
        while p and p not in locs:
            p = p[:-1]
        return locs[p]

    def add(self, path: KeyPath, msg: str, locs: dict | None = None) -> None:
        loc = self.loc(path, locs)
        where = f"{loc.file}:{loc.line}" if loc.line is not None else loc.file
        text = f"{where}: {format_path(path)}: {msg}" if path else f"{where}: {msg}"
        self._order.setdefault(text, (self._files.setdefault(loc.file, len(self._files)), loc.line or 0))
        self.raw(text)

    def raw(self, text: str, file: str | None = None, line: int = 0) -> None:
        if file is not None:
            self._order.setdefault(text, (self._files.setdefault(file, len(self._files)), line))
        if text not in self.items:
            self.items.append(text)


def _syntax_error_line(text: str, exc: yaml.MarkedYAMLError) -> tuple[int, str]:
    """The line that broke (1-based) and a note on where PyYAML noticed it.

    PyYAML marks where it *noticed* the error, which is often the next token:
    an unclosed ``{`` or quote is noticed on a later line.  The line that broke
    is where the construct it was parsing began (the context mark), or, for
    an error noticed at the very start of a line, the last line with content
    before it.
    """
    problem, context = exc.problem_mark, exc.context_mark
    if problem is None:
        return (context.line + 1 if context else 1), ""
    noticed = problem.line + 1
    if context is not None and context.line < problem.line:
        return context.line + 1, f" ({exc.context} at line {context.line + 1}, noticed at line {noticed})"
    lines = text.splitlines()
    current = lines[problem.line] if problem.line < len(lines) else ""
    if problem.column <= len(current) - len(current.lstrip()):
        prev = next((i for i in range(problem.line - 1, -1, -1)
                     if lines[i].strip() and not lines[i].lstrip().startswith("#")), None)
        if prev is not None:
            return prev + 1, f" (noticed at the start of line {noticed})"
    return noticed, ""


#: the most nodes a campaign file may stand for once its aliases (``*name``) are expanded: a real
#: campaign has a few hundred; a "billion laughs" file a few lines long stands for 10^9
MAX_EXPANDED_NODES = 100_000


def _expanded_size(root: yaml.Node, limit: int) -> int | None:
    """How many nodes ``root`` stands for with every alias expanded (counted, not expanded),
    stopping once above ``limit``; None for a recursive alias (a node that contains itself)."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        children = ([c for kv in node.value for c in kv] if isinstance(node, yaml.MappingNode) else
                    list(node.value) if isinstance(node, yaml.SequenceNode) else [])
        if done:
            on_path.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in children)
            if size[key] > limit:
                return size[key]
            continue
        if key in size:
            continue
        if key in on_path:
            return None
        on_path.add(key)
        stack.append((node, True))
        for c in children:
            if id(c) in on_path:
                return None
            if id(c) not in size:
                stack.append((c, False))
    return size[id(root)]


def read_yaml(path: Path, problems: ProblemList) -> tuple[dict, dict] | None:
    """Compose and construct one YAML file; map every key path to the line of its key."""
    display = display_path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = "no such file" if isinstance(exc, FileNotFoundError) else str(exc)
        problems.raw(f"{display}: expected a readable YAML file, found {reason}")
        return None
    loader = None
    try:
        loader = yaml.SafeLoader(text)      # checks the characters first (a NUL byte, ...)
        node = loader.get_single_node()
        if node is not None:
            n = _expanded_size(node, MAX_EXPANDED_NODES)
            if n is None or n > MAX_EXPANDED_NODES:
                found = ("an alias that contains itself" if n is None else
                         f"aliases (*name) that expand it to at least {n} nodes")
                problems.raw(f"{display}: expected a campaign of at most {MAX_EXPANDED_NODES} values with its "
                             f"aliases expanded, found {found}; write the values out, or use extends:", display, 1)
                return None
        data = loader.construct_document(node) if node is not None else None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        column = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        problems.raw(f"{display}:{line}: expected printable text, found the character #x{exc.character:04x} "
                     f"at column {column} (a NUL byte or another control character); remove it", display, line)
        return None
    except yaml.MarkedYAMLError as exc:
        line, where = _syntax_error_line(text, exc)
        problems.raw(f"{display}:{line}: expected valid YAML, found a syntax error: {exc.problem}{where}",
                     display, line)
        return None
    except yaml.YAMLError as exc:
        problems.raw(f"{display}: expected valid YAML, found {exc}")
        return None
    finally:
        if loader is not None:
            loader.dispose()
    if not isinstance(data, dict):      # its type only: a file named by mistake may hold secrets
        problems.raw(f"{display}:1: expected a mapping of keys, found {_kind(data)}")
        return None
    locs: dict[KeyPath, Loc] = {(): Loc(display, 1, path)}

    def walk(n: yaml.Node, p: KeyPath) -> None:
        if isinstance(n, yaml.MappingNode):
            seen: set[str] = set()
            for k, v in n.value:
                key = k.value if isinstance(k, yaml.ScalarNode) else None
                if key is None or key == "<<":
                    continue
                if key in seen:
                    problems.raw(f"{display}:{k.start_mark.line + 1}: {format_path(p + (key,))}: "
                                 "expected each key once, found it again (the last one would win)",
                                 display, k.start_mark.line + 1)
                seen.add(key)
                locs[p + (key,)] = Loc(display, k.start_mark.line + 1, path)
                walk(v, p + (key,))
        elif isinstance(n, yaml.SequenceNode):
            for i, item in enumerate(n.value):
                locs[p + (i,)] = Loc(display, item.start_mark.line + 1, path)
                walk(item, p + (i,))

    walk(node, ())
    return data, locs


def _kind(data: Any) -> str:
    """What a YAML document is, without its content."""
    if data is None:
        return "an empty document"
    return {str: "a text", list: "a list", int: "a number", float: "a number", bool: "a boolean"}.get(
        type(data), f"a {type(data).__name__}") + " (not a mapping)"


def _campaign_keys() -> set[str]:
    from .schema import RawCampaign      # here: schema imports from this package's leaves

    return set(RawCampaign.model_fields)


def merge_mappings(base: Any, locs: dict, over: Any, over_locs: dict, prefix: KeyPath = ()) -> Any:
    """Deep-merge ``over`` into ``base``: mappings merge, lists and scalars replace.

    A reference that changes form (a CSV table over a staircase or segments,
    or back) replaces the other: their keys do not mix; so does a plant of
    another ``kind`` (a machine over ``paper.yaml``'s FMU plant).

    ``locs`` (the locations of ``base``) is updated in place, so that every
    path keeps the location of the file that defined its value.
    """
    if isinstance(base, dict) and isinstance(over, dict) and ("csv" in base) == ("csv" in over) \
            and _same_kind(base, over, prefix):
        out = dict(base)
        for key, value in over.items():
            p = prefix + (key,)
            out[key] = merge_mappings(base[key], locs, value, over_locs, p) if key in base else \
                _replace(locs, over_locs, p, value)
            if p in over_locs:
                locs[p] = over_locs[p]
        return out
    return _replace(locs, over_locs, prefix, over)


def _same_kind(base: dict, over: dict, prefix: KeyPath) -> bool:
    """Whether ``over`` keeps ``base``'s ``kind`` (a plant without one is an FMU's)."""
    if "kind" not in over:
        return True
    default = "fmu" if prefix == ("plant",) else None
    return base.get("kind", default) == over["kind"]


def _replace(locs: dict, over_locs: dict, prefix: KeyPath, value: Any) -> Any:
    """``value`` replaces whatever was at ``prefix``: so do its locations."""
    n = len(prefix)
    for p in [p for p in locs if len(p) > n and p[:n] == prefix]:
        del locs[p]
    locs.update({p: loc for p, loc in over_locs.items() if len(p) >= n and p[:n] == prefix})
    return value


def _override_locs(data: Any, p: KeyPath = ()) -> dict:
    """Locations for overrides given in Python: no file, no line."""
    out = {p: Loc("overrides", None, None)} if p else {}
    if isinstance(data, dict):
        for k, v in data.items():
            out.update(_override_locs(v, p + (k,)))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out.update(_override_locs(v, p + (i,)))
    return out


def load_chain(path: Path, problems: ProblemList, chain: list[Path]) -> tuple[dict, dict] | None:
    """A campaign file with the files it ``extends`` merged under it (nearest file wins)."""
    read = read_yaml(path, problems)
    if read is None:
        return None
    data, locs = read
    chain.append(path)
    ext = data.get("extends")
    if ext is None:
        return data, locs
    if not isinstance(ext, str) or not ext.strip():
        problems.add(("extends",), f"expected a path to a campaign file, found {show_quantity(ext)}", locs)
        return data, locs
    parent = (path.parent / ext).resolve()
    if parent in chain:
        cycle = " → ".join(display_path(p) for p in chain[chain.index(parent):] + [parent])
        problems.add(("extends",), f"expected a chain of files without cycles, found {cycle}", locs)
        return data, locs
    if not parent.is_file():
        problems.add(("extends",), f"expected a campaign file, found no file at {display_path(parent)}", locs)
        return data, locs
    # a campaign file only; a foreign file's content is never shown: its problems are passed on only
    # if it is a campaign file (or not YAML at all: then they name a line and a syntax rule, no content)
    quiet = ProblemList({})
    inner = load_chain(parent, quiet, chain)
    if inner is not None and not set(inner[0]) & _campaign_keys():
        problems.add(("extends",), f"expected a campaign file (a YAML mapping with campaign keys such as "
                                   f"name, plant, trajectories), found {display_path(parent)}, which has none "
                                   "of them", locs)
        return data, locs
    for text in quiet.items:
        problems.raw(text)
    if inner is None:
        return data, locs
    pdata, plocs = inner
    return merge_mappings(pdata, plocs, data, locs), plocs
