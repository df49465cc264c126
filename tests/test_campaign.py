"""Campaign files (ilc.campaign) and their references (ilc.loop.reference).

The expected SI numbers are worked out by hand from the paper's section 5
(K_px = 90 1/min/mm = 90/60/1e-3 (1/s)/m, ...), not taken from pint, so a
wrong conversion cannot agree with itself.  Problems are checked for the
file, the line, the key path and the words that tell the user what to fix.
"""

from __future__ import annotations

import json
import math
import shutil
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

import ilc.paths as paths_module
from ilc.campaign import Campaign, describe_schema, load_campaign, validate_campaign
from ilc.campaign import display_path as shown
from ilc.errors import CampaignError
from ilc.loop.reference import references

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = ROOT / "campaigns"
PAPER = CAMPAIGNS / "paper.yaml"
DATA = Path(__file__).resolve().parent / "data"
SHIPPED = ["paper", "frozen_sprue", "machine", "thin_wall"]

# float tolerance for unit conversions: a handful of roundings of a product
REL = 1e-12


def write(dir_: Path, name: str, text: str) -> Path:
    path = dir_ / name
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def on_paper(tmp_path: Path, body: str, name: str = "c.yaml") -> Path:
    """A campaign file in tmp_path that extends the shipped paper.yaml."""
    return write(tmp_path, name, f"name: t\nextends: {PAPER}\n" + textwrap.dedent(body).lstrip("\n"))


def problems_of(path: Path, **kw) -> list[str]:
    with pytest.raises(CampaignError) as info:
        load_campaign(path, **kw)
    return info.value.problems


def one_problem(path: Path, **kw) -> str:
    problems = problems_of(path, **kw)
    assert len(problems) == 1, problems
    return problems[0]


# ---------------------------------------------------------------------------
# the shipped campaigns
# ---------------------------------------------------------------------------

def test_paper_resolves_to_si():
    c = load_campaign(PAPER)
    assert c.name == "paper"
    assert c.source == str(PAPER)
    tr = c.trajectories
    assert tr.T_a == pytest.approx(1e-3, rel=REL)
    assert tr.duration == pytest.approx(4.0, rel=REL)
    assert tr.N == 4000
    assert c.switch.sp == pytest.approx(77e5, rel=REL)
    assert c.switch.cost == "auto"
    ctl = c.controller
    assert ctl.K_px == pytest.approx(90 / 60 / 1e-3, rel=REL)     # (1/s)/m
    assert ctl.K_pp == pytest.approx(10 / 60 / 1e5, rel=REL)      # (1/s)/Pa
    assert ctl.u_min == pytest.approx(-2496 / 60, rel=REL)        # 1/s
    assert ctl.u_max == pytest.approx(2496 / 60, rel=REL)
    ilc = c.ilc
    assert (ilc.q_x, ilc.q_p, ilc.q_u, ilc.eta) == (1.0, 0.1, 1e-6, 0.15)  # bare, the paper's scaling
    assert ilc.transition == pytest.approx(0.02, rel=REL)
    assert (ilc.cycles, ilc.relinearise, ilc.solver, ilc.reject, ilc.divergence) == (100, 5, "riccati", None, 10.0)
    assert ilc.linearisation.model_dump() == {"method": "fast", "central": False, "rel_step": 1e-6, "switch": "fixed"}
    # the paper's step and guard: fixed eta, no constraints, the first cycle over the factor stops
    assert (ilc.constraints, ilc.divergence_cycles) == (None, 1)
    assert tr.x.kind == "piecewise" and tr.x.start == 0.0
    assert [(s.kind, s.rate, s.until) for s in tr.x.segments] == [("ramp", pytest.approx(0.055), 4.0)]
    assert tr.x.smooth == pytest.approx(0.05)
    assert tr.p.kind == "staircase" and tr.p.rise == pytest.approx(0.08) and tr.p.start == pytest.approx(77e5)
    assert [(s.t, s.value) for s in tr.p.steps] == [
        (pytest.approx(1.38), pytest.approx(96e5)), (pytest.approx(2.4), pytest.approx(80e5)),
        (pytest.approx(3.2), pytest.approx(64e5))]
    assert c.disturbances == ()


