"""The folder exchange, for rigs without OPC UA (dSPACE ControlDesk, MATLAB scripts, a PLC that writes files).

In one folder (``plant.path``), for cycle ``j``:

* the workbench writes ``feedforward_<j>.csv`` (or ``.parquet``): columns
  ``k``, ``t [s]``, ``u_ff [1/min]``, N rows, written to a temporary name
  and renamed, so the rig never reads half a file;
* the rig runs the shot and writes ``shot_<j>.csv`` or ``shot_<j>.parquet``,
  also under another name first and renamed when complete, with the columns
  ``t [s]``, ``x [mm]``, ``p [bar]`` (N+1 rows; any length or pressure unit
  pint knows, e.g. ``x [m]``, ``p [Pa]``) and optionally ``u [1/min]``,
  ``u_r [1/min]`` (N values, the last row empty), ``status`` (0 = good, on
  the first row) and further recorded signals ``name [unit]``.

A refused shot is renamed ``shot_<j>.rejected_<n>.<ext>`` and the rig is
asked again by a new ``feedforward_<j>`` (the same table, rewritten).
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np

from ilc.campaign.resolved import FolderPlantSpec
from ilc.errors import MachineError
from ilc.loop.reference import Reference

from .shots import RecordedShot, ShotRejected

_COLUMN = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_.]*)\s*(?:\[(.+)\])?\s*$")
POLL = 0.01


class FolderLink:
    """The exchange folder as the link :class:`~ilc.machine.plant.MachinePlant` drives."""

    def __init__(self, spec: FolderPlantSpec, ref: Reference):
        self.spec, self.ref, self.dir = spec, ref, Path(spec.path)
        self._u: np.ndarray | None = None
        self._j = 0
        self._attempt = 0

    def connect(self) -> None:
        if not self.dir.is_dir():
            raise MachineError(f"plant.path: expected the exchange folder, found no folder at {self.dir}")

    def reconnect(self) -> None:
        self.connect()

    def close(self) -> None:
        pass

    def counter(self) -> int:
        return self._j

    def write_feedforward(self, u_si: np.ndarray, j: int | None = None) -> None:
        self._u = np.asarray(u_si, float)

    def read_feedforward(self) -> np.ndarray:
        raise MachineError("plant.dry_run: a folder exchange has no table to read back; run it without dry_run")

    def approved(self) -> int:
        raise MachineError("approve: a folder exchange asks in the terminal (nodes.approved is OPC UA only)")

    def request(self, j: int) -> int:
        """Write ``feedforward_<j>`` atomically; the request number is ``j``."""
        self._j = j
        k = np.arange(self.ref.N)
        cols = {"k": k, "t [s]": self.ref.t[:-1], "u_ff [1/min]": self._u * 60.0}
        target = self.dir / f"feedforward_{j}.{self.spec.format}"
        tmp = self.dir / f".{target.name}.tmp"
        import pandas as pd

        frame = pd.DataFrame(cols)
        if self.spec.format == "csv":
            frame.to_csv(tmp, index=False, float_format="%.17g")
        else:
            frame.to_parquet(tmp, index=False)
        os.replace(tmp, target)
        return j

    def _shot_file(self, j: int) -> Path | None:
        for ext in ("csv", "parquet"):
            f = self.dir / f"shot_{j}.{ext}"
            if f.is_file():
                return f
        return None

    def wait_shot(self, last: int, timeout: float) -> int | None:
        end = time.monotonic() + timeout
        while time.monotonic() <= end:
            if self._shot_file(self._j) is not None:
                return self._j
            time.sleep(POLL)
        return None

    def discard(self, j: int) -> None:
        f = self._shot_file(j)
        if f is not None:
            self._attempt += 1
            os.replace(f, f.with_name(f"shot_{j}.rejected_{self._attempt}{f.suffix}"))

    def read_shot(self, counter: int, u_ff: np.ndarray) -> RecordedShot:
        import pandas as pd

        from ilc.campaign import unit_scale
        from ilc.campaign.quantities import QuantityProblem

        f = self._shot_file(counter)
        try:
            frame = pd.read_csv(f) if f.suffix == ".csv" else pd.read_parquet(f)
        except Exception as exc:
            return _bad(f"{f.name}: expected a readable table, found {type(exc).__name__}: {exc}", u_ff, counter)
        cols: dict[str, np.ndarray] = {}
        status = None
        for raw in frame.columns:
            m = _COLUMN.match(str(raw))
            if not m:
                return _bad(f"{f.name}: expected columns 'name [unit]', found {raw!r}", u_ff, counter)
            name, unit = m.group(1), m.group(2)
            values = pd.to_numeric(frame[raw], errors="coerce").to_numpy(float)
            if name == "status":
                status = int(values[0]) if np.isfinite(values[0]) else -1
                continue
            if unit is None:
                return _bad(f"{f.name}: column {name!r} has no [unit] in its header", u_ff, counter)
            kind = {"t": "time", "x": "length", "p": "pressure", "u": "speed", "u_r": "speed"}.get(name)
            try:
                cols[name] = values * unit_scale(unit, kind)
            except QuantityProblem as exc:
                return _bad(f"{f.name}: column {raw!r}: {exc}", u_ff, counter)
        for need in ("t", "x", "p"):
            if need not in cols:
                return _bad(f"{f.name}: expected a column '{need} [unit]', found {list(frame.columns)}", u_ff, counter)
        inputs = {k: cols.pop(k)[:-1] for k in ("u", "u_r") if k in cols}
        t, x, p = cols.pop("t"), cols.pop("x"), cols.pop("p")
        return RecordedShot(x=x, p=p, u_ff=np.asarray(u_ff, float), counter=counter, time=t, status=status,
                            record=cols, **inputs)


def _bad(reason: str, u_ff, counter: int) -> RecordedShot:
    """A shot that cannot be read is refused like any other bad shot, with the reason."""
    raise ShotRejected(reason)
