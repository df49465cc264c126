"""Sweeps: the sweep file (schema, file:line), expansion, Dask execution, failures, restart, the table."""

import shutil
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from ilc.errors import CampaignError
from ilc.runs.store import sha256_file
from ilc.sweep import load_sweep, validate_sweep
from ilc.sweep.execute import run_sweep
from ilc.sweep.results import read_records
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

ROOT = Path(__file__).resolve().parents[1]
MACHINE = ROOT / "campaigns" / "machine.yaml"

# the paper's machine cut to N = 400 samples (4 ms, 1.6 s: the switch at about 1.4 s is inside)
SHORT = """\
overrides:
  ilc: {cycles: 3}
  plant: {integrator: {substeps: 16}}
  trajectories:
    T_a: 4 ms
    duration: 1.6 s
    x: {segments: [{ramp: 55 mm/s, until: 1.6 s}]}
    p: {steps: [{t: 1.38 s, value: 96 bar}]}
"""


def write(tmp_path: Path, body: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(body), encoding="utf-8")
    return p


def short_sweep(tmp_path: Path) -> Path:
    # 1e15 Pa makes the melt so stiff that the rk4 step blows up in cycle 1: a trial that fails
    return write(tmp_path, f"""\
name: short
base: {MACHINE}
{SHORT}grid:
  plant.parameters.mould.K_melt: [1.2 GPa, 1.5 GPa, 1e15 Pa, 1.8 GPa]
seeds: [1]
""")


# --------------------------------------------------------------------------
# the sweep file

def test_problems_are_all_reported_with_file_and_line(tmp_path):
    p = write(tmp_path, f"""\
name: Bad
base: {MACHINE}
overrides: {{ilc: {{cycles: 0}}}}
grid:
  ilc.eta: [0.1, -1]
  ilc.bogus: [1]
random:
  plant.parameters.mould.Q_ref: {{uniform: [40 cm^3/s, 6 bar]}}
  ilc.q_u: {{gauss: [1, 2]}}
samples: 0
seeds: [1, x]
extra: 1
""")
    problems = validate_sweep(p, check_fmu=False)
    f = "s.yaml"
    expect = [(1, "name: expected a name"), (3, "ilc.cycles: expected a value greater than or equal to 1"),
              (5, "ilc.eta: expected a learning gain 0 < eta <= 1 or 'auto', found -1"),
              (6, "ilc.bogus: expected one of the keys"),
              (8, "expected a quantity in the same dimension as 40 cm^3/s, found 6 bar"),
              (9, "expected one of {uniform: [a, b]}"), (10, "samples: expected an integer >= 1"),
              (11, "seeds: expected a non-empty list of integers"), (12, "extra: expected one of the keys")]
    for line, text in expect:
        assert any(q.split(": ", 1)[0].endswith(f"{f}:{line}") and text in q for q in problems), (line, problems)
    with pytest.raises(CampaignError, match=r"s\.yaml:5: ilc\.eta"):
        load_sweep(p, check_fmu=False)


def test_the_sweep_store_is_every_variants_store_key_checked_at_its_line(tmp_path):
    p = write(tmp_path, f"name: st\nbase: {MACHINE}\nstore:\n  trajectories: some\n  figures: 3\n")
    assert [q.rsplit("/", 1)[-1] for q in validate_sweep(p, check_fmu=False)] == [
        "s.yaml:4: store.trajectories: expected all, first_last, none or {every: k} with an integer k >= 1, "
        "found some", "s.yaml:5: store.figures: expected a valid boolean, found 3"]
    p = write(tmp_path, f"name: st\nbase: {MACHINE}\nstore: {{trajectories: {{every: 4}}}}\n")
    v = load_sweep(p, check_fmu=False).variants[0]
    # the sweep's defaults (no figures, no fsync) under what the file sets
    assert (v.campaign.store.trajectories, v.campaign.store.figures, v.campaign.store.fsync) == (4, False, False)


def test_a_missing_noise_disturbance_is_named_at_the_seeds_line(tmp_path):
    p = write(tmp_path, f"""\
name: noisefree
base: {ROOT / "campaigns" / "paper.yaml"}
seeds: [1, 2]
""")
    problems = validate_sweep(p, check_fmu=False)
    assert len(problems) == 1 and "s.yaml:3: noise.seed: expected the base campaign to have a {kind: noise}" \
        in problems[0]


