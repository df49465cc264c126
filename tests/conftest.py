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


@pytest.fixture(scope="session")
def msd_fmi3(tmp_path_factory) -> Path:
    """FMI 3.0 mass-spring-damper (m=2, k=8, d=1.6; input F, outputs x, states x, v) from the exporter."""
    from ilc.export import build_fmu

    out = tmp_path_factory.mktemp("msd") / "MassSpringDamper.fmu"
    return build_fmu(ROOT / "tests" / "models" / "MassSpringDamper.mo", "MassSpringDamper", out)
