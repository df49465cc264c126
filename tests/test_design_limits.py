"""The learning package stays a method a reader can hold in mind (issue 30): measured, not promised.

radon's cyclomatic complexity of every function and method in ``ilc/learning`` is at most 15 (the step control
had one of 66 before, and each new case added branches to it), and the package has at most 3000 lines.
"""

from __future__ import annotations

from pathlib import Path

from radon.complexity import cc_visit

LEARNING = Path(__file__).resolve().parents[1] / "ilc" / "learning"


def _blocks(tree):
    for b in tree:
        yield b
        yield from _blocks(getattr(b, "closures", []))
        yield from _blocks(getattr(b, "methods", []))


def test_no_function_in_the_learning_package_has_more_than_15_branches():
    over = [f"{path.name}:{b.lineno} {b.fullname} ({b.complexity})" for path in sorted(LEARNING.glob("*.py"))
            for b in _blocks(cc_visit(path.read_text())) if b.complexity > 15]
    assert not over, over


def test_the_learning_package_has_at_most_3000_lines():
    lines = sum(len(p.read_text().splitlines()) for p in LEARNING.glob("*.py"))
    assert lines <= 3000, lines


def test_the_measure_can_fail():
    # a function with 16 independent branches is counted as 17 by radon (1 + one per if)
    src = "def f(x):\n" + "".join(f"    if x == {i}:\n        return {i}\n" for i in range(16)) + "    return -1\n"
    assert [b.complexity for b in cc_visit(src)] == [17]