def test_paper_plant_is_the_project_fmu_with_the_technical_part():
    c = load_campaign(PAPER)
    assert c.plant.fmu == str(ROOT / "fmus" / "InjectionUnit.fmu")
    # no unit in the campaign: the FMU's declared one (ours: SI by rule, ilc.plant.description.si_by_rule)
    assert {r: (v.name, v.scale) for r, v in c.plant.roles} == {"u": ("u", None), "x": ("x", None), "p": ("p", None)}
    assert [v.name for v in c.plant.record] == ["n", "p_melt", "p_cav", "V_fill"]
    assert c.plant.integrator.method == "rk4" and c.plant.integrator.substeps == 4
    assert c.mould.name == "technical_part"
    assert c.mould.source == str(CAMPAIGNS / "moulds" / "technical_part.yaml")
    # the mould's parameters are merged into the plant's, in SI
    mould = yaml.safe_load((CAMPAIGNS / "moulds" / "technical_part.yaml").read_text())["parameters"]
    assert set(mould) <= set(c.plant.parameters)
    assert c.plant.parameters["mould.K_melt"] == pytest.approx(1.5e9, rel=REL)
    assert c.plant.parameters["mould.Q_ref"] == pytest.approx(50e-6, rel=REL)   # 50 cm^3/s
    assert c.plant.parameters["mould.open"] == 1.0
    assert c.model == c.plant                      # no model section: the model is the plant


def test_machine_perturbs_the_plant_only():
    c = load_campaign(CAMPAIGNS / "machine.yaml")
    nominal = load_campaign(PAPER).plant.parameters
    assert c.name == "machine"
    assert c.plant.parameters["mould.K_melt"] == pytest.approx(1.2 * nominal["mould.K_melt"], rel=1e-9)
    assert c.plant.parameters["mould.Q_ref"] == pytest.approx(0.8 * nominal["mould.Q_ref"], rel=1e-9)
    assert c.model.parameters == nominal
    assert c.model.fmu == c.plant.fmu and c.model.roles == c.plant.roles
    (noise,) = c.disturbances
    assert (noise.kind, noise.x, noise.p, noise.seed, noise.cycles) == (
        "noise", pytest.approx(2e-5, rel=REL), pytest.approx(0.3e5, rel=REL), 1, None)
    # everything else is the paper's
    assert c.trajectories == load_campaign(PAPER).trajectories
    assert c.sources[:2] == (str(CAMPAIGNS / "machine.yaml"), str(PAPER))


def test_frozen_sprue_and_thin_wall():
    c = load_campaign(CAMPAIGNS / "frozen_sprue.yaml")
    assert c.name == "frozen_sprue" and c.ilc.reject == 10.0
    (d,) = c.disturbances
    assert (d.kind, d.cycles, d.parameters) == ("parameters", (45,), {"mould.open": 0.0})
    t = load_campaign(CAMPAIGNS / "thin_wall.yaml")
    assert t.name == "thin_wall" and t.mould.name == "thin_wall"
    assert t.plant.parameters["mould.Q_ref"] == pytest.approx(30e-6, rel=REL)
    assert t.controller == load_campaign(PAPER).controller


@pytest.mark.parametrize("name", SHIPPED)
def test_round_trip_through_json(name):
    c = load_campaign(CAMPAIGNS / f"{name}.yaml")
    dumped = c.model_dump(mode="json")
    assert Campaign.model_validate(dumped) == c
    # as a run directory stores it (YAML) and as it travels to a worker (JSON text)
    assert Campaign.model_validate(yaml.safe_load(yaml.safe_dump(dumped))) == c
    assert Campaign.model_validate(json.loads(json.dumps(dumped))) == c


def test_resolved_campaign_is_frozen_and_strict():
    c = load_campaign(PAPER)
    with pytest.raises(Exception):
        c.name = "other"
    dumped = c.model_dump(mode="json")
    dumped["ilc"]["typo"] = 1
    with pytest.raises(Exception, match="typo"):
        Campaign.model_validate(dumped)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_campaigns_match_the_fmu(name, injection_fmu):
    assert injection_fmu == ROOT / "fmus" / "InjectionUnit.fmu"
    assert validate_campaign(CAMPAIGNS / f"{name}.yaml") == []


# ---------------------------------------------------------------------------
# references
# ---------------------------------------------------------------------------

def test_paper_references():
    c = load_campaign(PAPER)
    r = references(c)
    assert (r.N, r.T_a) == (4000, pytest.approx(1e-3))
    assert r.t.shape == r.w_x.shape == r.w_p.shape == (4001,)
    assert r.t[-1] == pytest.approx(4.0)
    # the ramp: 55 mm/s from 0 mm, its start rounded over 50 ms (moving average of
    # 51 samples): from then on w_x(t) = 0.055 (t - 0.025) exactly, up to rounding
    assert r.w_x[0] == 0.0
    late = r.t >= 0.05
    np.testing.assert_allclose(r.w_x[late], 0.055 * (r.t[late] - 0.025), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(r.w_x)[60:] / r.T_a, 0.055, rtol=1e-9)
    # the staircase: sp = 77 bar up to 1.38 s, then 80 ms linear rises to 96, 80, 64 bar
    expected = {0: 77e5, 1380: 77e5, 1420: 86.5e5, 1460: 96e5, 2399: 96e5, 2440: 88e5,
                2480: 80e5, 3199: 80e5, 3280: 64e5, 4000: 64e5}
    assert {k: r.w_p[k] for k in expected} == pytest.approx(expected, rel=1e-12)


