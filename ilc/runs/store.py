"""The run directory: every completed cycle of a campaign run, on disk.

A campaign run repeats: run a trial (cycle ``j = 1..J``), compute its summary
row, compute the next feedforward.  :class:`RunStore` stores each cycle as it
completes, so that a killed run keeps every completed cycle and can resume::

    runs/<campaign>/<YYYYmmdd-HHMMSS>/
      campaign.yaml               resolved campaign (SI), written at creation
      meta.json                   ilc version, git commit (or null), FMU sha256(s),
                                  python/numpy/fmpy versions, started (ISO), host
      summary.csv                 one row per completed cycle (the commit marker)
      cycles/cycle_0001.parquet   that cycle's trajectories, N+1 rows
      feedforward/u_ff_0002.npy   u_ff of cycle j+1, saved after cycle j
      figures/*.png               written by :mod:`ilc.report.figures`
      report.html, report.md      written by :mod:`ilc.report.pages`

If two runs of one campaign start within the same second, the second folder
gets a suffix (``20250101-120000-2``).

Cycle files
-----------
``cycles/cycle_<jjjj>.parquet`` has ``N+1`` rows (``k = 0..N``) and the
columns ``t, w_x, w_p, x, p, u_ff, u_r, u`` followed by the trial's extras,
all in SI.  Each field carries its unit in the Arrow field metadata
(``b"unit"``).  The inputs ``u_ff, u_r, u`` have ``N`` values and are NaN on
the last row: ``u(k)`` is held over ``[t_k, t_{k+1})`` (see :mod:`ilc`), so
there is no input after the last sample.  ``k_switch``, ``k_end``,
``status``, ``message``, ``N`` and the extras' names are kept as JSON in the
schema metadata under ``b"ilc.loop.trial"``, so :meth:`RunStore.load_cycle` gives
back the :class:`~ilc.loop.trial.TrialResult` bit for bit.

Commit protocol
---------------
:meth:`RunStore.write_cycle` writes, in this order, the cycle's parquet, the
next feedforward, and the new row of ``summary.csv``.  Each cycle file
is written to a temporary file in its own directory (``.<name>.<random>.tmp``),
fsynced and moved into place with :func:`os.replace`, so each file is either
the old or the new version, never a mix; the summary row is appended with one
``write`` and fsynced (the whole file is written atomically only when it is
new or its header grows).  ``summary.csv`` is the commit
marker: a cycle counts only once its row is there.  A crash before that
leaves, at most, an uncommitted parquet and ``.npy`` (and perhaps a stray
temporary file) that nothing reads and that the resumed run overwrites.
Files get the mode any file the user creates gets (``0o666 & ~umask``), not
the ``0o600`` of :func:`tempfile.mkstemp`, so a run can be shared.

Damage
------
The row of cycle ``j`` records the sha256 of ``cycles/cycle_<j>.parquet``
(``cycle_sha256``) and of ``feedforward/u_ff_<j+1>.npy`` (``u_ff_sha256``,
empty if none was saved), and of the row's own cells (``row_sha256``, so a hand-edited
cell is named).  :meth:`RunStore.open` checks every row of
``summary.csv`` (number of cells, the type of each known cell, a final
newline) and every committed cycle file against its checksum, and
:meth:`RunStore.load_cycle` and :meth:`RunStore.load_feedforward` check the
bytes they read.  A truncated, emptied or edited file is a
:class:`~ilc.errors.RunError` naming the file, the cycle, what was expected
and what was found, so that ``report``, ``plot``, ``compare`` and
``--resume`` never read damage as a missing value.

Lean runs
---------
:class:`StoreOptions` says what a run keeps (the campaign's ``store:`` key,
:mod:`ilc.sweep` variants): ``trajectories`` ``all`` (every cycle),
``first_last``, ``every: k`` (cycles 1, k, 2k, ... and the last) or ``none``;
``figures`` false skips the PNGs (the report keeps its tables); ``fsync``
false keeps the atomic renames (no reader ever sees half a file) but skips
the fsyncs, so a power cut may lose the last files written: for sweep
variants, whose commit marker is the sweep's own fsynced result file.
Whatever the mode, the store keeps what a resume needs: the trajectory the
learning model was last linearised along and the next feedforward; in the
lean modes older feedforwards are removed once superseded.  Cycle files are
float64 Parquet with lossless compression (:data:`PARQUET_COMPRESSION`); no
float32: a resume must reproduce the uninterrupted run bit for bit.
"""

from __future__ import annotations

import csv
import errno
import datetime as _dt
import hashlib
import io
import json
import os
import platform
import re
import shutil
import socket
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping


import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from ilc import __version__
from ilc.errors import RunError
from ilc.loop.trial import EXTRA_UNITS, INPUT_UNITS, OUTPUT_UNITS, TrialResult
from ilc.runs import summary as summary_schema

if TYPE_CHECKING:      # pandas is imported for the summary frame (ilc.runs.summary.frame) only
    import pandas as pd

CAMPAIGN_FILE = "campaign.yaml"
META_FILE = "meta.json"
SUMMARY_FILE = "summary.csv"
CYCLES_DIR = "cycles"
FEEDFORWARD_DIR = "feedforward"
FIGURES_DIR = "figures"

#: summary.csv's columns: the summary's (:mod:`ilc.runs.summary`), then the checksums of the cycle's files
#: and of the row itself
_SHA256 = ("a sha256 (64 hex digits)", re.compile(r"[0-9a-f]{64}"))
ROW_SHA_COLUMN = "row_sha256"
_CHECKSUMS = ("cycle_sha256", "u_ff_sha256", ROW_SHA_COLUMN)
FILE_COLUMNS = (*summary_schema.NAMES, *_CHECKSUMS)