def test_expansion_grid_times_seeds_times_samples_reaches_the_campaigns(tmp_path):
    p = write(tmp_path, f"""\
name: expand
base: {MACHINE}
grid:
  plant.parameters.mould.K_melt: [1.2 GPa, 1800 MPa]
  ilc.q_u: [1.0e-6]
random:
  mould.parameters.mould.dp_reg: {{uniform: [4 bar, 6 bar]}}
  ilc.eta: {{lognormal: [0.15, 0.1]}}
samples: 3
seed: 7
seeds: [1, 2]
""")
    s = load_sweep(p, check_fmu=False)
    assert len(s.variants) == 2 * 1 * 2 * 3
    v = s.variants[-1]
    # SI inside: 1800 MPa is 1.8e9 Pa on the plant; the column is in the first value's unit (GPa)
    assert v.campaign.plant.parameters["mould.K_melt"] == pytest.approx(1.8e9, rel=1e-15)
    assert v.shown["plant.parameters.mould.K_melt [GPa]"] == pytest.approx(1.8, rel=1e-15)
    noise = [d for d in v.campaign.disturbances if d.kind == "noise"]
    assert noise[0].seed == 2
    # the mould parameter reaches the model (machine.yaml: the model has the mould's values)
    dp = v.shown["mould.parameters.mould.dp_reg [bar]"]
    assert 4 <= dp <= 6 and v.campaign.model.parameters["mould.dp_reg"] == pytest.approx(dp * 1e5, rel=1e-12)
    # the same draws for every grid point (sample i is drawn from (seed, i) alone)
    by_sample = {}
    for v in s.variants:
        by_sample.setdefault(v.index % 3, set()).add(v.shown["ilc.eta"])
    assert all(len(vals) == 1 for vals in by_sample.values())
    # deterministic: the same file gives the same variants
    assert [v.key for v in load_sweep(p, check_fmu=False).variants] == [v.key for v in s.variants]
    assert len({v.key for v in s.variants}) == len(s.variants)


# --------------------------------------------------------------------------
# running

