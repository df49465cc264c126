"""pytest fixture for the FMI 2.0 LTI test FMUs (see tests/fmus/build.py).

Use it by importing it into a test module::

    from tests.fmus.fixtures import linear_fmi2_fmu

    def test_something(linear_fmi2_fmu):
        fmu = linear_fmi2_fmu(n=2, q=1)           # Path to Linear_n2_q1.fmu
        cs_only = linear_fmi2_fmu.cosim_only()    # Path to LinearCS.fmu

linear.c is compiled once per test session; every (n, q) FMU packages that
same shared library and is built at most once per session.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.fmus.build import build_cosim_only_fmu, build_linear_fmi2, compile_linear


class LinearFMI2Builder:
    """Callable returning (cached) paths of linear FMI 2.0 FMUs in one directory."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self._library: Path | None = None
        self._fmus: dict[tuple, Path] = {}

    @property
    def library(self) -> Path:
        """The compiled linear.c (built on first use)."""
        if self._library is None:
            self._library = compile_linear(self.directory / "lib" / "linear.so")
        return self._library

    def __call__(self, n: int = 2, q: int = 1, name: str | None = None) -> Path:
        """Model Exchange FMU for an (n, q) system; name defaults to Linear_n<n>_q<q>."""
        name = name or f"Linear_n{n}_q{q}"
        key = ("ME", n, q, name)
        if key not in self._fmus:
            self._fmus[key] = build_linear_fmi2(self.directory / "me", n, q, name=name,
                                                library=self.library)
        return self._fmus[key]

    def cosim_only(self, n: int = 2, q: int = 1, name: str = "LinearCS") -> Path:
        """Co-Simulation-only FMU (no <ModelExchange> element) of the same binary."""
        key = ("CS", n, q, name)
        if key not in self._fmus:
            self._fmus[key] = build_cosim_only_fmu(self.directory / "cs", n, q, name=name,
                                                   library=self.library)
        return self._fmus[key]


@pytest.fixture(scope="session")
def linear_fmi2_fmu(tmp_path_factory) -> LinearFMI2Builder:
    """Session-wide builder of FMI 2.0 LTI FMUs: call it with (n, q) to get an .fmu Path."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not available: cannot build the FMI 2.0 test FMUs")
    return LinearFMI2Builder(tmp_path_factory.mktemp("linear_fmi2"))


class EventFmuBuilder:
    """Callable returning (cached) paths of the event test FMUs (tests/fmus/events_build.py)."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self._fmus: dict[tuple, Path] = {}

    def __call__(self, model: str, version: int = 2, can_get_set_state: bool = True) -> Path:
        from tests.fmus.events_build import build_event_fmu

        key = (model, version, can_get_set_state)
        if key not in self._fmus:
            self._fmus[key] = build_event_fmu(self.directory, model, version,
                                              can_get_set_state=can_get_set_state)
        return self._fmus[key]


@pytest.fixture(scope="session")
def event_fmu(tmp_path_factory) -> EventFmuBuilder:
    """Session-wide builder of the event FMUs: ``event_fmu("ball", 3)`` is a Path."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not available: cannot build the event test FMUs")
    return EventFmuBuilder(tmp_path_factory.mktemp("event_fmus"))
