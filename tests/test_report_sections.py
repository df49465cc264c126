"""The report shows what was judged and what was run (issue 18): expectations, settings with units,
the mould, the plant's parameters, the disturbances; text left-aligned; rates over the exponential part."""

from __future__ import annotations

import math
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from ilc.campaign import load_campaign
from ilc.report.pages import write_report
from ilc.report.rates import MIN_POINTS, exponential_rate
from ilc.runs.store import RunStore

from .test_store import summary_row, synthetic_trial

ROOT = Path(__file__).resolve().parents[1]


def _store(tmp_path, campaign: str, cycles: int = 12) -> RunStore:
    """A run directory with the resolved shipped ``campaign`` and synthetic cycles (errors x0.8 per cycle)."""
    resolved = load_campaign(ROOT / "campaigns" / campaign).model_dump(mode="json")
    store = RunStore.create(tmp_path, resolved["name"], resolved, {"fmu_sha256": {}})
    for j in range(1, cycles + 1):
        trial = synthetic_trial(j)
        store.write_cycle(j, trial, summary_row(j, trial), synthetic_trial(j + 1).u_ff)
    return store


@pytest.fixture(scope="module")
def frozen(tmp_path_factory, injection_fmu):
    md, page = write_report(_store(tmp_path_factory.mktemp("frozen"), "frozen_sprue.yaml"))
    return md.read_text(), page.read_text()


def test_every_setting_has_its_unit(frozen):
    md, _ = frozen
    for row in ("| controller.u_min | -2496 | 1/min |", "| controller.u_max | 2496 | 1/min |",
                "| ilc.transition | 20 | ms |", "| switch.sp | 77 | bar |", "| controller.K_px | 90 | 1/min/mm |",
                "| ilc.q_x | 1 | 1 |", "| ilc.solver | riccati |  |"):
        assert row in md, row
    settings = md.split("## Settings", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in settings.splitlines() if r.startswith("| ") and not r.startswith("| campaign key")]
    for r in rows:          # a number with a fractional part is never shown without a unit
        key, value, unit = (c.strip() for c in r.strip("|").split("|"))
        if re.fullmatch(r"-?[\d.]+(e[-+]?\d+)?", value) and not re.fullmatch(r"-?\d+", value):
            assert unit, r


def test_the_expectations_section_lists_each_check_its_bound_and_its_result(frozen):
    md, _ = frozen
    part = md.split("## Expectations", 1)[1].split("\n## ", 1)[0]
    # 12 of the campaign's 100 cycles: the within check needs cycle 45, the final ones cycle 100
    assert "| SKIPPED | expect.within | e_x_max <= 0.1 mm and e_p_max <= 1 bar by cycle 45 |" in part
    assert "| SKIPPED | expect.final.J_ex | J_ex of the last cycle below 0.2 mm^2 |" in part
    assert "| PASSED | expect.no_failed_trial | every trial ended with status ok | 12 trials ok |" in part
    assert "1 passed, 0 failed, 4 skipped, of 5" in part


def test_the_mould_and_the_plants_parameters_in_the_fmus_units(frozen):
    md, _ = frozen
    part = md.split("## Mould and plant", 1)[1].split("\n## ", 1)[0]
    assert "technical_part" in part and "technical_part.yaml" in part
    # the mould's K_melt, 1.5e9 Pa in SI, in the unit the FMU declares (Pa), scaled to a readable prefix
    assert re.search(r"\| mould\.K_melt \| 1\.5 \| 1\.5 \| GPa \| mould \| Bulk modulus of the melt", part), part


def test_the_disturbances(frozen, tmp_path, injection_fmu):
    md, _ = frozen
    part = md.split("## Disturbances", 1)[1].split("\n## ", 1)[0]
    assert "| parameters | 45 | mould.open = 0 1 |" in part
    machine = write_report(_store(tmp_path, "machine.yaml", cycles=2))[0].read_text()
    part = machine.split("## Disturbances", 1)[1].split("\n## ", 1)[0]
    assert "x: 0.02 mm" in part and "p: 0.3 bar" in part and "seed 1" in part
    plant = machine.split("## Mould and plant", 1)[1].split("\n## ", 1)[0]
    assert re.search(r"\| mould\.K_melt \| 1\.8 \| 1\.5 \| GPa \| campaign \|", plant), plant


class _Cells(HTMLParser):
    def __init__(self):
        super().__init__()
        self.cells, self._cls, self._text = [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == "td":
            self._cls, self._text = dict(attrs).get("class"), ""

    def handle_data(self, data):
        if self._text is not None:
            self._text += data

    def handle_endtag(self, tag):
        if tag == "td":
            self.cells.append((self._cls, self._text))
            self._text = None


def test_text_cells_are_left_aligned_numbers_right(frozen):
    _, page = frozen
    p = _Cells()
    p.feed(page)
    right = [t for c, t in p.cells if c == "num"]
    assert right and all(re.fullmatch(r"-?[\d.]+(e[-+]?\d+)?|-", t) for t in right), right
    assert any(t == "riccati" and c is None for c, t in p.cells)
    assert "td.num { text-align: right" in page and "text-align: left" in page


# ----------------------------------------------------------------- the fitted rate


def _curve(plateau: int, rate: float, fall: int, floor: int, j0: float = 1e4) -> np.ndarray:
    """A cost with a plateau (cycles 1..plateau), an exponential fall by ``rate``, then a flat floor."""
    J = [j0] * plateau
    for _ in range(fall):
        J.append(J[-1] * rate)
    J += [J[-1]] * floor
    return np.asarray(J)


def test_the_rate_is_fitted_over_the_exponential_part_only():
    J = _curve(plateau=15, rate=0.7, fall=26, floor=40)          # the paper's Figure 7 shape
    r = exponential_rate(J)
    assert r.rate == pytest.approx(0.7, rel=1e-9)                 # exact data: the exact rate
    # the fall runs from cycle 15 (the last of the plateau) to cycle 40, the first within 2x the floor
    assert (r.first, r.last) == (15, 40)
    assert r.text() == "x0.700 per cycle (fitted over cycles 15-40)"
    assert r.cycles_per_decade == pytest.approx(math.log(0.1) / math.log(0.7))


def test_a_rate_fitted_through_the_plateau_would_miss_the_data():
    """The reason for the range: through cycles 2-41 the line is off by a factor of 3 or more."""
    J = _curve(plateau=15, rate=0.7, fall=26, floor=40)
    k = np.arange(2, 42)
    slope, icpt = np.polyfit(k, np.log(J[1:41]), 1)
    assert np.max(np.abs(np.log(J[1:41]) - (icpt + slope * k))) > math.log(3)
    r = exponential_rate(J)
    fit = r.line(np.arange(r.first, r.last + 1))
    np.testing.assert_allclose(fit, J[r.first - 1:r.last], rtol=1e-9)


def test_noise_on_the_fall_still_gives_the_rate():
    rng = np.random.default_rng(3)
    J = _curve(plateau=5, rate=0.8, fall=40, floor=10) * np.exp(rng.normal(0, 0.05, 55))
    r = exponential_rate(J)
    assert r.rate == pytest.approx(0.8, abs=0.01)     # 5 % scatter over 40 cycles: the slope to about 1 %


@pytest.mark.parametrize("J", [[1e3, 1e2, 10, 1], [1e4, 1e3, 1e2, 1e1, 1.0, 1.0, 1.0],
                               [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]])
def test_no_rate_from_fewer_than_five_points(J):
    r = exponential_rate(np.asarray(J, dtype=float))
    assert r.rate is None and r.text().startswith("no rate: ")
    assert MIN_POINTS == 5
