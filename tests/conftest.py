"""Shared fixtures: the project's plant FMU, built from modelica/ on demand."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = ROOT / "modelica" / "InjectionMoulding"
MODEL = "InjectionMoulding.InjectionUnit"
FMU_PATH = ROOT / "fmus" / "InjectionUnit.fmu"


@pytest.fixture(scope="session")
def injection_fmu() -> Path:
    """Path to fmus/InjectionUnit.fmu, rebuilt only if modelica/ or the exporter changed."""
    from ilc.export import build_fmu

    return build_fmu(PACKAGE_DIR, MODEL, FMU_PATH)
