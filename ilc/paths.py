"""Where the workbench finds its own files and puts a user's runs.

One place for every path that is not given by the user:

* the project's Modelica package and the FMU built from it (``plant.fmu: default``);
* the moulds a campaign may name (``mould: technical_part``);
* the folder a run goes to when ``--out`` is not given (``./runs`` of the
  working directory).
"""

from __future__ import annotations

import os
from pathlib import Path

#: repository root (the parent of the ``ilc`` package)
ROOT = Path(__file__).resolve().parents[1]
#: the Modelica package the default FMU is built from, and its top-level model
DEFAULT_PACKAGE = ROOT / "modelica" / "InjectionMoulding"
DEFAULT_MODEL = "InjectionMoulding.InjectionUnit"
#: the FMU that ``plant.fmu: default`` means
DEFAULT_FMU = ROOT / "fmus" / "InjectionUnit.fmu"
#: where a mould name is looked up when there is no ``moulds/`` folder beside the campaign file
PROJECT_MOULDS = ROOT / "campaigns" / "moulds"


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