def _cell_form(name: str):
    return _SHA256 if name in _CHECKSUMS else summary_schema.cell_form(name)


#: trajectory columns of a cycle file and their SI units (declared with the trial)
OUTPUT_COLUMNS, INPUT_COLUMNS, _EXTRA_UNITS = OUTPUT_UNITS, INPUT_UNITS, EXTRA_UNITS

#: lossless compression of the cycle files: pyarrow's default.  Measured on a paper cycle
#: (N = 4000, float64): zstd makes it 9 % smaller but writes 40 % slower; float32 would halve it
#: but a resume must reproduce the uninterrupted run bit for bit, so trajectories stay float64.
PARQUET_COMPRESSION = "snappy"
TRAJECTORY_MODES = ("all", "first_last", "none")

_TRIAL_META_KEY = b"ilc.loop.trial"
_FORMAT_VERSION = 1


# --------------------------------------------------------------------------
# atomic file writes

def _umask() -> int:
    """The process umask, read without changing it where the OS allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)      # elsewhere: the classic read-by-setting (not thread-safe)
    os.umask(mask)
    return mask


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (POSIX; a no-op where unsupported)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class StoreWriteError(RunError, OSError):
    """A file of a run could not be written (a full disk, a file-size limit, no permission, a
    read-only file system): one line naming the file, the reason and what is safe on disk.

    Also an :class:`OSError`, so code that handles the OS's error keeps handling it.
    """

    def __init__(self, path: Path, error: OSError, safe: str = ""):
        import errno as _errno

        self.path, self.error = Path(path), error
        code = _errno.errorcode.get(error.errno or 0, "")
        reason = f"{error.strerror or error}" + (f" ({code})" if code else "")
        self.safe = safe or "nothing half-written is left: the file's previous version, if any, is intact"
        super().__init__(f"{path}: cannot write: {reason}; {self.safe}")


def append_bytes(path: Path, data: bytes, fsync: bool = True) -> None:
    """Append ``data`` to ``path`` in one ``write`` (and fsync it): all of it or, on an :class:`OSError`,
    none of it (a torn tail is cut off again), raised as a :class:`StoreWriteError` naming ``path``."""
    try:
        _append(path, data, fsync)
    except StoreWriteError:
        raise
    except OSError as exc:
        raise StoreWriteError(path, exc) from None


def _append(path: Path, data: bytes, fsync: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    size = os.fstat(fd).st_size
    try:
        if os.write(fd, data) != len(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        if fsync:
            os.fsync(fd)
    except OSError:
        try:
            os.ftruncate(fd, size)
        except OSError:
            pass
        raise
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[Any], None], fsync: bool = True) -> Path:
    """:func:`_atomic_write`; an :class:`OSError` becomes a :class:`StoreWriteError` naming ``path``."""
    try:
        return _atomic_write(path, write, fsync)
    except StoreWriteError:
        raise
    except OSError as exc:
        raise StoreWriteError(path, exc) from None


def _atomic_write(path: Path, write: Callable[[Any], None], fsync: bool = True) -> Path:
    """Write ``path`` atomically: ``write(f)`` fills a temporary binary file in
    the same directory, which is fsynced and then moved over ``path``.

    Readers see either the previous file or the complete new one.  If
    ``write`` raises, the temporary file is removed and ``path`` is untouched.
    ``fsync=False`` keeps the rename but not the durability (see "Lean runs").
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes 0o600; a run file is shared like any other file the user creates
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if fsync:
        _fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: Path, data: bytes, fsync: bool = True) -> Path:
    """:func:`atomic_write` of a byte string."""
    return atomic_write(path, lambda f: f.write(data), fsync=fsync)


def atomic_write_text(path: Path, text: str, fsync: bool = True) -> Path:
    """:func:`atomic_write` of a UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)


def _load_yaml_bounded(path: Path) -> Any:
    """A run's campaign.yaml, refused (:class:`RunError`) if its aliases expand it past the limit of a
    campaign file (a hand-edited alias bomb would otherwise grow without bound once validated)."""
    from ilc.campaign.sources import MAX_EXPANDED_NODES, _expanded_size

    loader = yaml.SafeLoader(path.read_text(encoding="utf-8"))
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        n = _expanded_size(node, MAX_EXPANDED_NODES)
        if n is None or n > MAX_EXPANDED_NODES:
            raise RunError(f"{path}: expected the resolved campaign the run wrote, found aliases that expand it "
                           f"past {MAX_EXPANDED_NODES} values (edited by hand); restore it from a copy of the run")
        return loader.construct_document(node)
    finally:
        loader.dispose()


# --------------------------------------------------------------------------
# what a run keeps

@dataclass(frozen=True)
class StoreOptions:
    """What a run directory keeps (module docstring, "Lean runs")."""

    trajectories: str | int = "all"   #: "all" | "first_last" | "none" | k (every k-th cycle)
    figures: bool = True              #: draw the PNG figures (and embed them in the report)
    fsync: bool = True                #: fsync every file (atomic renames are kept either way)

    def __post_init__(self):
        t = self.trajectories
        if isinstance(t, bool) or not (t in TRAJECTORY_MODES or (isinstance(t, int) and t >= 1)):
            raise RunError(f"store.trajectories: expected one of {', '.join(TRAJECTORY_MODES)} "
                           f"or every: k with an integer k >= 1, found {t!r}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "StoreOptions":
        """From ``{"trajectories": "all"|"first_last"|"none"|{"every": k}|k, "figures": bool, "fsync": bool}``."""
        d = dict(d or {})
        t = d.get("trajectories", "all")
        if isinstance(t, Mapping):
            t = t.get("every")
        return cls(trajectories=t, figures=bool(d.get("figures", True)), fsync=bool(d.get("fsync", True)))

    @classmethod
    def of(cls, campaign) -> "StoreOptions":
        """The options of a resolved campaign's ``store:`` key."""
        st = campaign.store
        return cls(trajectories=st.trajectories, figures=st.figures, fsync=st.fsync)

    def to_dict(self) -> dict:
        out = asdict(self)
        if isinstance(self.trajectories, int):
            out["trajectories"] = {"every": self.trajectories}
        return out

    @property
    def lean(self) -> bool:
        return self.trajectories != "all"

    def keeps(self, j: int) -> bool:
        """Whether cycle ``j``'s trajectories are kept for good (the last cycle
        and the last linearised one are kept besides, see :meth:`RunStore.stored_cycles`)."""
        t = self.trajectories
        if t == "all":
            return True
        if t == "none":
            return False
        return j == 1 or (isinstance(t, int) and j % t == 0)


