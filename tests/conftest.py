"""Shared fixtures: the project's plant FMU, built from modelica/ on demand."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = ROOT / "modelica" / "InjectionMoulding"
MODEL = "InjectionMoulding.InjectionUnit"
FMU_PATH = ROOT / "fmus" / "InjectionUnit.fmu"


@pytest.fixture(scope="session", autouse=True)
def fmu_cache(tmp_path_factory):
    """The tests' FMUs are unpacked into a cache of their own (ilc.plant.instance.unpacked), not the user's."""
    import os

    old = os.environ.get("ILC_FMU_CACHE")
    os.environ["ILC_FMU_CACHE"] = str(tmp_path_factory.mktemp("fmu-cache"))
    yield Path(os.environ["ILC_FMU_CACHE"])
    if old is None:
        os.environ.pop("ILC_FMU_CACHE", None)
    else:
        os.environ["ILC_FMU_CACHE"] = old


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
