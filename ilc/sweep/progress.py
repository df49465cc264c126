"""What a running sweep says: done, failed, running and the time left, truthfully.

On a terminal a bar (rich, on stderr); otherwise (piped, a CI log) one line
per finished variant on stdout.  Both say up front what a resumed sweep
skips, and "running" counts the variants that are on a worker now, never
more than the workers there are.
"""

from __future__ import annotations

import sys
import time

import click


class Progress:
    """``mode``: True (a bar on a terminal, lines otherwise), ``"bar"``, ``"lines"`` or False."""

    def __init__(self, total: int, skipped: int, out, mode: bool | str = True):
        if mode is True:
            mode = "bar" if sys.stdout.isatty() else "lines"
        self.mode = mode or None
        self.total, self.skipped, self.out = total, skipped, out
        self.failed = self.done = self.run = 0
        self.t0 = time.perf_counter()
        self.p = None

    def __enter__(self) -> "Progress":
        if self.mode == "bar":
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn

            self.p = Bar(TextColumn("variants"), BarColumn(), MofNCompleteColumn(),
                         TextColumn("{task.fields[info]}"), console=Console(stderr=True), transient=False)
            self.p.__enter__()
            self.task = self.p.add_task("sweep", total=self.total, completed=self.skipped, info=self._info())
        left = self.total - self.skipped
        if self.skipped:
            self.note(f"{self.skipped} of {self.total} variants already done in {self.out}: skipped; "
                      f"{left} to run")
        elif self.mode == "lines":
            self.note(f"{self.total} variants to run into {self.out}")
        return self

    def _info(self) -> str:
        left = self.total - self.skipped - self.done
        text = f"done {self.done}  failed {self.failed}  running {self.run}"
        if self.skipped:
            text = f"skipped {self.skipped}  " + text
        if self.done and left:
            text += f"  left ~{self._eta(left)}"
        return text

    def _eta(self, left: int) -> str:
        s = (time.perf_counter() - self.t0) / self.done * left
        return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"

    def note(self, text: str, always: bool = False) -> None:
        """A line beside the progress; ``always``: without a progress display too (on stderr)."""
        if self.mode == "bar":
            self.p.console.print(text, highlight=False)
        elif self.mode == "lines":
            click.echo(text)
        elif always:
            click.echo(text, err=True)

    def running(self, n: int) -> None:
        if n != self.run:
            self.run = n
            self._update()

    def started(self, payload: dict, n: int) -> None:
        self.running(n)

    def retry(self, payload: dict, tries: int) -> None:
        self.note(f"{payload['label']}: its worker process died (try {tries}); submitted again")

    def finished(self, rec: dict) -> None:
        self.done += 1
        self.failed += rec["status"] in ("failed", "lost")
        self.run = max(0, self.run - 1)
        if self.mode == "lines":
            what = f"{rec['cycles']} cycles" if rec["status"] == "ok" else str(rec["reason"]).splitlines()[0][:160]
            wall = rec.get("wall_s")
            took = f", {wall:.1f} s" if isinstance(wall, float) and wall == wall else ""
            click.echo(f"{rec['variant']} {rec['status']}: {what}{took}  "
                       f"[{self.skipped + self.done}/{self.total} done, {self.failed} failed]")
        self._update()

    def _update(self) -> None:
        if self.p is not None:
            self.p.update(self.task, completed=self.skipped + self.done, info=self._info())

    def __exit__(self, *exc) -> bool:
        if self.p is not None:
            self.p.__exit__(*exc)
        return False