# --------------------------------------------------------------------------
# provenance

def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of a byte string."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file (e.g. an FMU) for ``meta.json``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _git_commit() -> str | None:
    """The commit of the tree ``ilc`` is imported from, or None outside git."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
            capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def environment_meta(fmu_paths: Iterable[Path] = ()) -> dict:
    """The provenance ``meta.json`` records: ilc version, git commit (or None),
    sha256 of each FMU (by file name), python/numpy/fmpy versions, start time
    (ISO 8601, local time with offset) and host."""
    try:
        import fmpy
        fmpy_version = fmpy.__version__
    except ImportError:
        fmpy_version = None
    return {
        "ilc_version": __version__,
        "git_commit": _git_commit(),
        "fmu_sha256": {Path(p).name: sha256_file(Path(p)) for p in fmu_paths},
        "python": platform.python_version(),
        "numpy": np.__version__,
        "fmpy": fmpy_version,
        "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": socket.gethostname(),
    }


def _plain(obj: Any) -> Any:
    """``obj`` with numpy values, tuples and paths turned into YAML/JSON types."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


# --------------------------------------------------------------------------
# summary.csv text <-> values

_csv_cell = summary_schema.cell


def _row_sha(cells: Mapping[str, str]) -> str:
    """sha256 of a summary row's text cells: the non-empty ones but its own, by column name (so a
    column added to later rows, empty in the earlier ones, leaves their checksums as they were)."""
    items = sorted((k, v) for k, v in cells.items() if k != ROW_SHA_COLUMN and v != "")
    return sha256_bytes(json.dumps(items, separators=(",", ":")).encode())


def _with_row_sha(cells: dict[str, str]) -> dict[str, str]:
    return {**cells, ROW_SHA_COLUMN: _row_sha(cells)}


def _cycle_name(j: int) -> str:
    return f"cycle_{j:04d}.parquet"


def _feedforward_name(j: int) -> str:
    return f"u_ff_{j:04d}.npy"


def _check_cycle_number(j: Any) -> int:
    if isinstance(j, (bool, np.bool_)) or not isinstance(j, (int, np.integer)) or j < 1:
        raise RunError(f"cycle number: expected an integer >= 1, got {j!r}")
    return int(j)


def _csv_text(header: list[str], rows: list[Mapping[str, str]], with_header: bool = True) -> str:
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=header, restval="", lineterminator="\n")
    if with_header:
        writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


# --------------------------------------------------------------------------
# TrialResult <-> Arrow table

def _arrow(values: np.ndarray) -> pa.Array:
    """``values`` as an Arrow array; a float array without ``pa.array``, whose check for pandas
    objects imports pandas (a third of a second of every run's start)."""
    a = np.ascontiguousarray(values)
    if a.ndim == 1 and a.dtype.kind == "f" and a.dtype.isnative:
        return pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), len(a), [None, pa.py_buffer(a)])
    return pa.array(a)


def _trial_table(j: int, trial: TrialResult) -> pa.Table:
    n = trial.N
    columns, fields = [], []

    def add(name: str, values: np.ndarray, unit: str) -> None:
        fields.append(pa.field(name, pa.from_numpy_dtype(values.dtype),
                               metadata={b"unit": unit.encode()}))
        columns.append(_arrow(values))

    for name, unit in OUTPUT_COLUMNS.items():
        a = np.asarray(getattr(trial, name))
        if a.shape != (n + 1,):
            raise RunError(f"cycle {j}: trial.{name} has shape {a.shape}, expected "
                           f"({n + 1},) (N+1 outputs for N = {n} inputs)")
        add(name, a, unit)
    for name, unit in INPUT_COLUMNS.items():
        a = np.asarray(getattr(trial, name))
        if a.shape != (n,):
            raise RunError(f"cycle {j}: trial.{name} has shape {a.shape}, expected ({n},)")
        if not np.issubdtype(a.dtype, np.floating):
            raise RunError(f"cycle {j}: trial.{name} has dtype {a.dtype}, expected a float "
                           "array (the last row is stored as NaN)")
        add(name, np.append(a, np.array(np.nan, dtype=a.dtype)), unit)
    reserved = set(OUTPUT_COLUMNS) | set(INPUT_COLUMNS)
    for name, values in trial.extras.items():
        a = np.asarray(values)
        if name in reserved:
            raise RunError(f"cycle {j}: extra {name!r} clashes with a trajectory column; "
                           "rename it")
        if a.shape != (n + 1,):
            raise RunError(f"cycle {j}: extra {name!r} has shape {a.shape}, expected ({n + 1},)")
        add(name, a, _EXTRA_UNITS.get(name, "SI"))

    info = {
        "format": _FORMAT_VERSION, "cycle": j, "N": n,
        "k_switch": None if trial.k_switch is None else int(trial.k_switch),
        "k_end": int(trial.k_end), "status": trial.status, "message": trial.message,
        "extras": list(trial.extras),
    }
    schema = pa.schema(fields, metadata={_TRIAL_META_KEY: json.dumps(info).encode()})
    return pa.Table.from_arrays(columns, schema=schema)


