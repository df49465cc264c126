"""Where the workbench finds its own files and puts a user's runs.

One place for every path that is not given by the user:

* the project's Modelica package and the FMU built from it (``plant.fmu: default``);
* the shipped campaigns, and the moulds a campaign may name (``mould: technical_part``);
* the folder a run goes to when ``--out`` is not given (``./runs`` of the
  working directory);
* the user's cache folder (``$XDG_CACHE_HOME/ilc``, default ``~/.cache/ilc``)
  for what is built on first use: the compiled kernel, and the default FMU
  of an installed package.

Two layouts, told apart by the folders themselves:

* **a source tree** (a clone; ``pip install -e .`` or ``PYTHONPATH``): the
  repository root's ``campaigns/`` and ``modelica/``, and the FMU at
  ``fmus/InjectionUnit.fmu``, as ``make`` builds it;
* **an installed package** (``pip install .``, a wheel): the same folders
  shipped as package data under ``ilc/shipped/`` (see ``pyproject.toml``),
  and the FMU built into the cache as ``fmus/InjectionUnit-<hash>.fmu``,
  the hash over the shipped Modelica sources and the ilc version, so that
  two installed versions never share (or fight over) one FMU.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ilc import __version__

_PACKAGE = Path(__file__).resolve().parent
#: repository root in a source tree (the parent of the ``ilc`` package); site-packages when installed
ROOT = _PACKAGE.parent
#: True when ilc runs from a source tree (the root has the project's own folders), False when installed
SOURCE_TREE = all((ROOT / name).exists() for name in ("pyproject.toml", "campaigns", "modelica"))
_DATA = ROOT if SOURCE_TREE else _PACKAGE / "shipped"

#: the shipped campaigns (paper.yaml, frozen_sprue.yaml, machine.yaml, thin_wall.yaml) and their moulds/
CAMPAIGNS = _DATA / "campaigns"
#: where a mould name is looked up when there is no ``moulds/`` folder beside the campaign file
PROJECT_MOULDS = CAMPAIGNS / "moulds"
#: the Modelica package the default FMU is built from, and its top-level model
DEFAULT_PACKAGE = _DATA / "modelica" / "InjectionMoulding"
DEFAULT_MODEL = "InjectionMoulding.InjectionUnit"


def cache_dir() -> Path:
    """The user's cache folder for what ilc builds on first use: ``$XDG_CACHE_HOME/ilc``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ilc"


def _sources_key(package: Path) -> str:
    """A short hash of the Modelica sources (names and bytes) and the ilc version."""
    h = hashlib.sha256(f"ilc={__version__}\n".encode())
    for f in sorted(p for p in package.rglob("*") if p.is_file()):
        h.update(f.relative_to(package).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


#: the FMU that ``plant.fmu: default`` means (built by ``ilc build-fmu``, or by a run that needs it)
DEFAULT_FMU = (ROOT / "fmus" / "InjectionUnit.fmu" if SOURCE_TREE
               else cache_dir() / "fmus" / f"InjectionUnit-{_sources_key(DEFAULT_PACKAGE)}.fmu")


def runs_dir() -> Path:
    """The default parent of run directories: ``./runs`` of the working directory."""
    return Path.cwd() / "runs"


def display_path(path: Path | str) -> str:
    """A path as the user would like to read it: relative to the cwd when below it."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel
