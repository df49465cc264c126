"""Build an FMU from Modelica, only when its sources changed.

The FMU records a SHA-256 over

* every ``.mo`` and ``package.order`` file of the package (relative path and
  bytes, so renaming a file counts as a change),
* every file of ``ilc/export/`` (a fix in the exporter must reach the FMU),
* the model name and the casadi and pymoca versions,

in ``resources/ilc_source_hash.txt``.  :func:`build_fmu` returns an existing
FMU untouched when its recorded hash equals the current one.  The new FMU is
built in a temporary directory and moved onto ``out_path`` with
``os.replace``, so a reader never sees a half-written file.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from pathlib import Path

from ilc.errors import ModelicaError

#: where an FMU built here records its source hash (:func:`fmu_source_hash`)
HASH_RESOURCE = "resources/ilc_source_hash.txt"
_EXPORTER_DIR = Path(__file__).resolve().parent


def _hashed_files(package_dir: Path) -> list[Path]:
    package_dir = Path(package_dir)
    if package_dir.is_file():
        return [package_dir]
    if not package_dir.is_dir():
        raise ModelicaError(f"{package_dir}: no such Modelica file or package directory")
    return sorted(p for p in package_dir.rglob("*")
                  if p.is_file() and (p.suffix == ".mo" or p.name == "package.order"))


def source_hash(package_dir: str | os.PathLike, model_name: str = "") -> str:
    """SHA-256 (hex) over the Modelica sources, the exporter's own files and the tool versions.

    The versions are the installed distributions' (the same as the modules' ``__version__``): an
    up-to-date FMU is recognised without importing casadi and pymoca (about 0.1 s of ``ilc run``).
    """
    from importlib.metadata import version

    package_dir = Path(package_dir)
    h = hashlib.sha256()
    h.update(f"model={model_name}\ncasadi={version('casadi')}\npymoca={version('pymoca')}\n"
             .encode())
    base = package_dir if package_dir.is_dir() else package_dir.parent
    for f in _hashed_files(package_dir):
        h.update(b"modelica:" + f.relative_to(base).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    for f in sorted(p for p in _EXPORTER_DIR.rglob("*") if p.is_file()
                    and "__pycache__" not in p.parts):
        h.update(b"exporter:" + f.relative_to(_EXPORTER_DIR).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()


def fmu_source_hash(fmu_path: str | os.PathLike) -> str | None:
    """The source hash recorded in an FMU built here, or None (missing file, foreign FMU)."""
    try:
        with zipfile.ZipFile(fmu_path) as z:
            return z.read(HASH_RESOURCE).decode().strip()
    except (FileNotFoundError, KeyError, zipfile.BadZipFile):
        return None


def build_fmu(package_dir: str | os.PathLike, model_name: str, out_path: str | os.PathLike,
              force: bool = False) -> Path:
    """Export ``model_name`` of a Modelica package (or ``.mo`` file) as an FMI 3.0 ME FMU.

    Parameters
    ----------
    package_dir
        A package directory (``package.mo`` + ``package.order``, one class per
        file, sub-packages in sub-folders) or a single ``.mo`` file.
    model_name
        Full dotted name of the model, e.g. ``InjectionMoulding.InjectionUnit``.
    out_path
        Where the ``.fmu`` goes; its folder is created.
    force
        Rebuild even if the FMU at ``out_path`` records the current source hash.

    Returns
    -------
    pathlib.Path
        ``out_path``.  Every failure raises :class:`ilc.errors.ModelicaError`.
    """
    package_dir, out_path = Path(package_dir), Path(out_path)
    digest = source_hash(package_dir, model_name)
    if not force and out_path.is_file() and fmu_source_hash(out_path) == digest:
        return out_path
    from .explicit import to_explicit      # casadi and pymoca: only to build
    from .fmu import write_fmu
    from .parse import generate

    out_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        model, units, descriptions = generate(package_dir, model_name)
        ode = to_explicit(model)
        with tempfile.TemporaryDirectory(prefix="ilc-fmu-", dir=out_path.parent) as tmp:
            build = Path(tmp) / "build"
            build.mkdir()
            fmu = write_fmu(ode, model_name, build, Path(tmp) / out_path.name, digest,
                            f"{model_name} from {package_dir.resolve().name}", units=units,
                            descriptions=descriptions)
            os.replace(fmu, out_path)
    except RuntimeError as exc:  # casadi reports everything as RuntimeError
        raise ModelicaError(f"{package_dir}: casadi failed on model '{model_name}': {exc}") from exc
    return out_path