def test_smooth_start_is_a_constant_acceleration_blend(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          x:
            start: 10 mm
            segments:
              - {hold: true, until: 1 s}
              - {ramp: 60 mm/s, until: 4 s}
            smooth: 100 ms
    """)
    r = references(load_campaign(path))
    a = np.diff(r.w_x, 2) / r.T_a ** 2           # acceleration, m/s^2
    blend = (r.t[1:-1] > 1.0 + 2e-3) & (r.t[1:-1] < 1.1 - 2e-3)
    # a moving average of m+1 = 101 samples turns the corner into a parabola with
    # acceleration rate / ((m+1) T_a) = 0.06 / 0.101 m/s^2 (exact up to rounding)
    np.testing.assert_allclose(a[blend], 0.06 / 0.101, rtol=1e-6)
    assert np.all(np.abs(a[r.t[1:-1] < 0.99]) < 1e-9)  # at rest before the corner
    assert r.w_x[0] == pytest.approx(0.010)


def test_staircase_rise_and_step_between_samples(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          p:
            start: 10 bar
            steps:
              - {t: 1.0005 s, value: 20 bar}    # between samples 1000 and 1001
              - {t: 2 s, value: 30 bar}
            rise: 10 ms
    """)
    r = references(load_campaign(path))
    # linear over [t, t + rise] from the previous value
    assert r.w_p[1000] == pytest.approx(10e5)
    assert r.w_p[1001] == pytest.approx(10e5 + 10e5 * 0.0005 / 0.010)
    assert r.w_p[1006] == pytest.approx(10e5 + 10e5 * 0.0055 / 0.010)
    assert r.w_p[1010] == pytest.approx(10e5 + 10e5 * 0.0095 / 0.010)
    assert r.w_p[1011] == pytest.approx(20e5)
    assert r.w_p[2005] == pytest.approx(25e5)
    assert r.w_p[2010] == pytest.approx(30e5) and r.w_p[-1] == pytest.approx(30e5)
    no_rise = references(load_campaign(path, overrides={"trajectories": {"p": {"rise": "0 s"}}}))
    assert no_rise.w_p[1000] == pytest.approx(10e5) and no_rise.w_p[1001] == pytest.approx(20e5)


