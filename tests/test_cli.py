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


def test_validate_says_what_eta_auto_will_fit_without_being_told(cli, tmp_path, injection_fmu):
    """A mismatched model, under a ceiling or not: the default fit and the fit with the cavity are announced (the
    run makes them with no model.fit in the file), each with why; with model.fit: false, a fixed eta or the
    machine's own model, nothing is."""
    from ilc.learning.fit import APART_FIT_WHY, DEFAULT_FIT_WHY, FREE_FIT_WHY

    path = tmp_path / "c.yaml"
    head = (f"name: c\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\nexpect: null\n"
            "plant: {parameters: {drive.T_1: 0.06 s}}\n")
    path.write_text(head + "model: {parameters: {}}\nilc: {eta: auto, constraints: {p_max: 98 bar}}\n")
    r = cli("validate", path)
    assert r.exit_code == 0, r.stderr
    notes = [line for line in r.stdout.splitlines() if line.startswith("  note: ")]
    assert notes == [f"  note: eta auto fits drive.T_0, drive.T_1, mould.K_melt, chamber.K_prime, pump.V_g, pump.G_p "
                     f"to cycle 1 ({DEFAULT_FIT_WHY})",
                     "  note: should the learning model switch over apart from the machine on cycle 1, eta auto fits "
                     "drive.T_0, drive.T_1, mould.K_melt, chamber.K_prime, pump.V_g, pump.G_p, mould.V_cav to it "
                     f"({APART_FIT_WHY})"], r.stdout
    path.write_text(head + "model: {parameters: {}}\nilc: {eta: auto}\n")      # no ceiling: the same, and why
    notes = [line for line in cli("validate", path).stdout.splitlines() if line.startswith("  note: ")]
    assert len(notes) == 2 and notes[0].endswith(f"to cycle 1 ({FREE_FIT_WHY})") and "mould.V_cav" in notes[1], notes
    for other in ("model: {parameters: {}, fit: false}\nilc: {eta: auto, constraints: {p_max: 98 bar}}\n",
                  "model: {parameters: {}}\nilc: {eta: 0.15, constraints: {p_max: 98 bar}}\n",
                  "ilc: {eta: auto, constraints: {p_max: 98 bar}}\n"):
        path.write_text(head + other)
        r = cli("validate", path)
        assert r.exit_code == 0 and "note:" not in r.stdout, (other, r.stdout)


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
    assert "ilc.etta" in case.find("error").get("message")     # could not run: an error, as pytest writes it


@pytest.mark.slow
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
    assert failed[0].find("failure").get("message").startswith(
        "expected e_x_max <= 0.1 mm and e_p_max <= 1 bar by cycle 2; found not within by cycle 2; the closest was cycle 2")
    # the same judgement of the stored run, without running it again
    r = cli("check", tmp_path / "run")
    assert r.exit_code == 1 and "FAILED  expect.within" in r.stdout


# ----------------------------- what `ilc validate` accepts, `ilc run` runs (issue 8, items 2, 8)

def _paper_variant(tmp_path, text: str, name: str = "v") -> Path:
    f = tmp_path / f"{name}.yaml"
    f.write_text(f"name: {name}\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\n" + text)
    return f


def _both(tmp_path, campaign):
    """validate and run of one file: (validate, run) results; the run must leave no folder."""
    v = ilc("validate", campaign)
    r = ilc("run", campaign, "--out", tmp_path / "run")
    assert v.returncode == 1 and r.returncode == 1
    assert "Traceback" not in v.stderr + r.stderr
    assert not (tmp_path / "run").exists()          # nothing half-made
    return v, r


@pytest.mark.slow
def test_the_schema_refuses_what_the_solver_refuses(tmp_path, injection_fmu):
    v, r = _both(tmp_path, _paper_variant(tmp_path, "ilc: {eta: 5, q_u: 0}\n"))
    for out in (v.stderr, r.stderr):
        assert "v.yaml:3: ilc.eta: expected a learning gain 0 < eta <= 1 or 'auto', found 5" in out
        assert "v.yaml:3: ilc.q_u: expected a value greater than 0, found 0" in out


