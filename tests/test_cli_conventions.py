"""The command line's conventions (issue 18): --version, -v/-q, --set, --strict, JUnit as pytest writes it,
the run directory on Ctrl-C.  Runs use the 1 s campaign on the linear test FMU (in process: fast)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

import ilc as ilc_package
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def cli(monkeypatch):
    from click.testing import CliRunner

    from ilc.cli import cli as command

    monkeypatch.chdir(ROOT)
    return lambda *args: CliRunner().invoke(command, [str(a) for a in args], prog_name="ilc")


@pytest.fixture
def linear(linear_fmi2_fmu, tmp_path):
    """A 3-cycle campaign on the linear FMU whose expectations need all 3 cycles."""
    from tests.fmus.build import linear_campaign_yaml

    path = tmp_path / "lin.yaml"
    path.write_text(linear_campaign_yaml(linear_fmi2_fmu(n=2, q=2), "lin", "{cycles: 3}",
                                         tail="expect: {monotone_from: 2, no_failed_trial: true}\n"))
    return path


def test_version_is_the_packages(cli):
    r = cli("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"ilc {ilc_package.__version__}"


def test_parse_settings_reads_values_as_yaml():
    from ilc.cli import parse_settings

    got = parse_settings(["ilc.eta=0.3", "switch.sp=80 bar", "ilc.reject=null", "ilc.line_search.candidates=[1, 0.5]"])
    assert got == {"ilc": {"eta": 0.3, "reject": None, "line_search": {"candidates": [1, 0.5]}},
                   "switch": {"sp": "80 bar"}}


@pytest.mark.parametrize("bad", ["ilc.eta", "=3", "ilc..eta=1", "disturbances[0].cycles=[3]"])
def test_a_malformed_set_is_a_usage_error(cli, bad):
    r = cli("validate", "--no-fmu", "campaigns/paper.yaml", "--set", bad)
    assert r.exit_code == 2 and "--set" in r.stderr


def test_set_is_checked_with_the_messages_of_the_file(cli, tmp_path):
    """The same problem written in a file and given with --set reads the same after its location."""
    f = tmp_path / "typo.yaml"
    f.write_text(f"name: typo\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\nilc: {{etta: 0.3}}\n")
    in_file = cli("validate", "--no-fmu", f)
    by_set = cli("validate", "--no-fmu", "campaigns/paper.yaml", "--set", "ilc.etta=0.3")
    assert in_file.exit_code == by_set.exit_code == 1
    line_file = next(l for l in in_file.stderr.splitlines() if "ilc.etta" in l)
    line_set = next(l for l in by_set.stderr.splitlines() if "ilc.etta" in l)
    assert line_file.split("ilc.etta", 1)[1] == line_set.split("ilc.etta", 1)[1]
    assert "overrides" in line_set


def test_set_is_used_and_recorded_in_the_runs_campaign_yaml(cli, linear, tmp_path):
    r = cli("-q", "run", linear, "--out", tmp_path / "run", "--no-report", "--set", "ilc.eta=0.3")
    assert r.exit_code == 0, r.output
    resolved = yaml.safe_load((tmp_path / "run" / "campaign.yaml").read_text())
    assert resolved["ilc"]["eta"] == 0.3
    import json    # and meta.json says how the run was asked for: the file as given, --set as typed

    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["requested"] == {"campaign": str(linear), "set": ["ilc.eta=0.3"], "cycles": None}


def test_expectations_inherited_beyond_the_cycles_are_a_validate_error(cli, tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text(f"name: mine\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\n")
    r = cli("validate", "--no-fmu", f, "--set", "ilc.cycles=10")
    assert r.exit_code == 1
    assert "expect.within.by_cycle: expected a cycle at most ilc.cycles = 10, found 45" in r.stderr
    assert "expect.monotone_from: expected a cycle less than ilc.cycles = 10, found 15" in r.stderr
    # the file's own expectations, shortened by an override: a try-out, skipped at run time
    assert cli("validate", "--no-fmu", "campaigns/paper.yaml", "--set", "ilc.cycles=10").exit_code == 0


def test_an_inherited_expectation_that_cannot_fit_says_it_was_inherited(cli, tmp_path):
    f = tmp_path / "short.yaml"
    f.write_text(f"name: short\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\nilc: {{cycles: 20}}\n")
    r = cli("validate", "--no-fmu", f)
    assert r.exit_code == 1
    [line] = [l for l in r.stderr.splitlines() if "by_cycle" in l]
    assert "paper.yaml" in line and "(inherited through extends:)" in line and "short.yaml" in line


def test_strict_fails_what_a_shortened_run_skipped(cli, linear, tmp_path):
    plain = cli("run", linear, "--out", tmp_path / "a", "--no-report", "--cycles", "1")
    assert plain.exit_code == 0, plain.output
    assert "SKIPPED expect.monotone_from" in plain.stdout
    strict = cli("run", linear, "--out", tmp_path / "b", "--no-report", "--cycles", "1", "--strict",
                 "--junit", tmp_path / "b.xml")
    assert strict.exit_code == 1
    assert "expect.monotone_from" in strict.stderr and "--strict" in strict.stderr
    [case] = [c for c in ET.parse(tmp_path / "b.xml").iter("testcase") if "monotone" in c.get("name")]
    assert "--strict" in case.find("failure").get("message")
    # ilc check of the stored run: the same
    assert cli("check", tmp_path / "a", "--strict").exit_code == 1
    assert cli("check", tmp_path / "a").exit_code == 0


def test_quiet_levels(cli, linear, tmp_path):
    normal = cli("run", linear, "--out", tmp_path / "n", "--no-report")
    q = cli("-q", "run", linear, "--out", tmp_path / "q", "--no-report")
    qq = cli("-qq", "run", linear, "--out", tmp_path / "qq", "--no-report")
    v = cli("-v", "run", linear, "--out", tmp_path / "v", "--no-report")
    assert all(r.exit_code == 0 for r in (normal, q, qq, v)), (normal.output, v.output)
    assert "cycle    1/3" in normal.stderr and "cycle    1/3" not in q.stderr
    assert "PASSED  expect.no_failed_trial" in q.stdout and "lin: 3 cycles" in q.stderr
    assert "PASSED" not in qq.stdout and "lin: 3 cycles" not in qq.stderr
    assert "campaign: " in v.stderr and "lin.yaml" in v.stderr and "campaign: " not in normal.stderr


def test_junit_of_a_campaign_that_does_not_load_is_an_error_not_a_failure(cli, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"name: bad\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\nilc: {{etta: 1}}\n")
    r = cli("run", bad, "--junit", tmp_path / "bad.xml")
    assert r.exit_code == 1
    root = ET.parse(tmp_path / "bad.xml").getroot()
    suite = root.find("testsuite")
    assert (suite.get("errors"), suite.get("failures")) == ("1", "0")
    [case] = suite.iter("testcase")
    assert case.find("failure") is None and "ilc.etta" in case.find("error").get("message")
    assert float(case.get("time")) > 0


def test_junit_times_are_the_runs(cli, linear, tmp_path):
    r = cli("-q", "run", linear, "--out", tmp_path / "run", "--no-report", "--junit", tmp_path / "j.xml")
    assert r.exit_code == 0, r.output
    import pandas as pd

    wall = pd.read_csv(tmp_path / "run" / "summary.csv")["wall_s"].sum()
    suite = ET.parse(tmp_path / "j.xml").getroot().find("testsuite")
    times = {c.get("name").split(":")[0]: float(c.get("time")) for c in suite.iter("testcase")}
    assert times["run"] == pytest.approx(wall, abs=1e-3)       # the run's own wall time, to the ms written
    assert float(suite.get("time")) == pytest.approx(sum(times.values()), abs=3e-3)


def test_ctrl_c_names_the_run_directory(linear_fmi2_fmu, tmp_path):
    """Ctrl-C in a run without --out: the message names the folder the run chose, and --resume works on it."""
    import signal
    import subprocess
    import sys
    import time

    from tests.fmus.build import linear_campaign_yaml

    campaign = tmp_path / "long.yaml"
    campaign.write_text(linear_campaign_yaml(linear_fmi2_fmu(n=2, q=2), "long", "{cycles: 5000}"))
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "ilc.cli", "-q", "run", str(campaign)], cwd=work,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list((work / "runs" / "long").glob("*/summary.csv")):
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    [run_dir] = (work / "runs" / "long").iterdir()
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert f"ilc run --resume {run_dir}`" in err and "DIR" not in err