def test_piecewise_ramp_hold_to(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          duration: 10 ms
          x:
            start: 1 mm
            segments:
              - {ramp: 100 mm/s, until: 4 ms}   # 1 mm -> 1.4 mm
              - {hold: true, until: 6 ms}
              - {to: 0.4 mm, until: 10 ms}      # down 1 mm in 4 ms
            smooth: 0 ms                        # the sharp corners themselves
          p: {start: 0 bar, steps: []}
    """)
    r = references(load_campaign(path))
    expected_mm = [1.0, 1.1, 1.2, 1.3, 1.4, 1.4, 1.4, 1.15, 0.9, 0.65, 0.4]
    np.testing.assert_allclose(r.w_x, np.array(expected_mm) * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r.w_p, 0.0)


def test_csv_reference_interpolated_and_carried_in_the_campaign(tmp_path):
    shutil.copy(DATA / "refs.csv", tmp_path / "refs.csv")
    path = on_paper(tmp_path, """
        trajectories:
          duration: 10 ms
          x: {csv: refs.csv, time_column: t_ms, time_unit: ms, column: x_mm, unit: mm}
          p: {csv: refs.csv, time_column: t_ms, time_unit: ms, column: p_bar, unit: bar}
    """)
    c = load_campaign(path)
    assert c.trajectories.x.source == str(tmp_path / "refs.csv")
    (tmp_path / "refs.csv").unlink()   # the resolved campaign carries the table itself
    r = references(Campaign.model_validate(c.model_dump(mode="json")))
    # refs.csv: x 0 -> 2 mm over 0..4 ms, then 2 mm; p 0 -> 40 bar over 0..4 ms, -> 100 bar at 10 ms
    np.testing.assert_allclose(r.w_x * 1e3, [0, 0.5, 1, 1.5, 2, 2, 2, 2, 2, 2, 2], atol=1e-12)
    np.testing.assert_allclose(r.w_p / 1e5, [0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100], atol=1e-9)


# ---------------------------------------------------------------------------
# extends and overrides
# ---------------------------------------------------------------------------

def test_overrides_deep_merge_last():
    c = load_campaign(PAPER, overrides={"ilc": {"cycles": 5}, "plant": {"parameters": {"mould.open": 0.5}}})
    assert c.ilc.cycles == 5
    assert c.ilc.eta == 0.15                                  # siblings kept
    assert c.plant.parameters["mould.open"] == 0.5
    assert c.plant.parameters["mould.K_melt"] == pytest.approx(1.5e9)   # the mould's others kept


def test_extends_chain_merges_mappings_and_replaces_lists(tmp_path):
    write(tmp_path, "a.yaml", f"""
        name: a
        extends: {PAPER}
        disturbances:
          - {{kind: noise, x: 1 mm}}
          - {{kind: drift, parameter: mould.K_melt, per_cycle: 0.2 %}}
    """)
    path = write(tmp_path, "b.yaml", """
        name: b
        extends: a.yaml
        controller: {K_px: 45 1/min/mm}
        disturbances:
          - {kind: parameters, cycles: [3, 7-9], parameters: {mould.open: 0}}
    """)
    c = load_campaign(path)
    assert c.name == "b"
    assert c.controller.K_px == pytest.approx(750.0) and c.controller.K_pp == pytest.approx(10 / 60 / 1e5)
    (d,) = c.disturbances                                     # the list replaced a's
    assert d.cycles == (3, 7, 8, 9)
    a = load_campaign(tmp_path / "a.yaml")
    assert a.disturbances[1].per_cycle == pytest.approx(0.002)   # '%' means 0.01
    assert a.disturbances[0].x == pytest.approx(1e-3)
    assert c.sources[:3] == (str(path), str(tmp_path / "a.yaml"), str(PAPER))


def test_extends_cycle_is_a_problem(tmp_path):
    write(tmp_path, "a.yaml", "name: a\nextends: b.yaml\n")
    write(tmp_path, "b.yaml", "name: b\nextends: a.yaml\n")
    problems = problems_of(tmp_path / "a.yaml")
    assert any("b.yaml:2: extends: expected a chain of files without cycles" in p and "a.yaml" in p
               for p in problems), problems


def test_extends_missing_file(tmp_path):
    path = write(tmp_path, "c.yaml", "name: c\nextends: nowhere.yaml\n")
    problems = problems_of(path)
    assert f"{shown(path)}:2: extends: expected a campaign file, found no file at {shown(tmp_path / 'nowhere.yaml')}" \
        in problems


def test_line_comes_from_the_file_that_defined_the_key(tmp_path):
    write(tmp_path, "parent.yaml", f"""
        name: parent
        extends: {PAPER}
        ilc:
          eta: -1
          q_x: 2
    """)
    child = write(tmp_path, "child.yaml", """
        name: child
        extends: parent.yaml
        ilc:
          q_x: oops
    """)
    problems = problems_of(child)
    assert len(problems) == 2, problems
    assert "parent.yaml:4: ilc.eta: expected a learning gain 0 < eta <= 1 or 'auto', found -1" in problems[1]
    assert "child.yaml:4: ilc.q_x: expected a valid number, found oops" in problems[0]


def test_bad_override_is_reported_as_an_override():
    msg = one_problem(PAPER, overrides={"ilc": {"cycles": 0}})
    assert msg == "overrides: ilc.cycles: expected a value greater than or equal to 1, found 0"


# ---------------------------------------------------------------------------
# bad input: every problem names file, line, key, expected and found
# ---------------------------------------------------------------------------

def test_unknown_key_with_path_and_line(tmp_path):
    path = on_paper(tmp_path, """
        ilc:
          eta: 0.2
          cycels: 5
    """)
    with pytest.raises(CampaignError, match=r"c\.yaml:5: ilc\.cycels: expected one of the keys q_x, .*"
                                            r"found unknown key 'cycels' \(did you mean 'cycles'\?\)"):
        load_campaign(path)


def test_unknown_top_level_key(tmp_path):
    path = on_paper(tmp_path, "weights: {q_x: 1}\n")
    assert "c.yaml:3: weights: expected one of the keys name, description, extends, plant" in one_problem(path)


def test_missing_unit_is_an_error(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          x:
            start: 5
            segments: [{ramp: 55 mm/s, until: 4 s}]
    """)
    assert one_problem(path).endswith(
        "c.yaml:5: trajectories.x.start: expected a length with a unit (e.g. 10 mm), found the bare number 5")


def test_wrong_dimension(tmp_path):
    path = on_paper(tmp_path, "trajectories:\n  T_a: 55 mm/s\n")
    with pytest.raises(CampaignError, match=r"c\.yaml:4: trajectories\.T_a: expected a time, found 55 mm/s$"):
        load_campaign(path)


def test_unknown_unit_and_angle_units(tmp_path):
    path = on_paper(tmp_path, "switch: {sp: 77 barr}\ncontroller: {u_max: 2496 rpm}\n")
    problems = problems_of(path)
    assert len(problems) == 1
    assert "c.yaml:3: switch.sp: expected a pressure, found 77 barr (unknown unit 'barr')" in problems[0]