@pytest.mark.slow
def test_a_lifted_run_that_cannot_fit_is_refused_before_the_run_folder(tmp_path, injection_fmu):
    campaign = _paper_variant(tmp_path, "trajectories:\n  duration: 60 s\n"
                                        "  x: {start: 0 mm, segments: [{ramp: 55 mm/s, until: 60 s}]}\n"
                                        "ilc: {solver: lifted}\n")
    v, r = _both(tmp_path, campaign)
    for out in (v.stderr, r.stderr):
        assert "v.yaml:6: ilc.solver: expected a size this machine can hold for solver: lifted, found N = 60000" in out
        assert "need about 81.4 GiB" in out and "use solver: riccati" in out


@pytest.mark.slow
def test_run_reports_every_problem_validate_reports(tmp_path, injection_fmu):
    """A schema problem used to stop the run before the FMU's names were checked."""
    campaign = _paper_variant(tmp_path, "ilc: {etta: 1}\nplant:\n  roles: {p: p_hyd}\n")
    v, r = _both(tmp_path, campaign)
    problems = [line for line in v.stderr.splitlines() if line.startswith("  * ")]
    assert len(problems) == 2 and "2 problems" in v.stderr and "2 problems" in r.stderr
    for p in problems:
        assert p in r.stderr


@pytest.mark.slow
def test_a_parameter_of_the_wrong_dimension_is_refused(tmp_path, injection_fmu):
    """The project's FMU declares its units, so a length where a pressure is due is caught."""
    v, r = _both(tmp_path, _paper_variant(tmp_path, "plant: {parameters: {mould.K_melt: 1.5 mm}}\n"))
    for out in (v.stderr, r.stderr):
        assert ("v.yaml:3: plant.parameters[\"mould.K_melt\"]: expected a quantity of kg m^-1 s^-2 (the unit "
                "'Pa' of 'mould.K_melt' in fmus/InjectionUnit.fmu), found 1.5 mm (m)") in out


@pytest.mark.slow
def test_a_nul_byte_in_the_yaml_is_named(tmp_path):
    f = tmp_path / "nul.yaml"
    f.write_bytes(b"name: nul\nilc: {cycles: 3}\ndescription: a\x00b\n")
    v, r = _both(tmp_path, f)
    for out in (v.stderr, r.stderr):
        assert "nul.yaml:3: expected printable text, found the character #x0000 at column 15" in out


@pytest.mark.slow
@pytest.mark.parametrize("text, line, note", [
    ("name: s\nplant:\n  roles: {u: u\ntrajectories:\n  T_a: 1 ms\n", 3,
     "while parsing a flow mapping at line 3, noticed at line 4"),
    ("name: s\ndescription: \"open\nilc: {cycles: 2}\n", 2, "while scanning a quoted scalar at line 2"),
    ("name: s\nilc:\n  cycles: 2\n   eta: 0.1\n", 4, ""),
])
def test_a_yaml_syntax_error_points_at_the_line_that_broke(tmp_path, text, line, note):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    v, _ = _both(tmp_path, f)
    assert f"s.yaml:{line}: expected valid YAML, found a syntax error" in v.stderr
    assert note in v.stderr


@pytest.mark.slow
def test_an_out_that_cannot_be_written_is_one_line(tmp_path, injection_fmu):
    (tmp_path / "file").write_text("not a folder")
    r = ilc("run", ROOT / "campaigns" / "paper.yaml", "--cycles", "1", "--out", tmp_path / "file" / "run")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "file/run: cannot create the run directory: Not a directory" in r.stderr
    assert "choose a folder you can write to (--out DIR)" in r.stderr
    assert (tmp_path / "file").read_text() == "not a folder"


# ------------------------------------------------------ --resume trusts nothing edited (issue 8, item 5)

@pytest.fixture
def linear_run(linear_fmi2_fmu, tmp_path):
    """A complete 3-cycle run of the linear test FMU (in process: fast), its FMU a copy of its own."""
    import shutil

    from ilc.api import run
    from tests.test_learning import _linear_campaign

    fmu = tmp_path / "linear.fmu"
    shutil.copy(linear_fmi2_fmu(n=2, q=2), fmu)
    campaign = _linear_campaign(fmu, tmp_path / "c.yaml", "{cycles: 3}")
    run(campaign, out=tmp_path / "run")
    return tmp_path / "run"