@pytest.mark.slow
def test_dask_sweep_records_failures_restarts_and_equals_a_serial_run(tmp_path, injection_fmu):
    s = load_sweep(short_sweep(tmp_path))
    out = tmp_path / "dask"
    res = run_sweep(s, out=out, workers=2, progress=False)
    t = res.table
    assert list(t["variant"]) == ["v0000", "v0001", "v0002", "v0003"]
    # the failing variant is recorded (its trial failed in cycle 1); the others completed every cycle
    assert t.loc[2, "status"] == "failed" and t.loc[2, "cycles"] == 1 and t.loc[2, "reason"]
    assert list(t.loc[[0, 1, 3], "status"]) == ["ok"] * 3 and list(t.loc[[0, 1, 3], "cycles"]) == [3] * 3
    assert len(res.ran) == 4 and not res.skipped
    assert (out / "results.parquet").is_file() and (out / "results.csv").is_file()
    assert (out / "report.html").is_file()

    # an interrupted sweep: two records lost; the restart runs exactly those two
    lost = [t.loc[1, "key"], t.loc[2, "key"]]
    for k in lost:
        (out / "results" / f"{k}.json").unlink()
    kept = {k: (out / "variants" / k / "summary.csv").stat().st_mtime_ns
            for k in t["key"] if k not in lost}
    res2 = run_sweep(s, out=out, workers=2, progress=False, report=False)
    assert sorted(res2.ran) == sorted(lost) and sorted(res2.skipped) == sorted(set(t["key"]) - set(lost))
    for k, mtime in kept.items():  # a finished variant is not run twice
        assert (out / "variants" / k / "summary.csv").stat().st_mtime_ns == mtime
    cols = [c for c in t.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(res2.table[cols], t[cols], check_exact=True)

    # the same variants serially in this process: the same table, value for value
    serial = run_sweep(s, out=tmp_path / "serial", workers=0, progress=False, report=False)
    pd.testing.assert_frame_equal(serial.table[cols], t[cols], check_exact=True)
    recs_d, recs_s = read_records(out), read_records(tmp_path / "serial")
    for k in recs_s:
        assert recs_s[k]["per_cycle"] == recs_d[k]["per_cycle"]


@pytest.mark.slow
def test_lean_variant_stays_small_and_compare_reads_sweeps(tmp_path, injection_fmu):
    from ilc.sweep.report import compare_sweeps

    s = load_sweep(short_sweep(tmp_path))
    res = run_sweep(s, out=tmp_path / "a", workers=0, progress=False)
    ok = res.table[res.table["status"] == "ok"]
    for k in ok["key"]:
        d = tmp_path / "a" / "variants" / k
        size = sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
        assert size < 1_000_000
        assert not list((d / "cycles").glob("*.parquet"))   # store: trajectories none, resume state dropped
        # a variant's store is made as every run's (ilc.runs.session.create_store): its provenance recorded
        import json

        from ilc.runs.session import campaign_digest

        meta = json.loads((d / "meta.json").read_text())
        variant = next(v for v in s.variants if v.key == k)
        assert meta["campaign_sha256"] == campaign_digest(variant.campaign)
        assert list(meta["fmu_sha256"].values()) == [sha256_file(injection_fmu)]
        assert meta["outcome"]["status"] == "completed" and meta["sweep_key"] == k
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    page = compare_sweeps([tmp_path / "a", tmp_path / "b"], tmp_path / "cmp")
    assert page.is_file() and "short" in page.read_text()


@pytest.mark.slow
def test_cli_validates_and_runs_a_sweep(tmp_path, injection_fmu):
    from click.testing import CliRunner

    from ilc.cli import cli

    bad = write(tmp_path, f"name: bad\nbase: {MACHINE}\ngrid:\n  ilc.eta: [0.1, -1]\n", "bad.yaml")
    r = CliRunner().invoke(cli, ["validate", str(bad), "--no-fmu"])
    assert r.exit_code == 1 and "bad.yaml:4: ilc.eta: expected a learning gain 0 < eta <= 1 or 'auto', found -1" in r.output
    good = write(tmp_path, f"name: one\nbase: {MACHINE}\n{SHORT}grid:\n  ilc.eta: [0.15]\n", "one.yaml")
    assert CliRunner().invoke(cli, ["validate", str(good)]).exit_code == 0
    r = CliRunner().invoke(cli, ["sweep", str(good), "--workers", "0", "--out", str(tmp_path / "o"), "--quiet"])
    assert r.exit_code == 0, r.output
    assert "1 variants (1 run now, 0 done before): 1 ok" in r.output
    r = CliRunner().invoke(cli, ["compare", str(tmp_path / "o"), str(tmp_path / "o"), "--out", str(tmp_path / "c")])
    assert r.exit_code == 0 and (tmp_path / "c" / "compare.html").is_file()


@pytest.mark.slow
def test_a_crashing_fmu_kills_its_worker_and_is_recorded(tmp_path, linear_fmi2_fmu):
    """abort() inside the FMU (not isolated) kills the Dask worker process running that variant:
    the variant is recorded as failed, the others complete on the restarted worker."""
    from tests.fmus.build import linear_campaign_yaml

    fmu = linear_fmi2_fmu(n=2, q=2)
    base = write(tmp_path, linear_campaign_yaml(fmu, "vendor"), "vendor.yaml")
    s = load_sweep(write(tmp_path, f"name: crash\nbase: {base}\ngrid:\n"
                                   "  plant.parameters.crash_after: [1.0e300, 0.5, 1.0e299]\n"))
    t = run_sweep(s, out=tmp_path / "out", workers=2, progress=False, report=False).table
    assert list(t["status"]) == ["ok", "failed", "ok"]
    assert "the process running it died: Fatal Python error: Aborted" in t.loc[1, "reason"] and list(t["cycles"]) == [3, 0, 3]


@pytest.mark.slow
def test_an_existing_scheduler_runs_the_sweep(tmp_path, injection_fmu):
    """--scheduler ADDRESS: the variants go to a cluster that is already running (here a local one)."""
    from distributed import LocalCluster

    s = load_sweep(write(tmp_path, f"name: one\nbase: {MACHINE}\n{SHORT}grid:\n  ilc.eta: [0.1, 0.15]\n"))
    serial = run_sweep(s, out=tmp_path / "serial", workers=0, progress=False, report=False).table
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster:
        t = run_sweep(s, out=tmp_path / "remote", scheduler=cluster.scheduler_address, progress=False,
                      report=False).table
    cols = [c for c in t.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(t[cols], serial[cols], check_exact=True)


def test_a_sweep_with_model_fit_tabulates_the_fitted_factors(tmp_path, injection_fmu):
    """model.fit in a sweep: each variant's fitted factors are columns of the table (the machine's drive T_0 is
    the model's, then twice it: the fit must find 2), and a sweep without a fit has no such columns."""
    s = load_sweep(write(tmp_path, f"""\
name: fitted
base: {MACHINE}
overrides:
  ilc: {{cycles: 2}}
  plant: {{integrator: {{substeps: 16}}, parameters: {{mould.K_melt: 1.5 GPa, mould.Q_ref: 50 cm^3/s}}}}
  model: {{parameters: {{}}, fit: {{parameters: [drive.T_0]}}}}
  disturbances: []
  trajectories:
    T_a: 4 ms
    duration: 1.6 s
    x: {{segments: [{{ramp: 55 mm/s, until: 1.6 s}}]}}
    p: {{steps: [{{t: 1.38 s, value: 96 bar}}]}}
grid:
  plant.parameters.drive.T_0: [20 ms, 40 ms]
"""))
    t = run_sweep(s, out=tmp_path / "out", workers=0, progress=False).table
    assert list(t["status"]) == ["ok", "ok"], t["reason"].tolist()
    assert "fit drive.T_0 [x]" in (tmp_path / "out" / "report.md").read_text()      # the report shows them
    # the first machine is the model: nothing fits it better, the fit is not used (no factor)
    assert list(t["fit_used"]) == [False, True]
    assert pd.isna(t["fit drive.T_0 [x]"].iloc[0]) and t["fit drive.T_0 [x]"].iloc[1] == pytest.approx(2.0, rel=0.03)
    plain = run_sweep(load_sweep(short_sweep(tmp_path)), out=tmp_path / "plain", workers=0, progress=False,
                      report=False).table
    assert not [c for c in plain.columns if c.startswith("fit")]