@pytest.mark.parametrize("unit, per_second", [("1/min", 1 / 60), ("rpm", 1 / 60), ("revolution/min", 1 / 60),
                                              ("rad/s", 1 / (2 * math.pi)), ("1/s", 1.0)])
def test_angles_count_in_revolutions_in_campaigns_as_in_fmus(unit, per_second):
    # one rule (ilc.units.si_conversion): what a campaign writes converts as an FMU's declared unit does
    from ilc.campaign import quantity_to_si, unit_scale
    from ilc.plant.description import from_pint

    assert unit_scale(unit, "speed") == pytest.approx(per_second, rel=1e-15)
    assert quantity_to_si(f"2496 {unit}", "speed") == pytest.approx(2496 * per_second, rel=1e-15)
    assert from_pint(unit, unit).factor == pytest.approx(per_second, rel=1e-15)


def test_required_keys(tmp_path):
    path = write(tmp_path, "c.yaml", "description: nothing else\nmould: {name: m}\n")
    problems = problems_of(path)
    assert problems == [f"{shown(path)}:1: name: expected a value (this key is required), found nothing",
                        f"{shown(path)}:1: trajectories: expected a value (this key is required), found nothing"]


def test_non_monotonic_staircase(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          p:
            steps:
              - {t: 2 s, value: 96 bar}
              - {t: 1.5 s, value: 80 bar}
              - {t: 5 s, value: 60 bar}
    """)
    problems = problems_of(path)
    assert len(problems) == 2, problems
    assert problems[0].endswith("c.yaml:7: trajectories.p.steps[1].t: expected a time after the previous "
                                "step's (2 s), found 1.5 s")
    assert "c.yaml:8: trajectories.p.steps[2].t: expected a time within the cycle [0 s, 4 s), found 5 s" \
        in problems[1]


def test_rise_longer_than_the_gap_between_steps(tmp_path):
    path = on_paper(tmp_path, "trajectories:\n  p: {rise: 1 s}\n")
    assert "trajectories.p.rise: expected a rise no longer than the gap between steps" in one_problem(path)


def test_segments_must_increase_and_cover_the_cycle(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          x:
            segments:
              - {ramp: 55 mm/s, until: 2 s}
              - {hold: true, until: 1 s}
              - {hold: true, to: 1 mm, until: 3 s}
    """)
    problems = problems_of(path)
    assert any(p.endswith("c.yaml:7: trajectories.x.segments[1].until: expected a time after the previous "
                          "segment's end (2 s), found 1 s") for p in problems), problems
    assert any("c.yaml:8: trajectories.x.segments[2]: expected exactly one of ramp, hold or to, found hold and to"
               in p for p in problems), problems
    assert any("c.yaml:8: trajectories.x.segments[2].until: expected the segments to cover the cycle" in p
               for p in problems), problems


def test_duration_must_be_whole_samples_and_limits_ordered(tmp_path):
    path = on_paper(tmp_path, """
        trajectories: {duration: 4.0005 s}
        controller: {u_min: 100 1/min, u_max: 50 1/min}
    """)
    problems = problems_of(path)
    assert "c.yaml:3: trajectories.duration: expected a whole number (>= 1) of sample times" in problems[0]
    assert problems[1].endswith("c.yaml:4: controller.u_max: expected more than u_min (100 1/min), found 50 1/min")


def test_duplicate_key(tmp_path):
    path = on_paper(tmp_path, "ilc: {cycles: 100}\nilc: {cycles: 120}\n")
    assert "c.yaml:4: ilc: expected each key once, found it again" in one_problem(path)


def test_yaml_syntax_error(tmp_path):
    path = write(tmp_path, "c.yaml", "name: c\nilc: {cycles: 3\n")
    assert one_problem(path).startswith(f"{path}:") and "expected valid YAML" in one_problem(path)


def test_role_units(tmp_path):
    path = on_paper(tmp_path, """
        plant:
          roles:
            u: {name: nCmd, unit: 1/min}
            p: {name: p_bar, unit: bar}
    """)
    c = load_campaign(path)
    assert (c.plant.roles.u.name, c.plant.roles.u.scale) == ("nCmd", pytest.approx(1 / 60))
    assert c.plant.roles.p.scale == pytest.approx(1e5) and c.plant.roles.x.scale is None
    assert c.model.roles == c.plant.roles
    bad = on_paper(tmp_path, "plant:\n  roles:\n    x: {name: x, unit: bar}\n", name="bad.yaml")
    assert one_problem(bad).endswith("bad.yaml:5: plant.roles.x.unit: expected a unit of a length, found bar")