def _resume_refused(run_dir, *args):
    """``ilc run --resume``: exit 1, one line, and the run folder exactly as it was."""
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    r = ilc("run", "--resume", run_dir, *args)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    return r.stderr


def _edit(run_dir, old, new):
    f = run_dir / "campaign.yaml"
    text = f.read_text()
    assert old in text
    f.write_text(text.replace(old, new, 1))


@pytest.mark.slow
def test_resume_refuses_a_valid_edit_and_says_what_changed(linear_run):
    _edit(linear_run, "eta: 0.15", "eta: 0.3")
    err = _resume_refused(linear_run, "--cycles", "5")
    assert "campaign.yaml: edited after the run started (ilc.eta: 0.15 -> 0.3)" in err
    assert "Restore the file, continue the edited campaign as a new run from these cycles (`--resume DIR --branch`)" in err


@pytest.mark.slow
def test_resume_refuses_an_edited_sample_time(linear_run):
    _edit(linear_run, "T_a: 0.01", "T_a: 0.02")
    assert "edited after the run started (trajectories.T_a: 0.01 -> 0.02" in _resume_refused(linear_run, "--cycles", "5")


@pytest.mark.slow
def test_resume_of_an_edit_that_no_longer_reads_is_one_line(linear_run):
    _edit(linear_run, "eta: 0.15", "eta: lots")
    err = _resume_refused(linear_run, "--cycles", "5")
    assert "campaign.yaml: expected the resolved campaign the run was started with, found an edited file" in err
    assert "ilc.eta: Input should be a valid number" in err


@pytest.mark.slow
def test_resume_with_fewer_cycles_than_done_says_so(linear_run):
    err = _resume_refused(linear_run, "--cycles", "2")
    assert "--cycles 2 asks for 2 cycles, but 3 are complete; nothing to resume: give --cycles N with N > 3" in err
    assert "ilc.cycles = 3 asks for 3 cycles, but 3 are complete" in _resume_refused(linear_run)


@pytest.mark.slow
def test_resume_refuses_a_changed_fmu(linear_run):
    fmu = linear_run.parent / "linear.fmu"
    fmu.write_bytes(fmu.read_bytes() + b"\0")
    err = _resume_refused(linear_run, "--cycles", "5")
    assert f"{fmu}: expected the FMU the run started with (sha256 " in err and "found sha256 " in err


@pytest.mark.slow
def test_resume_does_not_carry_on_past_a_divergence(linear_run):
    """What the runner records when the guard stops a run (tests/test_learning_fmu.py makes a real one):
    the CLI refuses in one line with the recorded message; the numbers are not judged again."""
    import json

    meta = json.loads((linear_run / "meta.json").read_text())
    assert meta["outcome"] == {"status": "completed", "message": "3 cycles completed", "cycle": 3}
    meta["outcome"] = {"status": "diverged", "message": "learning diverged at cycle 3 (J = 1e+30)", "cycle": 3}
    (linear_run / "meta.json").write_text(json.dumps(meta))
    err = _resume_refused(linear_run, "--cycles", "5")
    assert "the run stopped at cycle 3 because learning diverged (learning diverged at cycle 3 (J = 1e+30))" in err


@pytest.mark.slow
def test_an_unedited_run_resumes(linear_run):
    r = ilc("run", "--resume", linear_run, "--cycles", "4")
    assert r.returncode == 0, r.stderr
    import pandas as pd
    assert list(pd.read_csv(linear_run / "summary.csv").cycle) == [1, 2, 3, 4]


from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: E402,F401 (fixture)


