"""The command line: exit codes, one-line errors, help with examples.

Most tests call the command in this process (click's runner: the same
parsing, wrapper and exit codes, without a Python start-up per call); one
runs ``python -m ilc.cli`` as a user would, for the traceback of ``--debug``.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ilc(*args, cwd=ROOT):
    """``python -m ilc.cli ARGS`` in a new process."""
    return subprocess.run([sys.executable, "-m", "ilc.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def cli(monkeypatch):
    """``ilc ARGS`` in this process, from the repository root; returns click's Result
    (``exit_code``, ``stdout``, ``stderr``)."""
    from click.testing import CliRunner

    from ilc.cli import cli as command

    monkeypatch.chdir(ROOT)
    return lambda *args: CliRunner().invoke(command, [str(a) for a in args], prog_name="ilc")


def test_help_lists_the_commands_with_examples(cli):
    r = cli("--help")
    assert r.exit_code == 0
    for cmd in ("build-fmu", "validate", "run", "check", "campaigns", "plot", "report", "compare"):
        assert cmd in r.stdout
    assert "ilc run campaigns/paper.yaml" in r.stdout


def test_usage_error_exits_2(cli):
    assert cli("run").exit_code == 2                 # neither a campaign nor --resume
    assert cli("frobnicate").exit_code == 2


def test_build_fmu_is_up_to_date_after_make(cli, injection_fmu):
    r = cli("build-fmu")
    assert r.exit_code == 0 and "up to date" in r.stdout


def test_validate_ok_and_problems(cli, tmp_path, injection_fmu):
    assert cli("validate", "campaigns/paper.yaml").exit_code == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"name: bad\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\n"
                   "controller:\n  K_px: 90\n"
                   "plant:\n  roles: {p: p_hyd}\n"
                   "switch: {sp: 77 mm}\n")
    r = cli("validate", bad)
    assert r.exit_code == 1
    assert "3 problems" in r.stderr
    assert f"{bad.name}:4: controller.K_px" in r.stderr         # file:line: key
    assert "switch.sp" in r.stderr and "pressure" in r.stderr   # wrong dimension named
    assert "p_hyd" in r.stderr and "p_melt" in r.stderr          # missing FMU variable, closest names listed


def test_run_error_is_one_red_line(cli, tmp_path, injection_fmu):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"name: bad\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\nilc: {{eta: 0.15, etta: 1}}\n")
    r = cli("run", bad, "--out", tmp_path / "run", "--junit", tmp_path / "bad.xml")
    assert r.exit_code == 1
    assert "ilc.etta" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.startswith("error: ")
    assert not (tmp_path / "run").exists()      # nothing was started for an invalid campaign
    # a CI job's report says why: one failed case with the problem
    import xml.etree.ElementTree as ET

    [case] = ET.parse(tmp_path / "bad.xml").getroot().iter("testcase")
    assert case.get("name") == "run: the campaign loads and runs"
    assert "ilc.etta" in case.find("failure").get("message")


def test_an_error_is_one_line_and_debug_shows_the_traceback(tmp_path):
    """As a user runs it (a new process; `campaigns` imports little, so this is quick)."""
    (tmp_path / "paper.yaml").write_text("mine\n")
    r = ilc("campaigns", "--copy", tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"error: {tmp_path}: would overwrite {tmp_path / 'paper.yaml'}; "
                                             "copy into a new folder"]
    r = ilc("--debug", "campaigns", "--copy", tmp_path)
    assert r.returncode == 1 and "Traceback" in r.stderr and "IlcError" in r.stderr
    assert (tmp_path / "paper.yaml").read_text() == "mine\n"         # nothing overwritten


def test_resume_of_a_non_run_directory(cli, tmp_path):
    r = cli("run", "--resume", tmp_path)
    assert r.exit_code == 1 and "not a run directory" in r.stderr


@pytest.mark.slow
def test_run_plot_report_compare(cli, tmp_path, injection_fmu):
    a, b = tmp_path / "a", tmp_path / "b"
    r = cli("run", "campaigns/paper.yaml", "--cycles", "3", "--out", a)
    assert r.exit_code == 0, r.stderr
    assert f"report: {a / 'report.html'}" in r.stdout
    assert "cycle    3/3" in r.stderr                  # one progress line per cycle
    assert cli("run", "campaigns/thin_wall.yaml", "--cycles", "2", "--out", b, "--quiet").exit_code == 0
    assert cli("plot", a).exit_code == 0 and (a / "figures" / "sse.png").exists()
    assert cli("report", a).exit_code == 0
    r = cli("compare", a, b, "--out", tmp_path / "cmp")
    assert r.exit_code == 0 and (tmp_path / "cmp" / "compare.html").exists()


def test_a_failing_expectation_fails_the_run_and_the_junit_says_which(cli, tmp_path, injection_fmu):
    """What a CI job sees: exit 1, the failed expectation named, JUnit with one case each."""
    import xml.etree.ElementTree as ET

    short = tmp_path / "short.yaml"    # 2 cycles of 1.6 s: no cycle gets within 0.1 mm
    short.write_text(f"name: short\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\n"
                     "trajectories:\n  duration: 1.6 s\n  p: {steps: [{t: 1.38 s, value: 96 bar}]}\n"
                     "ilc: {cycles: 2}\n"
                     "expect: {within: {by_cycle: 2}, final: null, monotone_from: null}\n")
    junit = tmp_path / "ci" / "short.xml"
    r = cli("run", short, "--out", tmp_path / "run", "--quiet", "--junit", junit, "--no-report")
    assert r.exit_code == 1, r.output
    assert not (tmp_path / "run" / "report.html").exists() and "report:" not in r.stdout
    assert "FAILED  expect.within: e_x_max <= 0.1 mm and e_p_max <= 1 bar by cycle 2" in r.stdout
    assert "PASSED  expect.no_failed_trial" in r.stdout
    assert "error: 1 expectation of short failed: expect.within" in r.stderr
    suite = ET.parse(junit).getroot().find("testsuite")
    assert (suite.get("name"), suite.get("tests"), suite.get("failures")) == ("short", "3", "1")
    failed = [c for c in suite.findall("testcase") if c.find("failure") is not None]
    assert [c.get("name").split(":")[0] for c in failed] == ["expect.within"]
    assert failed[0].find("failure").get("message").startswith("not within by cycle 2; the closest was cycle 2")
    # the same judgement of the stored run, without running it again
    r = cli("check", tmp_path / "run")
    assert r.exit_code == 1 and "FAILED  expect.within" in r.stdout
