"""The command line: exit codes, one-line errors, help with examples."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ilc(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "ilc.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_help_lists_the_commands_with_examples():
    r = ilc("--help")
    assert r.returncode == 0
    for cmd in ("build-fmu", "validate", "run", "plot", "report", "compare"):
        assert cmd in r.stdout
    assert "ilc run campaigns/paper.yaml" in r.stdout


def test_usage_error_exits_2():
    assert ilc("run").returncode == 2                 # neither a campaign nor --resume
    assert ilc("frobnicate").returncode == 2


def test_build_fmu_is_up_to_date_after_make(injection_fmu):
    r = ilc("build-fmu")
    assert r.returncode == 0 and "up to date" in r.stdout


def test_validate_ok_and_problems(tmp_path, injection_fmu):
    assert ilc("validate", "campaigns/paper.yaml").returncode == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"name: bad\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\n"
                   "controller:\n  K_px: 90\n"
                   "plant:\n  roles: {p: p_hyd}\n"
                   "switch: {sp: 77 mm}\n")
    r = ilc("validate", bad)
    assert r.returncode == 1
    assert "3 problems" in r.stderr
    assert f"{bad.name}:4: controller.K_px" in r.stderr         # file:line: key
    assert "switch.sp" in r.stderr and "pressure" in r.stderr   # wrong dimension named
    assert "p_hyd" in r.stderr and "p_melt" in r.stderr          # missing FMU variable, closest names listed


def test_run_error_is_one_red_line_and_debug_shows_the_traceback(tmp_path, injection_fmu):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"name: bad\nextends: {ROOT / 'campaigns' / 'paper.yaml'}\nilc: {{eta: 0.15, etta: 1}}\n")
    r = ilc("run", bad, "--out", tmp_path / "run")
    assert r.returncode == 1
    assert "ilc.etta" in r.stderr and "Traceback" not in r.stderr
    r = ilc("--debug", "run", bad, "--out", tmp_path / "run")
    assert r.returncode == 1 and "Traceback" in r.stderr
    assert not (tmp_path / "run").exists()      # nothing was started for an invalid campaign


def test_resume_of_a_non_run_directory(tmp_path):
    r = ilc("run", "--resume", tmp_path)
    assert r.returncode == 1 and "not a run directory" in r.stderr


@pytest.mark.slow
def test_run_plot_report_compare(tmp_path, injection_fmu):
    a, b = tmp_path / "a", tmp_path / "b"
    r = ilc("run", "campaigns/paper.yaml", "--cycles", "3", "--out", a)
    assert r.returncode == 0, r.stderr
    assert f"report: {a / 'report.html'}" in r.stdout
    assert "cycle    3/3" in r.stderr                  # one progress line per cycle
    assert ilc("run", "campaigns/thin_wall.yaml", "--cycles", "2", "--out", b, "--quiet").returncode == 0
    assert ilc("plot", a).returncode == 0 and (a / "figures" / "sse.png").exists()
    assert ilc("report", a).returncode == 0
    r = ilc("compare", a, b, "--out", tmp_path / "cmp")
    assert r.returncode == 0 and (tmp_path / "cmp" / "compare.html").exists()