def _with_binary(tmp_path, src, replace: bytes | None):
    """A copy of ``src`` whose binaries are deleted (None) or replaced by ``replace``."""
    import zipfile

    out = tmp_path / "vendor.fmu"
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(out, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item)
            if item.filename.startswith("binaries/"):
                if replace is None:
                    continue
                data = replace
            zo.writestr(item, data)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("replace, found", [
    (None, "expected the binary binaries/linux64/Linear_n2_q2.so in .*vendor.fmu, found no binaries"),
    (b"garbage, not a library", "expected binaries/linux64/Linear_n2_q2.so in .*vendor.fmu to be a shared "
                                "library, found 4 bytes starting b'garb': it is damaged"),
])
def test_an_fmu_whose_binary_is_missing_or_broken_is_refused_by_validate_and_run(
        linear_fmi2_fmu, tmp_path, replace, found):
    import re

    from tests.test_learning import _linear_campaign

    fmu = _with_binary(tmp_path, linear_fmi2_fmu(n=2, q=2), replace)
    v, r = _both(tmp_path, _linear_campaign(fmu, tmp_path / "c.yaml", "{cycles: 2}"))
    for out in (v.stderr, r.stderr):
        assert re.search(r"c\.yaml:\d+: plant\.fmu: " + found + "; get the FMU built for this platform", out), out


@pytest.mark.slow
def test_a_binary_that_does_not_load_leaves_no_run_folder(linear_fmi2_fmu, tmp_path):
    """One that passes the look of a library (ELF magic) but does not load: validate loads it (in a child
    process, ilc.plant.probe) and refuses it; so does run, before it makes a folder."""
    from tests.test_learning import _linear_campaign

    fmu = _with_binary(tmp_path, linear_fmi2_fmu(n=2, q=2), b"\x7fELF truncated")
    campaign = _linear_campaign(fmu, tmp_path / "c.yaml", "{cycles: 2}")
    r = ilc("validate", campaign)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "vendor.fmu: its binary does not load or instantiate here:" in r.stderr and "file too short" in r.stderr
    r = ilc("run", campaign, "--out", tmp_path / "run")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "vendor.fmu: its binary does not load or instantiate here:" in r.stderr
    assert not (tmp_path / "run").exists()


def test_ctrl_c_without_isolation_stops_between_cycles_and_keeps_them(linear_fmi2_fmu, tmp_path):
    """In-process the FMU's C code cannot be interrupted, but Ctrl-C takes effect as soon as it
    returns: exit 130, the completed cycles kept and readable, the run resumable."""
    import signal
    import subprocess
    import sys
    import time

    import pandas as pd

    from ilc.runs.store import RunStore
    from tests.test_learning import _linear_campaign

    campaign = _linear_campaign(linear_fmi2_fmu(n=2, q=2), tmp_path / "c.yaml", "{cycles: 5000}")
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "ilc.cli", "run", str(campaign), "--out", str(run_dir),
                             "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120                # bounds a failing test only
    while time.monotonic() < deadline:
        if (run_dir / "summary.csv").exists() and len(pd.read_csv(run_dir / "summary.csv")) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err
    assert f"interrupted: completed cycles are kept in {run_dir}; continue with `ilc run --resume {run_dir}`" in err
    store = RunStore.open(run_dir)
    done = store.completed_cycles()
    assert 3 <= done < 5000
    assert store.meta["outcome"]["status"] == "interrupted" and store.meta["outcome"]["cycle"] == done


@pytest.mark.slow
@pytest.mark.parametrize("damage, message", [
    ("parquet", "cycle_0002.parquet: cycle 2's trajectories is damaged"),
    ("cell", "summary.csv: line 3 (cycle 2): J_ep: expected a number, found 'x'"),
])
def test_resume_of_a_damaged_run_names_the_damage(linear_run, damage, message):
    if damage == "parquet":
        f = linear_run / "cycles" / "cycle_0002.parquet"
        f.write_bytes(f.read_bytes()[:-10])
    else:
        summary = linear_run / "summary.csv"
        lines = summary.read_text().splitlines()
        cells = lines[2].split(",")
        cells[lines[0].split(",").index("J_ep")] = "x"
        lines[2] = ",".join(cells)
        summary.write_text("\n".join(lines) + "\n")
    assert message in _resume_refused(linear_run, "--cycles", "5")