def test_missing_mould(tmp_path):
    path = on_paper(tmp_path, "mould: technical_prat\n")
    msg = one_problem(path)
    assert "c.yaml:3: mould: expected a mould file" in msg and "did you mean 'technical_part'" in msg
    # a moulds/ folder beside the campaign file comes first
    (tmp_path / "moulds").mkdir()
    write(tmp_path / "moulds", "technical_prat.yaml", "name: technical_prat\nparameters: {mould.open: 0.5}\n")
    c = load_campaign(path)
    assert c.mould.source == str(tmp_path / "moulds" / "technical_prat.yaml")
    assert c.plant.parameters == {"mould.open": 0.5}


def test_csv_missing_file(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          x: {csv: nothere.csv, time_unit: s, column: x, unit: mm}
    """)
    assert one_problem(path).endswith(
        f"c.yaml:4: trajectories.x.csv: expected a CSV file, found no file at {shown(tmp_path / 'nothere.csv')}")


def test_csv_bad_column_and_bad_values(tmp_path):
    path = on_paper(tmp_path, f"""
        trajectories:
          duration: 10 ms
          x: {{csv: {DATA / 'refs.csv'}, time_column: t_ms, time_unit: ms, column: x_mmm, unit: mm}}
          p: {{csv: {DATA / 'refs_not_numeric.csv'}, time_column: t_ms, time_unit: ms, column: x_mm, unit: bar}}
    """)
    problems = problems_of(path)
    assert len(problems) == 2, problems
    assert "c.yaml:5: trajectories.x.column: expected a column of" in problems[0]
    assert "(t_ms, x_mm, p_bar), found 'x_mmm'; did you mean 'x_mm'?" in problems[0]
    assert "c.yaml:6: trajectories.p.column: expected numbers in column 'x_mm'" in problems[1]
    assert "found two on line 3" in problems[1]


def test_csv_must_cover_the_cycle(tmp_path):
    path = on_paper(tmp_path, f"""
        trajectories:
          x: {{csv: {DATA / 'refs.csv'}, time_column: t_ms, time_unit: ms, column: x_mm, unit: mm}}
    """)
    assert "trajectories.x.csv: expected times covering the cycle [0 s, 4 s]" in one_problem(path)


def test_several_problems_at_once(tmp_path):
    path = on_paper(tmp_path, """
        trajectories:
          T_a: 1
          p:
            steps:
              - {t: 2 s, value: 96 bar}
              - {t: 1 s, value: 80 bar}
        switch: {sp: 77 mm}
        ilc: {solver: newton, cycles: many}
        disturbances:
          - {kind: wind}
          - {kind: noise, x: 1 bar}
    """)
    problems = problems_of(path)
    expected = [
        "c.yaml:4: trajectories.T_a: expected a time with a unit",
        "c.yaml:8: trajectories.p.steps[1].t: expected a time after the previous step's",
        "c.yaml:9: switch.sp: expected a pressure, found 77 mm",
        "c.yaml:10: ilc.cycles: expected a valid integer, found many",
        "c.yaml:10: ilc.solver: expected 'lifted' or 'riccati', found newton",
        "c.yaml:12: disturbances[0]: expected a mapping with kind: parameters, noise or drift, found {kind: wind}",
        "c.yaml:13: disturbances[1].x: expected a length, found 1 bar",
    ]
    assert len(problems) == len(expected), problems
    for text, problem in zip(expected, problems):
        assert text in problem
    # the same list, with the FMU checks as well, from validate_campaign
    assert validate_campaign(path, check_fmu=False) == problems


# ---------------------------------------------------------------------------
# FMU checks (validate_campaign)
# ---------------------------------------------------------------------------

LAG_MO = """
model Lag "Tiny plant for the campaign tests"
  parameter Real K = 2.0 "Gain";
  parameter Real T = 0.5 "Time constant in s";
  input Real u "Input";
  output Real x(start = 0, fixed = true) "Position";
  output Real p "Pressure";
equation
  T*der(x) = K*u - x;
  p = 10*x;
end Lag;
"""

_VARIABLES_XML = """
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="K" valueReference="1" causality="parameter" variability="tunable" start="2"/>
    <Float64 name="T" valueReference="2" causality="parameter" variability="tunable" start="0.5"/>
    <Float64 name="u" valueReference="3" causality="input" start="0"/>
    <Float64 name="x" valueReference="4" causality="output"/>
    <Float64 name="p" valueReference="5" causality="output"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="4"/>
    <Output valueReference="5"/>
  </ModelStructure>
"""


def _xml_only_fmu(path: Path, interface: str) -> Path:
    """An FMU holding modelDescription.xml and a stand-in binary (ELF magic only): enough for
    read_model_description and for validate's look at the binary, not for loading."""
    xml = (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="3.0" modelName="Lag" '
           f'instantiationToken="{{00000000-0000-0000-0000-000000000000}}">\n'
           f'  <{interface} modelIdentifier="Lag"/>{_VARIABLES_XML}</fmiModelDescription>\n')
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", xml)
        z.writestr("binaries/x86_64-linux/Lag.so", b"\x7fELF stand-in")
    return path


@pytest.fixture(scope="module")
def lag_fmu(tmp_path_factory) -> Path:
    """A tiny model-exchange FMU (u -> x, p; parameters K, T), built from Modelica if the exporter works."""
    out = tmp_path_factory.mktemp("lag")
    try:
        from ilc.errors import ModelicaError
        from ilc.export import build_fmu

        (out / "Lag.mo").write_text(LAG_MO)
        return build_fmu(out / "Lag.mo", "Lag", out / "Lag.fmu")
    except (ImportError, ModelicaError):
        return _xml_only_fmu(out / "Lag.fmu", "ModelExchange")


def test_fmu_names_are_checked(tmp_path, lag_fmu):
    path = on_paper(tmp_path, f"""
        mould: {{name: none, parameters: {{TT: 1 s}}}}
        plant:
          fmu: {lag_fmu}
          roles: {{u: u, x: x, p: pp}}
          record: [x, q]
          parameters: {{K: 3, p: 1 bar}}
        disturbances:
          - {{kind: drift, parameter: KK, per_cycle: 1 %}}
    """)
    assert load_campaign(path).plant.parameters == {"TT": 1.0, "K": 3.0, "p": 1e5}   # names unchecked here
    problems = validate_campaign(path)
    c, fmu = shown(path), shown(lag_fmu)
    assert problems == [
        f"{c}:3: mould.parameters.TT: expected a parameter of {fmu}, found 'TT', which it does not have; "
        "closest: T",
        f"{c}:6: plant.roles.p: expected a variable of {fmu}, found 'pp', which it does not have; closest: p",
        f"{c}:7: plant.record[1]: expected a variable of {fmu}, found 'q', which it does not have",
        f"{c}:8: plant.parameters.p: expected a parameter of {fmu}, found 'p', which has causality 'output'",
        f"{c}:10: disturbances[0].parameter: expected a parameter of {fmu}, found 'KK', which it does not "
        "have; closest: K",
    ]
    assert validate_campaign(path, check_fmu=False) == []


def test_model_fmu_checked_separately(tmp_path, lag_fmu):
    path = on_paper(tmp_path, f"""
        mould: {{name: none}}
        plant: {{fmu: {lag_fmu}, record: []}}
        model:
          roles: {{u: x, x: x, p: p}}
          parameters: {{T: 2 s}}
    """)
    assert validate_campaign(path) == [
        f"{shown(path)}:6: model.roles.u: expected an input of {shown(lag_fmu)} for role u, found 'x', which has "
        "causality 'output'"]
    c = load_campaign(path)
    assert c.model.parameters == {"T": 2.0} and c.plant.parameters == {}


def test_co_simulation_only_fmu(tmp_path):
    # accepted (stepped by doStep), but one that cannot save its state needs a model for the linearisation
    fmu = _xml_only_fmu(tmp_path / "cs.fmu", "CoSimulation")
    path = on_paper(tmp_path, "mould: {name: none}\nplant: {fmu: cs.fmu, record: [],\n"
                              "  roles: {u: {name: u, unit: 1/s}, x: {name: x, unit: m}, p: {name: p, unit: Pa}}}\n")
    assert validate_campaign(path) == [
        f"{shown(path)}:4: plant.fmu: expected a plant the learning can linearise, found {shown(fmu)}, a "
        "co-simulation-only FMU that cannot get and set its state (canGetAndSetFMUstate is false), so it cannot "
        "be perturbed along a trial; give a model-exchange FMU of the same machine for the linearisation: "
        "model: {fmu: <model-exchange FMU>}"]


def test_missing_fmu_files(tmp_path, monkeypatch):
    path = on_paper(tmp_path, "plant: {fmu: nothere.fmu}\n")
    assert validate_campaign(path) == [
        f"{shown(path)}:3: plant.fmu: expected an FMU at {shown(tmp_path / 'nothere.fmu')}, found no file"]
    monkeypatch.setattr(paths_module, "DEFAULT_FMU", tmp_path / "fmus" / "InjectionUnit.fmu")
    (problem,) = validate_campaign(PAPER)
    assert "paper.yaml:8: plant.fmu: expected the project's FMU at" in problem
    assert "run `ilc build-fmu` (or make fmu) first" in problem


# ---------------------------------------------------------------------------
# the key table of docs/campaign-keys.md
# ---------------------------------------------------------------------------

def test_describe_schema_documents_every_key():
    rows = describe_schema()
    paths = [r[0] for r in rows]
    assert len(paths) == len(set(paths))
    for path, unit, default, description in rows:
        assert unit and default and description, path
    table = {r[0]: r for r in rows}
    assert table["trajectories.T_a"][1:3] == ("time > 0 [SI: s]", "1 ms")
    assert table["controller.K_px"][2] == "90 1/min/mm"
    assert table["name"][2] == "required"
    assert "disturbances[kind=noise].seed" in table
    # every key of the paper's campaign file has a row
    def keys(d, prefix=""):
        for k, v in d.items():
            yield prefix + k
            if isinstance(v, dict) and k not in ("parameters", "roles"):
                yield from keys(v, prefix + k + ".")
    paper = yaml.safe_load(PAPER.read_text())
    missing = [k for k in keys(paper) if k not in table and not k.startswith("trajectories.")]
    assert missing == []


# ---------------------------------------------------------------------------
# expect: what a run must show (judged by ilc.runs.expect)
# ---------------------------------------------------------------------------

def test_expect_resolves_to_si(tmp_path):
    c = load_campaign(on_paper(tmp_path, """
        expect:
          within: {x: 0.1 mm, p: 1 bar, by_cycle: 45}
          final: {J_ex: {below: 0.2}, e_p_max: {below: 0.5 bar, above: 100 mbar}}
          monotone_from: 15
          monotone_slack: 0.1 %
          no_failed_trial: true
    """))
    e = c.expect
    assert (e.within.x, e.within.p, e.within.by_cycle) == (pytest.approx(1e-4, rel=REL), pytest.approx(1e5, rel=REL), 45)
    assert (e.final.J_ex.below, e.final.J_ex.above) == (0.2, None)     # bare: the paper's scaling
    assert e.final.J_ep.below == 0.6                   # merged from paper.yaml's expect:, as any mapping
    assert e.final.e_p_max.below == pytest.approx(0.5e5, rel=REL)
    assert e.final.e_p_max.above == pytest.approx(1e4, rel=REL)
    assert (e.monotone_from, e.monotone_slack, e.no_failed_trial) == (15, pytest.approx(1e-3, rel=REL), True)
    assert Campaign.model_validate(json.loads(json.dumps(c.model_dump(mode="json")))) == c


def test_expect_problems(tmp_path):
    path = on_paper(tmp_path, """
        expect:
          within: {x: 0.1, p: 1 mm}
          final: {J_q: {below: 1}}
          monotone_from: 0
    """)
    assert [p.split(": ", 1)[1] for p in problems_of(path)] == [
        "expect.within.x: expected a length with a unit (e.g. 10 mm), found the bare number 0.1",
        "expect.within.p: expected a pressure, found 1 mm",
        "expect.final.J_q: expected one of the keys J_ex, J_ep, e_x_max, e_p_max, found unknown key 'J_q'",
        "expect.monotone_from: expected a value greater than or equal to 1, found 0",
    ]
    path = on_paper(tmp_path, """
        expect:
          final: {e_p_max: {}, e_x_max: {below: 0.1 mm, above: 0.2 mm}}
          monotone_slack: 150 %
    """)
    assert [p.split(": ", 1)[1] for p in problems_of(path)] == [
        "expect.final.e_x_max.below: expected more than above (0.2 mm), found 0.1 mm",
        "expect.final.e_p_max: expected {below: ...} and/or {above: ...}, found neither",
        "expect.monotone_slack: expected a fraction >= 0 and < 1 (e.g. 0.1 %), found 150 %",
    ]

def test_learning_keys_resolve_to_si():
    c = load_campaign(PAPER, overrides={"ilc": {"eta": "auto", "linearisation": {"switch": "aware"},
                                                "constraints": {"p_max": "99 bar", "du_max": "50 1/min/ms"}}})
    assert c.ilc.eta == "auto" and c.ilc.linearisation.switch == "aware"
    assert c.ilc.constraints.p_max == pytest.approx(99e5, rel=REL)
    assert c.ilc.constraints.du_max == pytest.approx(50 / 60 / 1e-3, rel=REL)   # (1/s) per s
    assert c.ilc.constraints.u_limits is True
    assert c.ilc.line_search.candidates == (1.0, 0.5, 0.25, 0.15, 0.08)
    with pytest.raises(CampaignError) as err:
        load_campaign(PAPER, overrides={"ilc": {"eta": "fast", "constraints": {"p_max": "99 mm"},
                                                "line_search": {"candidates": [1.5]}}})
    text = str(err.value)
    assert "ilc.eta: expected a learning gain 0 < eta <= 1 or 'auto', found fast" in text
    assert "ilc.constraints.p_max: expected a pressure, found 99 mm" in text
    assert "ilc.line_search.candidates" in text