def _table_trial(table: pa.Table, source: Path) -> TrialResult:
    meta = table.schema.metadata or {}
    if _TRIAL_META_KEY not in meta:
        raise RunError(f"{source}: no {_TRIAL_META_KEY.decode()!r} schema metadata; "
                       "not a cycle file written by ilc.runs.store")
    info = json.loads(meta[_TRIAL_META_KEY])
    n = info["N"]

    def col(name: str) -> np.ndarray:
        # a writable copy, not a read-only view into Arrow memory
        return np.array(table.column(name).to_numpy(), copy=True)

    return TrialResult(
        **{name: col(name) for name in OUTPUT_COLUMNS},
        **{name: col(name)[:n] for name in INPUT_COLUMNS},
        k_switch=info["k_switch"],
        extras={name: col(name) for name in info["extras"]},
        status=info["status"], message=info["message"], k_end=info["k_end"],
    )


# --------------------------------------------------------------------------

class RunStore:
    """One run directory (see the module docstring for the layout).

    Create one with :meth:`create`, reopen one with :meth:`open`.  Every query
    looks at the disk (summary.csv is parsed again only when it changed), so a
    report may be drawn from a run that another process is still writing.
    """

    def __init__(self, path: Path, resolved: dict, meta: dict, options: StoreOptions | None = None):
        self.path = Path(path)
        self.resolved = resolved
        self.meta = meta
        self.options = options if options is not None else StoreOptions.from_dict(meta.get("store"))
        #: summary.csv as last read or written, with the file's (inode, size, mtime) then
        self._summary_cache: tuple[tuple, list[str], list[dict[str, str]]] | None = None

    def __repr__(self) -> str:
        return f"RunStore({str(self.path)!r})"

    # -- creation -----------------------------------------------------------

    @classmethod
    def create(cls, root: Path, name: str, resolved: dict, meta: dict,
               run_dir: Path | None = None, options: StoreOptions | None = None) -> "RunStore":
        """Create a run directory and write ``campaign.yaml`` and ``meta.json``.

        ``run_dir`` defaults to ``root/name/<YYYYmmdd-HHMMSS>``.  ``meta`` is
        completed with :func:`environment_meta` for the keys it lacks (pass
        ``fmu_sha256`` yourself, e.g. ``{"fmu_sha256": {f.name: sha256_file(f)}}``),
        and ``campaign`` is set to ``name``.  An existing non-empty
        ``run_dir`` is a :class:`RunError`: a new run never mixes with an old one.
        ``options`` (what the run keeps) are recorded in ``meta.json`` under ``store``.
        """
        options = options if options is not None else StoreOptions()
        if run_dir is None:
            stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
            base = Path(root) / name / stamp
            run_dir, i = base, 1
            while run_dir.exists() and any(run_dir.iterdir()):
                i += 1
                run_dir = base.with_name(f"{stamp}-{i}")
        run_dir = Path(run_dir)
        if run_dir.exists():
            if not run_dir.is_dir():
                raise RunError(f"{run_dir}: exists and is not a directory; choose another run directory")
            if any(run_dir.iterdir()):
                raise RunError(f"{run_dir}: directory exists and is not empty; a new run needs "
                               "an empty or new directory (to continue a run, open it instead)")
        resolved = _plain(resolved)
        meta = _plain({**environment_meta(), **dict(meta), "campaign": name, "store": options.to_dict()})
        # the first folder that does not exist yet: removed again if the creation fails half-way
        made = next((d for d in reversed([run_dir, *run_dir.parents]) if not d.exists()), None)
        try:
            for sub in (CYCLES_DIR, FEEDFORWARD_DIR, FIGURES_DIR):
                (run_dir / sub).mkdir(parents=True, exist_ok=True)
            atomic_write_text(run_dir / CAMPAIGN_FILE,
                              yaml.safe_dump(resolved, sort_keys=False, allow_unicode=True), fsync=options.fsync)
            # meta.json last: with it, the directory is a run directory
            atomic_write_text(run_dir / META_FILE, json.dumps(meta, indent=2) + "\n", fsync=options.fsync)
        except OSError as exc:
            if made is not None:
                shutil.rmtree(made, ignore_errors=True)
            else:
                for f in (CAMPAIGN_FILE, META_FILE, CYCLES_DIR, FEEDFORWARD_DIR, FIGURES_DIR):
                    shutil.rmtree(run_dir / f, ignore_errors=True) if (run_dir / f).is_dir() else \
                        (run_dir / f).unlink(missing_ok=True)
            err, where = (exc.error, exc.path) if isinstance(exc, StoreWriteError) else (exc, exc.filename or run_dir)
            raise RunError(f"{run_dir}: cannot create the run directory: {err.strerror or err} writing {where}; "
                           "nothing is left behind; choose a folder you can write to (--out DIR)") from None
        return cls(run_dir, resolved, meta, options)

    @classmethod
    def open(cls, path: Path, verify: bool = True) -> "RunStore":
        """Open an existing run directory; a :class:`RunError` names what is missing.

        ``verify`` checks every committed file against its checksum (:meth:`verify`); without
        it (a process that reads a run another one has just written and checked), only the
        files read are checked, as they are read."""
        path = Path(path)
        if not path.is_dir():
            raise RunError(f"{path}: not a run directory: "
                           f"{'no such directory' if not path.exists() else 'not a directory'}")
        missing = [f for f in (CAMPAIGN_FILE, META_FILE) if not (path / f).is_file()]
        if missing:
            raise RunError(f"{path}: not a run directory: missing {', '.join(missing)} "
                           "(run directories are made by `ilc run`, under runs/<campaign>/<time>/)")
        try:
            resolved = _load_yaml_bounded(path / CAMPAIGN_FILE) or {}
            meta = json.loads((path / META_FILE).read_text(encoding="utf-8"))
        except (yaml.YAMLError, json.JSONDecodeError) as exc:
            raise RunError(f"{path}: cannot parse the run's {CAMPAIGN_FILE}/{META_FILE}: {exc}") from exc
        except (OSError, UnicodeDecodeError) as exc:
            raise RunError(f"{getattr(exc, 'filename', None) or path}: cannot be read: "
                           f"{getattr(exc, 'strerror', None) or exc}; nothing was changed") from None
        if not isinstance(resolved, dict) or not isinstance(meta, dict):
            raise RunError(f"{path}: the run's {CAMPAIGN_FILE} and {META_FILE} must each hold a "
                           "mapping; they were altered by hand (restore them from a copy of the run)")
        store = cls(path, resolved, meta)
        if verify:
            store.verify()
        else:
            store._rows()               # summary.csv's rows are checked in any case
        return store

    def verify(self) -> None:
        """Check ``summary.csv`` and every kept cycle file against its checksum.

        A :class:`RunError` names the first damaged file: missing, truncated,
        emptied or edited after its cycle was committed.  Rows written before
        the store recorded checksums are checked by reading the parquet footer.
        A lean run (see "Lean runs") is checked for the files it keeps.
        """
        _, rows = self._rows()
        n = len(rows)
        resumable = self.meta.get("resumable") is not False
        kept = self._stored(rows)
        if not resumable:                  # discard_resume_state(): only the kept cycles remain
            kept = [j for j in kept if self.options.keeps(j)]
        lost = [j for j in kept if not self._cycle_path(j).is_file()]
        if lost:
            raise RunError(f"{self.path}: {SUMMARY_FILE} lists {n} completed cycles but "
                           f"{', '.join(str(self._cycle_path(j).relative_to(self.path)) for j in lost)} "
                           "missing; the run directory was altered by hand")
        for j in kept:
            self._read_cycle_bytes(j, rows[j - 1])
        # a lean run removes each feedforward once superseded: only the next one is kept
        with_ff = (range(1, n + 1) if not self.options.lean else [n] if n and resumable else [])
        for j in with_ff:
            if rows[j - 1].get("u_ff_sha256"):
                self._read_checked(self._feedforward_path(j + 1), rows[j - 1]["u_ff_sha256"],
                                   f"the feedforward for cycle {j + 1}", j)

    # -- paths --------------------------------------------------------------

    @property
    def name(self) -> str:
        """The campaign name (as given to :meth:`create`)."""
        return str(self.meta.get("campaign") or self.resolved.get("name") or self.path.parent.name)

    @property
    def figures_dir(self) -> Path:
        return self.path / FIGURES_DIR

    def _cycle_path(self, j: int) -> Path:
        return self.path / CYCLES_DIR / _cycle_name(j)

    def _feedforward_path(self, j: int) -> Path:
        return self.path / FEEDFORWARD_DIR / _feedforward_name(j)

    def _inside(self, name: str | Path) -> Path:
        rel = Path(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise RunError(f"{self.path}: {str(name)!r} is not a relative path inside the run directory")
        return self.path / rel

    # -- summary ------------------------------------------------------------

    @staticmethod
    def _stamp(path: Path) -> tuple | None:
        try:
            st = path.stat()
        except FileNotFoundError:
            return None
        return (st.st_ino, st.st_size, st.st_mtime_ns)

    def _rows(self) -> tuple[list[str], list[dict[str, str]]]:
        """summary.csv as text cells: (header, rows), read and checked again only when the file changed.

        Validates what a damaged or hand-edited file would break: a final
        newline (a row cut short by a truncation has none), the number of
        cells of each row, cycle = 1..n and the form of every known cell.
        The file is read again whenever its inode, size or modification time
        differ from what this store last read or wrote, so a report drawn while
        another process writes the run sees its new rows.
        """
        path = self.path / SUMMARY_FILE
        stamp = self._stamp(path)
        if stamp is None:
            return list(FILE_COLUMNS), []
        cached = self._summary_cache
        if cached is not None and cached[0] == stamp:
            return list(cached[1]), list(cached[2])
        header, rows = self._read_rows(path)
        self._summary_cache = (stamp, header, rows)
        return list(header), list(rows)

    def _read_rows(self, path: Path) -> tuple[list[str], list[dict[str, str]]]:
        fix = ("the file was truncated or edited after the run wrote it; restore it from a "
               "copy of the run, or run the campaign again")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise RunError(f"{path}: cannot be read as UTF-8 text ({exc}); {fix}") from exc
        if not text.strip():
            raise RunError(f"{path}: empty, expected a header line and one row per completed "
                           f"cycle; {fix}")
        if not text.endswith("\n"):
            last = text.count("\n") + 1
            raise RunError(f"{path}: line {last} is cut short (no newline at its end): "
                           f"{text.splitlines()[-1][:60]!r}; {fix}")
        reader = csv.reader(io.StringIO(text, newline=""))
        header = next(reader)
        missing = [c for c in summary_schema.REQUIRED if c not in header]
        if missing or len(set(header)) != len(header):
            raise RunError(f"{path}: line 1: expected a header with the columns "
                           f"{', '.join(FILE_COLUMNS)}, found {','.join(header)[:80]!r}; {fix}")
        rows = []
        for i, cells in enumerate(reader, start=1):
            line = i + 1
            if len(cells) != len(header):
                raise RunError(f"{path}: line {line} (cycle {i}): expected {len(header)} cells, "
                               f"found {len(cells)}; {fix}")
            row = dict(zip(header, cells))
            for col, cell in row.items():
                kind = _cell_form(col)
                if kind is None or (cell == "" and col not in summary_schema.REQUIRED):
                    continue
                if not kind[1].fullmatch(cell):
                    raise RunError(f"{path}: line {line} (cycle {i}): {col}: expected {kind[0]}, "
                                   f"found {cell[:40]!r}; {fix}")
            recorded = row.get(ROW_SHA_COLUMN, "")
            if recorded and _row_sha(row) != recorded:   # "": a row written before rows had checksums
                raise RunError(f"{path}: line {line} (cycle {i}): expected the cells the run wrote (the row's "
                               f"{ROW_SHA_COLUMN} {recorded[:16]}...), found a row edited by hand; restore it from "
                               "a copy of the run, or run the campaign again")
            if row["cycle"] != str(i):
                raise RunError(f"{path}: row {i} has cycle {row['cycle']!r}, expected {i}; "
                               "the summary is not a consecutive record of cycles 1..n")
            rows.append(row)
        return header, rows

    def _read_checked(self, path: Path, expected: str, what: str, j: int) -> bytes:
        """The bytes of ``path``, checked against the sha256 the row of cycle ``j`` recorded."""
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise RunError(f"{path}: missing: {what} was committed with cycle {j}; the run "
                           "directory was altered by hand (restore the file from a copy)") from None
        except OSError as exc:
            raise RunError(f"{path}: cannot be read: {exc.strerror or exc}; nothing was changed") from None
        found = sha256_bytes(data)
        if found != expected:
            raise RunError(
                f"{path}: {what} is damaged: {len(data)} bytes with sha256 {found[:16]}..., "
                f"but {SUMMARY_FILE} (cycle {j}) records sha256 {expected[:16]}...; it was "
                f"truncated or altered after cycle {j} was stored. Restore it from a copy of "
                f"the run, or keep cycles 1..{j - 1} (delete the later rows of {SUMMARY_FILE}) "
                "and resume")
        return data

    def _read_cycle_bytes(self, j: int, row: Mapping[str, str]) -> bytes:
        path = self._cycle_path(j)
        if row.get("cycle_sha256"):
            return self._read_checked(path, row["cycle_sha256"], f"cycle {j}'s trajectories", j)
        data = path.read_bytes()          # a run from before checksums: at least a readable parquet
        try:
            pq.read_metadata(pa.BufferReader(data))
        except (OSError, pa.ArrowException) as exc:
            raise RunError(f"{path}: cannot read cycle {j} ({len(data)} bytes): {exc}; the file "
                           "was truncated or altered. Restore it from a copy of the run") from exc
        return data

    def completed_cycles(self) -> int:
        """The number of committed cycles: the rows of ``summary.csv``."""
        return len(self._rows()[1])

    def summary(self) -> pd.DataFrame:
        """``summary.csv`` as a DataFrame, one row per completed cycle: the columns, order and
        dtypes of :data:`ilc.runs.summary.COLUMNS` (the checksums stay in the file)."""
        return summary_schema.frame(self._rows()[1], text=True)

    # -- cycles -------------------------------------------------------------

    def write_cycle(self, j: int, trial: TrialResult, row: Mapping[str, Any],
                    u_ff_next: np.ndarray | None) -> None:
        """Store cycle ``j``: its trajectories, the feedforward for cycle
        ``j+1`` (``None``: none computed, e.g. the last cycle) and its summary
        row, in that order, each atomically; the summary row commits the cycle.

        ``j`` must be the next cycle, ``completed_cycles() + 1``: rewriting a
        completed cycle would truncate the run and is a :class:`RunError`.
        """
        j = _check_cycle_number(j)
        header, rows = self._rows()
        done = len(rows)
        if j <= done:
            raise RunError(f"{self.path}: cycle {j} is already completed (cycles 1..{done} are "
                           f"stored); writing it again would truncate the run. Resume at cycle "
                           f"{done + 1}, or start a new run directory")
        if j != done + 1:
            raise RunError(f"{self.path}: cannot store cycle {j}: the next cycle is {done + 1} "
                           "(cycles are stored in order, without gaps)")
        row = {k: v for k, v in dict(row).items() if k != ROW_SHA_COLUMN}   # computed here, over the new row
        if "cycle" in row and row["cycle"] != j:
            raise RunError(f"{self.path}: summary row for cycle {j} says cycle {row['cycle']!r}")
        row["cycle"] = j
        unknown = [k for k in row if k not in FILE_COLUMNS]
        if unknown:
            raise RunError(f"{self.path}: summary row for cycle {j}: expected the columns of ilc.runs.summary, "
                           f"found {', '.join(unknown)}, which it does not declare")
        cells = {k: _csv_cell(v) for k, v in row.items()}
        for col in {*cells, *summary_schema.REQUIRED}:  # what reading would call damage is refused before it is written
            cell, form = cells.get(col, ""), _cell_form(col)
            if form is not None and (cell != "" or col in summary_schema.REQUIRED) and not form[1].fullmatch(cell):
                raise RunError(f"{self.path}: summary row for cycle {j}: {col}: expected "
                               f"{form[0]}, found {cell[:40]!r}")

        opt = self.options
        before = set(self._stored(rows)) if opt.lean else set()
        sink = pa.BufferOutputStream()
        pq.write_table(_trial_table(j, trial), sink, compression=PARQUET_COMPRESSION)
        data = sink.getvalue().to_pybytes()
        u_ff_data = None
        if u_ff_next is not None:
            u_next = np.asarray(u_ff_next)
            if u_next.shape != (trial.N,):
                raise RunError(f"{self.path}: cycle {j}: next feedforward has shape "
                               f"{u_next.shape}, expected ({trial.N},)")
            buf = io.BytesIO()
            np.save(buf, u_next, allow_pickle=False)
            u_ff_data = buf.getvalue()
        # the checksum is recorded even where a lean run does not keep the file
        row["cycle_sha256"] = sha256_bytes(data)
        row["u_ff_sha256"] = ""
        try:
            if j in self._stored(rows + [{k: _csv_cell(v) for k, v in row.items()}]):
                atomic_write_bytes(self._cycle_path(j), data, fsync=opt.fsync)
            if u_ff_data is not None:
                atomic_write_bytes(self._feedforward_path(j + 1), u_ff_data, fsync=opt.fsync)
                row["u_ff_sha256"] = sha256_bytes(u_ff_data)

            cells = _with_row_sha({k: _csv_cell(v) for k, v in row.items()})
            self._commit_row(header, rows, cells)
            rows.append(cells)
        except StoreWriteError as exc:      # the commit protocol leaves cycles 1..done as they were
            raise StoreWriteError(exc.path, exc.error, self.what_is_safe(done, j)) from None
        if opt.lean:
            # after the commit: what the new cycle superseded (a crash before this leaves extra files only)
            for k in before - set(self._stored(rows)):
                self._cycle_path(k).unlink(missing_ok=True)
            if u_ff_next is not None:
                self._feedforward_path(j).unlink(missing_ok=True)

    def _commit_row(self, header: list[str], rows: list[dict[str, str]], cells: dict[str, str]) -> None:
        """Add the row ``cells`` to summary.csv: the cycle's commit.

        Appended as one ``write`` of one line and fsynced, so storing a cycle
        costs the same at cycle 1000 as at cycle 1 (nothing before it is read,
        checked or written again).  A new file, or a row with a column the
        header lacks (a run begun by an older version, resumed), rewrites the
        whole file atomically instead.
        """
        path = self.path / SUMMARY_FILE
        fsync = self.options.fsync
        if not rows or any(k not in header for k in cells):
            header = list(dict.fromkeys([*FILE_COLUMNS, *header]))
            atomic_write_text(path, _csv_text(header, [*rows, cells]), fsync=fsync)
        else:
            append_bytes(path, _csv_text(header, [cells], with_header=False).encode("utf-8"), fsync=fsync)
        self._summary_cache = (self._stamp(path), header, [*rows, cells])

    def what_is_safe(self, done: int | None = None, failed: int | None = None) -> str:
        """What a failed write leaves: the committed cycles and how to continue (for :class:`StoreWriteError`)."""
        done = self.completed_cycles() if done is None else done
        lost = f", cycle {failed} is not stored" if failed else ""
        if not done:
            return (f"no cycle is committed yet{lost}; free space (or lift the limit) and start the run again")
        return (f"cycles 1..{done} are committed in {self.path} and intact{lost}; free space (or lift the "
                f"limit) and continue with `ilc run --resume {self.path}`")

    def _stored(self, rows: list[dict[str, str]]) -> list[int]:
        n = len(rows)
        if self.options.trajectories == "all":
            return list(range(1, n + 1))
        keep = {j for j in range(1, n + 1) if self.options.keeps(j)}
        if n and self.options.trajectories != "none":
            keep.add(n)                     # the last cycle, so far
        lin = [i + 1 for i, r in enumerate(rows) if r.get("linearised") == "True"]
        if lin:
            keep.add(lin[-1])               # what a resume re-linearises along
        return sorted(keep)

    def stored_cycles(self) -> list[int]:
        """The completed cycles whose trajectories are on disk (all of them unless
        :attr:`options` is lean: then the kept ones, the last and the last linearised)."""
        return self._stored(self._rows()[1])

    def discard_resume_state(self) -> None:
        """Remove what only a resume needs (a lean run's last linearised trajectory and next
        feedforward): for a run that is final, such as a finished sweep variant.  The run can
        no longer be resumed or extended; :meth:`open` still opens it."""
        if not self.options.lean:
            raise RunError(f"{self.path}: only a lean run (store.trajectories other than all) "
                           "discards its resume state")
        for sub in (CYCLES_DIR, FEEDFORWARD_DIR):
            for f in (self.path / sub).glob("*"):
                if not self.options.keeps(int(f.stem.rsplit("_", 1)[-1])) or sub == FEEDFORWARD_DIR:
                    f.unlink(missing_ok=True)
        meta = {**self.meta, "resumable": False}
        atomic_write_text(self.path / META_FILE, json.dumps(meta, indent=2) + "\n", fsync=self.options.fsync)
        self.meta = meta

    def write_outcome(self, outcome: Mapping[str, Any]) -> None:
        """Record why the run stopped (:mod:`ilc.runs.outcome`) in ``meta.json``, atomically."""
        meta = {**self.meta, "outcome": dict(outcome)}
        atomic_write_text(self.path / META_FILE, json.dumps(_plain(meta), indent=2) + "\n", fsync=self.options.fsync)
        self.meta = meta

    def _require_completed(self, j: int, what: str) -> None:
        done = self.completed_cycles()
        if j > done:
            raise RunError(f"{self.path}: {what}: cycle {j} is not completed "
                           f"(completed: {done})")

    def load_cycle(self, j: int) -> TrialResult:
        """The :class:`~ilc.loop.trial.TrialResult` of completed cycle ``j``, exactly as stored."""
        j = _check_cycle_number(j)
        _, rows = self._rows()
        if j > len(rows):
            raise RunError(f"{self.path}: cannot load the cycle: cycle {j} is not completed "
                           f"(completed: {len(rows)})")
        path = self._cycle_path(j)
        if self.options.lean and not path.is_file():
            raise RunError(f"{path}: cycle {j}'s trajectories were not kept (store.trajectories: "
                           f"{self.options.to_dict()['trajectories']}); kept: {self.stored_cycles()}. "
                           "Run with store: {trajectories: all} to keep every cycle")
        data = self._read_cycle_bytes(j, rows[j - 1])
        try:
            table = pq.read_table(pa.BufferReader(data))
        except (OSError, pa.ArrowException) as exc:
            raise RunError(f"{path}: cannot read cycle {j}: {exc}") from exc
        return _table_trial(table, path)

    def has_feedforward(self, j: int) -> bool:
        """Whether the feedforward for cycle ``j`` was stored (it is not after a failed last cycle)."""
        return j == 1 or self._feedforward_path(j).is_file()

    def load_feedforward(self, j: int) -> np.ndarray:
        """The feedforward ``u_ff`` (SI, shape ``(N,)``) used in cycle ``j``.

        Cycle 1's comes from ``cycles/cycle_0001.parquet``; for ``j > 1`` it is
        ``feedforward/u_ff_<j>.npy``, saved after cycle ``j-1`` (so ``j`` may
        be ``completed_cycles() + 1``: the cycle a resumed run starts with),
        checked against the sha256 in cycle ``j-1``'s row.
        If that file is absent but cycle ``j`` is completed, its stored u_ff.
        """
        j = _check_cycle_number(j)
        if j == 1:
            self._require_completed(1, "the feedforward of cycle 1 is stored with cycle 1")
            return self.load_cycle(1).u_ff
        _, rows = self._rows()
        done = len(rows)
        if j - 1 > done:
            raise RunError(f"{self.path}: no feedforward for cycle {j}: it is computed after "
                           f"cycle {j - 1}, which is not completed (completed: {done})")
        path = self._feedforward_path(j)
        expected = rows[j - 2].get("u_ff_sha256")     # None: a run from before checksums
        if path.is_file() and expected != "":          # "": none committed; a file is a leftover
            data = (self._read_checked(path, expected, f"the feedforward for cycle {j}", j - 1)
                    if expected else path.read_bytes())
            try:
                u = np.load(io.BytesIO(data), allow_pickle=False)
            except (OSError, ValueError, EOFError) as exc:
                raise RunError(f"{path}: cannot read the feedforward for cycle {j}: {exc}; "
                               "restore it from a copy of the run") from exc
            if not np.all(np.isfinite(u)):
                raise RunError(f"{path}: the feedforward for cycle {j} holds NaN or inf; a "
                               "learning step that produced it should have stopped the run")
            return u
        if j <= done:
            return self.load_cycle(j).u_ff
        raise RunError(f"{path}: missing: cycle {j - 1} was stored without a next feedforward")

    # -- helpers for others ---------------------------------------------------

    def write_json(self, name: str | Path, obj: Any) -> Path:
        """Write ``obj`` as JSON to ``name`` (relative to the run directory), atomically."""
        return atomic_write_text(self._inside(name), json.dumps(_plain(obj), indent=2) + "\n",
                                 fsync=self.options.fsync)

    def read_json(self, name: str | Path) -> Any:
        """Read a JSON file written by :meth:`write_json`."""
        path = self._inside(name)
        if not path.is_file():
            raise RunError(f"{path}: missing")
        return json.loads(path.read_text(encoding="utf-8"))

    def write_text(self, name: str | Path, text: str) -> Path:
        """Write ``text`` (UTF-8) to ``name`` (relative to the run directory), atomically."""
        return atomic_write_text(self._inside(name), text, fsync=self.options.fsync)

    def write_bytes(self, name: str | Path, data: bytes) -> Path:
        """Write ``data`` to ``name`` (relative to the run directory), atomically."""
        return atomic_write_bytes(self._inside(name), data, fsync=self.options.fsync)


class MemoryStore:
    """The :class:`RunStore` interface in memory: a run that writes nothing (``ilc.run(out=None)``).

    Rows, trials and feedforwards are kept as given; :meth:`summary` is the
    frame :meth:`RunStore.summary` gives (the same columns, order and dtypes).
    """

    path = None

    def __init__(self, name: str, resolved: dict | None = None):
        self._name = name
        self.resolved = resolved or {"name": name}
        self.meta: dict = {"campaign": name}
        self._rows: list[dict] = []
        self._trials: dict[int, TrialResult] = {}
        self._feedforward: dict[int, np.ndarray] = {}

    def __repr__(self) -> str:
        return f"MemoryStore({self._name!r}, {len(self._rows)} cycles)"

    @property
    def name(self) -> str:
        return self._name

    def completed_cycles(self) -> int:
        return len(self._rows)

    def summary(self) -> pd.DataFrame:
        """The frame :meth:`RunStore.summary` gives for the same rows (:func:`ilc.runs.summary.frame`)."""
        return summary_schema.frame(self._rows)

    def write_cycle(self, j: int, trial: TrialResult, row: Mapping[str, Any],
                    u_ff_next: np.ndarray | None) -> None:
        j = _check_cycle_number(j)
        if j != len(self._rows) + 1:
            raise RunError(f"{self!r}: cannot store cycle {j}: the next cycle is {len(self._rows) + 1}")
        self._trials[j] = trial
        if u_ff_next is not None:
            self._feedforward[j + 1] = np.array(u_ff_next, dtype=float)
        self._rows.append({**dict(row), "cycle": j})

    def write_outcome(self, outcome: Mapping[str, Any]) -> None:
        self.meta = {**self.meta, "outcome": dict(outcome)}

    def load_cycle(self, j: int) -> TrialResult:
        if j not in self._trials:
            raise RunError(f"{self!r}: cycle {j} is not completed")
        return self._trials[j]

    def has_feedforward(self, j: int) -> bool:
        return j == 1 or j in self._feedforward

    def load_feedforward(self, j: int) -> np.ndarray:
        if j == 1:
            return self.load_cycle(1).u_ff
        if j not in self._feedforward:
            raise RunError(f"{self!r}: no feedforward for cycle {j}")
        return self._feedforward[j].copy()