@pytest.mark.slow
def test_branch_continues_an_edited_campaign_as_a_new_run(linear_run, tmp_path):
    """--resume DIR --branch: the edit goes on in a new folder seeded with the old cycles; DIR untouched."""
    import json

    import pandas as pd

    _edit(linear_run, "eta: 0.15", "eta: 0.3")
    before = {p: p.read_bytes() for p in linear_run.rglob("*") if p.is_file()}
    new = tmp_path / "branch"
    r = ilc("run", "--resume", linear_run, "--branch", "--cycles", "5", "--out", new, "--quiet")
    assert r.returncode == 0, r.stderr
    assert {p: p.read_bytes() for p in linear_run.rglob("*") if p.is_file()} == before
    old_rows, new_rows = pd.read_csv(linear_run / "summary.csv"), pd.read_csv(new / "summary.csv")
    assert list(new_rows.cycle) == [1, 2, 3, 4, 5]
    # the first three cycles are the old ones, bit for bit (same trajectories: same checksums)
    pd.testing.assert_frame_equal(new_rows.iloc[:3], old_rows)
    meta = json.loads((new / "meta.json").read_text())
    assert meta["branched_from"]["run"] == str(linear_run) and meta["branched_from"]["after_cycle"] == 3
    assert meta["resolved"]["ilc"]["eta"] == 0.3
    assert ilc("run", "--resume", new, "--cycles", "6", "--quiet").returncode == 0   # the branch is a run of its own


def test_the_cycles_import_no_table_or_plot_library(linear_fmi2_fmu, tmp_path):
    """What only the end of a run needs (pandas for the summary, matplotlib for the report, which
    ilc run's child process draws, scipy.sparse for constrained updates) is not imported by a run
    of a simulated campaign up to its last cycle: about a second of its start (docs/speed.md); nor
    what it does not need at all (dask, which pint would import, and the FMU exporter's casadi and
    pymoca when the FMU is up to date)."""
    from tests.test_learning import _linear_campaign

    campaign = _linear_campaign(linear_fmi2_fmu(n=2, q=2), tmp_path / "c.yaml", "{cycles: 3}")
    code = ("import sys\n"
            "from ilc.runs.session import prepare, start\n"
            f"start(prepare({str(campaign)!r}), out={str(tmp_path / 'run')!r})\n"
            "print(sorted(m for m in ('pandas', 'matplotlib', 'scipy.sparse', 'scipy.linalg', 'dask', 'casadi', "
            "'pymoca') if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_a_plant_peak_above_the_ceiling_fails_the_run_and_says_which_cycle(cli, tmp_path, injection_fmu):
    """A pressure reading far above p_max in cycle 2 (10 bar of sensor noise in that cycle only): the run
    says so and exits 1, though the campaign states no expect:; the summary's p_peak_bar is the stored
    trial's largest measured pressure."""
    import numpy as np
    import pandas as pd

    from ilc.runs.store import RunStore

    short = tmp_path / "ceiling.yaml"
    short.write_text(f"name: ceiling\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\n"
                     "trajectories:\n  duration: 1.6 s\n  p: {steps: [{t: 1.38 s, value: 96 bar}]}\n"
                     "ilc: {cycles: 3, constraints: {p_max: 99 bar}}\n"
                     "disturbances: [{kind: noise, p: 10 bar, seed: 1, cycles: [2]}]\n"
                     "expect: null\n")
    r = cli("run", short, "--out", tmp_path / "run", "--no-report")
    assert r.exit_code == 1, r.output
    df = RunStore.open(tmp_path / "run").summary()
    for j in (1, 2, 3):      # the column is the cycle's own measured trajectory, in bar
        p = pd.read_parquet(tmp_path / "run" / "cycles" / f"cycle_{j:04d}.parquet")["p"].to_numpy() / 1e5
        assert df["p_peak_bar"].iloc[j - 1] == pytest.approx(float(p[np.isfinite(p)].max()), rel=1e-12)
    noisy = float(df["p_peak_bar"].iloc[1])
    assert noisy > 99.5 and df["p_peak_bar"].iloc[0] < 99 and df["p_peak_bar"].iloc[2] < 99
    assert ("FAILED  ilc.constraints.p_max: the plant's peak pressure <= 99 bar + 0.5 bar from cycle 2: "
            "above it in cycle 2; the largest") in r.stdout
    assert f"largest pressure from cycle 2: {noisy:.2f} bar at cycle 2" in r.stderr
    assert "ilc.constraints.p_max" in r.stderr
    r = cli("check", tmp_path / "run")          # the stored run, judged again
    assert r.exit_code == 1 and "FAILED  ilc.constraints.p_max" in r.stdout
