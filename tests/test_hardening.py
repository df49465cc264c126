"""Runs and campaign files under faults and hostile inputs (issue 15, all but the sweeps).

Each case: the exit code, the one-line message (no traceback) and what is on disk.
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ilc.errors import FmuError
from tests.fmus.build import build_linear_fmi2, linear_campaign_yaml
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

ILC = [sys.executable, "-m", "ilc.cli"]
PAPER = Path(__file__).resolve().parents[1] / "campaigns" / "paper.yaml"


class _Result:
    def __init__(self, returncode: int, stdout: str, stderr: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def ilc(*args, preexec_fn=None, timeout=300):
    """``ilc ARGS``: in this process (click's runner; an uncaught exception fails the test as the
    traceback it would print), or in a new process when ``preexec_fn`` sets a limit."""
    if preexec_fn is not None:
        return subprocess.run([*ILC, *map(str, args)], capture_output=True, text=True,
                              preexec_fn=preexec_fn, timeout=timeout)
    from click.testing import CliRunner

    from ilc.cli import cli as command

    r = CliRunner().invoke(command, [str(a) for a in args], prog_name="ilc")
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return _Result(r.exit_code, r.stdout, r.stderr)


def one_line_error(r, *parts: str) -> str:
    """The run failed with exit 1 and one red line containing every part, without a traceback."""
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, r.stderr
    for p in parts:
        assert p in lines[0], (p, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def lin(tmp_path_factory):
    """A 3-cycle campaign on the linear test FMU (100 samples) and a finished run of it."""
    d = tmp_path_factory.mktemp("lin")
    fmu = build_linear_fmi2(d, n=2, q=2)
    campaign = d / "lin.yaml"
    campaign.write_text(linear_campaign_yaml(fmu, "lin"))
    r = ilc("run", campaign, "--out", d / "run", "--no-report", "--quiet")
    assert r.returncode == 0, r.stderr
    return campaign, d / "run"


def _copy(run: Path, to: Path) -> Path:
    shutil.copytree(run, to)
    return to


# ----------------------------------------------------------------- the store's OSErrors

def test_a_file_size_limit_ends_in_one_line_and_keeps_the_committed_cycles(lin, tmp_path):
    campaign, good = lin
    limit = (good / "cycles" / "cycle_0001.parquet").stat().st_size + 200   # cycle 2's file is larger

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    assert (good / "cycles" / "cycle_0002.parquet").stat().st_size > limit
    out = tmp_path / "run"
    r = ilc("run", campaign, "--out", out, "--no-report", "--quiet", preexec_fn=small_files)
    one_line_error(r, "cycle_0002.parquet: cannot write: File too large (EFBIG)",
                   f"cycles 1..1 are committed in {out}", "ilc run --resume")
    assert (out / "summary.csv").read_text().count("\n") == 2                 # header + cycle 1
    assert sorted(p.name for p in (out / "cycles").iterdir()) == ["cycle_0001.parquet"]   # no temporary file
    r = ilc("run", "--resume", out, "--quiet", "--no-report")                  # without the limit: completes
    assert r.returncode == 0, r.stderr
    expected = (good / "summary.csv").read_text().splitlines()
    found = (out / "summary.csv").read_text().splitlines()
    col = expected[0].split(",").index("J_ex")
    assert [ln.split(",")[col] for ln in found] == [ln.split(",")[col] for ln in expected]   # bit for bit


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES, errno.EROFS])
def test_a_failing_write_names_the_file_and_what_is_safe(lin, tmp_path, monkeypatch, code):
    """The OS refuses the third summary write (mocked at the write: a full disk, no permission, read-only),
    and from then on meta.json too (the outcome's write), which must not mask the summary's error."""
    import ilc.runs.store as store_module
    from ilc.errors import RunError
    from ilc.runs.session import prepare, run_new

    campaign, _ = lin
    real_write, real_append = store_module._atomic_write, store_module._append
    calls = {"n": 0}

    def refused(path):          # the third write of summary.csv, whether it rewrites or appends
        if Path(path).name == "summary.csv":
            calls["n"] += 1
            if calls["n"] == 3:
                raise OSError(code, os.strerror(code), str(path))
        if Path(path).name == "meta.json" and calls["n"] >= 3:
            raise OSError(code, os.strerror(code), str(path))

    def refuse_write(path, write, fsync=True):
        refused(path)
        return real_write(path, write, fsync)

    def refuse_append(path, data, fsync):
        refused(path)
        return real_append(path, data, fsync)

    monkeypatch.setattr(store_module, "_atomic_write", refuse_write)
    monkeypatch.setattr(store_module, "_append", refuse_append)
    out = tmp_path / "run"
    with pytest.raises(RunError) as info:
        run_new(prepare(campaign), out)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{out / 'summary.csv'}: cannot write: {os.strerror(code)} ({errno.errorcode[code]})")
    assert f"cycles 1..2 are committed in {out} and intact, cycle 3 is not stored" in msg
    assert isinstance(info.value, OSError)          # still an OSError for code that handles those
    assert store_module.RunStore.open(out).completed_cycles() == 2


def test_a_full_tmpfs(lin, tmp_path):
    """A real full disk: a 40 kB tmpfs (needs root; else the mocked ENOSPC above covers it)."""
    campaign, _ = lin
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        r = ilc("run", campaign, "--out", mnt / "run", "--no-report", "--quiet")
        line = one_line_error(r, "cannot write: No space left on device (ENOSPC)", "ilc run --resume")
        out = mnt / "run"
        done = int(line.split("cycles 1..")[1].split(" ")[0])
        assert store_done(out) == done >= 1
        assert not [p for p in out.rglob("*.tmp")]
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def store_done(run: Path) -> int:
    from ilc.runs.store import RunStore

    return RunStore.open(run).completed_cycles()


def test_a_read_only_file_system(lin, tmp_path):
    """EROFS for real: a read-only tmpfs (needs root)."""
    campaign, _ = lin
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        r = ilc("run", campaign, "--out", mnt / "run", "--no-report", "--quiet")
        one_line_error(r, f"{mnt / 'run'}: cannot create the run directory: Read-only file system",
                       "nothing is left behind")
        assert list(mnt.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


# ----------------------------------------------------------------- damage and edits are named

@pytest.mark.parametrize("command", ["check", "report", "plot", "compare", "resume"])
def test_one_edited_summary_cell_is_named(lin, tmp_path, command):
    _, good = lin
    run = _copy(good, tmp_path / "run")
    lines = (run / "summary.csv").read_text().splitlines()
    cells = lines[2].split(",")
    i = lines[0].split(",").index("J_ex")
    cells[i] = repr(float(cells[i]) * 1.0001)       # J_ex of cycle 2: still a number, so only its checksum tells
    lines[2] = ",".join(cells)
    (run / "summary.csv").write_text("\n".join(lines) + "\n")
    before = sorted(p.relative_to(run) for p in run.rglob("*"))
    args = {"check": ["check", run], "report": ["report", run], "plot": ["plot", run],
            "compare": ["compare", good, run, "--out", tmp_path / "cmp"],
            "resume": ["run", "--resume", run, "--cycles", "4", "--quiet"]}[command]
    r = ilc(*args)
    one_line_error(r, f"{run / 'summary.csv'}: line 3 (cycle 2): expected the cells the run wrote",
                   "found a row edited by hand")
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == before
    assert not (tmp_path / "cmp").exists()


@pytest.mark.parametrize("command", ["check", "report", "plot", "compare"])
def test_an_edited_campaign_yaml_is_named(lin, tmp_path, command):
    _, good = lin
    run = _copy(good, tmp_path / "run")
    text = (run / "campaign.yaml").read_text()
    assert "  q_u: 1.0e-06\n" in text
    (run / "campaign.yaml").write_text(text.replace("  q_u: 1.0e-06\n", "  q_u: 2.0e-06\n"))
    args = {"check": ["check", run], "report": ["report", run], "plot": ["plot", run],
            "compare": ["compare", good, run, "--out", tmp_path / "cmp"]}[command]
    r = ilc(*args)
    one_line_error(r, f"{run / 'campaign.yaml'}: edited after the run started (ilc.q_u: 1e-06 -> 2e-06)",
                   f"ilc {command} would judge the cycles by a campaign they were not run with")
    assert not (run / "report.html").exists() and not list((run / "figures").iterdir())


def test_the_unedited_run_still_reads(lin, tmp_path):
    _, good = lin
    r = ilc("check", good)
    assert r.returncode == 0, r.stderr
    r = ilc("compare", good, good, "--out", tmp_path / "cmp")
    assert r.returncode == 0, r.stderr


# ----------------------------------------------------------------- validate checks every bound run needs

def _campaign(tmp_path, body: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(f"extends: {PAPER}\nname: t\n{body}")
    return path


@pytest.mark.parametrize("key, value, expected", [
    ("q_x", ".inf", "ilc.q_x: expected a finite number, found .inf"),
    ("q_p", ".inf", "ilc.q_p: expected a finite number, found .inf"),
    ("q_u", ".inf", "ilc.q_u: expected a finite number, found .inf"),
    ("q_u", ".nan", "ilc.q_u: expected a finite number, found .nan"),
    ("linearisation", "{rel_step: .inf}", "ilc.linearisation.rel_step: expected a finite number, found .inf"),
    ("linearisation", "{rel_step: 2}", "ilc.linearisation.rel_step: expected a value less than 1, found 2"),
])
def test_non_finite_weights_and_steps_are_refused_by_validate(tmp_path, key, value, expected):
    path = _campaign(tmp_path, f"ilc: {{{key}: {value}}}\n")
    r = ilc("validate", "--no-fmu", path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"c.yaml:3: {expected}" in r.stderr, r.stderr
    r = ilc("run", path, "--out", tmp_path / "run")
    assert r.returncode == 1 and expected in r.stderr and not (tmp_path / "run").exists()


def test_an_N_the_riccati_path_cannot_hold_is_refused_up_front(tmp_path):
    from ilc.memory import available_memory, riccati_bytes

    path = _campaign(tmp_path, "trajectories: {T_a: 1 ns}\nilc: {solver: riccati}\n")
    N = 4_000_000_000
    assert riccati_bytes(N, 6) > available_memory()
    r = subprocess.run([*ILC, "validate", str(path)], capture_output=True, text=True,
                       preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30)))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert (f"trajectories.T_a: expected a size this machine can hold for solver: riccati, found N = {N} "
            "samples") in r.stderr, r.stderr
    r = ilc("run", path, "--out", tmp_path / "run")
    assert r.returncode == 1 and "found N = 4000000000 samples" in r.stderr and not (tmp_path / "run").exists()


def test_riccati_bytes_counts_what_the_recursion_allocates():
    """Against the arrays RiccatiSolver and the linearisation allocate per sample (update.py, linearise.py)."""
    from ilc.memory import PER_SAMPLE_VALUES, riccati_bytes

    n, m, N = 6, 7, 1000
    # linearise: A (n x n), B (n), C (2 x n); Riccati: Abar, Phi (m x m), Bbar, K, Pc (m), Cbar (2 x m)
    matrices = N * (n * n + n + 2 * n) + N * (2 * m * m + 3 * m + 2 * m)
    assert riccati_bytes(N, n) == 8 * (matrices + N * PER_SAMPLE_VALUES)


# ----------------------------------------------------------------- hostile campaign files

def test_a_yaml_alias_bomb_is_refused_fast_in_small_memory(tmp_path):
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [{','.join(['*' + prev] * 9)}]")       # 9^9 = 387 million strings
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    r = subprocess.run([*ILC, "validate", str(path)], capture_output=True, text=True, timeout=60,
                       preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30)))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "bomb.yaml: expected a campaign of at most 100000 values with its aliases expanded, found aliases" \
        in r.stderr, r.stderr


def test_a_self_containing_alias_is_refused(tmp_path):
    path = tmp_path / "rec.yaml"
    path.write_text("name: t\na: &a [1, *a]\n")
    r = ilc("validate", "--no-fmu", path)
    assert r.returncode == 1 and "found an alias that contains itself" in r.stderr


def test_moderate_aliases_still_work(tmp_path):
    from ilc.campaign import load_campaign

    path = _campaign(tmp_path, "controller: &c {K_px: 90 1/min/mm}\n")
    assert load_campaign(path).controller.K_px == load_campaign(PAPER).controller.K_px


@pytest.mark.parametrize("content", [
    "root:$6$saltsalt$SECRETHASH:19000:0:99999:7:::\nbin:*:19000:0:99999:7:::\n",
    "password: SECRETHASH\ntoken: SECRETHASH2\n",
    "- SECRETHASH\n",
    "SECRETHASH: [unclosed\n",
    "SECRETHASH: 1\nSECRETHASH: 2\n",
])
def test_extends_accepts_only_campaign_files_and_never_echoes_a_foreign_file(tmp_path, content):
    foreign = tmp_path / "shadow"
    foreign.write_text(content)
    path = tmp_path / "c.yaml"
    path.write_text(f"extends: {foreign}\nname: t\n")
    r = ilc("validate", "--no-fmu", path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "SECRET" not in r.stderr + r.stdout
    assert "shadow" in r.stderr


def test_extends_of_etc_shadow(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("extends: /etc/shadow\nname: t\n")
    r = ilc("validate", "--no-fmu", path)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "/etc/shadow" in r.stderr
    try:
        secret = Path("/etc/shadow").read_text()
    except OSError:
        return
    for line in secret.splitlines():
        for field in line.split(":")[1:2]:
            if len(field) > 3:
                assert field not in r.stderr


# ----------------------------------------------------------------- hostile FMU archives

def _hostile(tmp_path, good: Path, name: str, add) -> Path:
    out = tmp_path / f"{name}.fmu"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for info in src.infolist():
            z.writestr(info, src.read(info))
        add(z)
    return out


def _symlink(z):
    info = zipfile.ZipInfo("resources/link")
    info.create_system = 3
    info.external_attr = (0o120777 << 16)
    z.writestr(info, "/etc/passwd")


def _bomb(z):
    z.writestr(zipfile.ZipInfo("resources/zeros.bin"), b"", zipfile.ZIP_DEFLATED)
    with z.open("resources/big.bin", "w", force_zip64=True) as f:
        block = bytes(1 << 20)
        for _ in range(64):
            f.write(block)


def _many(z):
    for i in range(10_001):
        z.writestr(f"resources/f{i}", b"")


HOSTILE = {
    "absolute": (lambda z: z.writestr("/tmp/evil", b"x"), "entry '/tmp/evil': expected a relative path inside "
                                                        "the FMU, found an absolute path"),
    "dotdot": (lambda z: z.writestr("resources/../../evil", b"x"), "found a '..' part"),
    "symlink": (_symlink, "entry 'resources/link': expected a file or folder, found a symbolic link"),
    "bomb": (_bomb, "entry 'resources/big.bin': expected a compression ratio of at most 200"),
    "many": (_many, "expected at most 10000 entries in the FMU, found 10"),
    "control": (lambda z: z.writestr("resources/a\x01b", b"x"), "a control character in its name"),
}


@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_a_hostile_fmu_is_refused_at_validate_and_at_run(tmp_path, linear_fmi2_fmu, kind):  # noqa: F811
    from ilc.plant import instance

    add, expected = HOSTILE[kind]
    fmu = _hostile(tmp_path, linear_fmi2_fmu(2, 2), kind, add)
    path = tmp_path / "c.yaml"
    path.write_text(linear_campaign_yaml(fmu, "hostile"))
    r = ilc("validate", path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert expected in r.stderr and "refused before anything is unpacked" in r.stderr, r.stderr
    r = ilc("run", path, "--out", tmp_path / "run")
    assert r.returncode == 1 and expected in r.stderr and not (tmp_path / "run").exists()
    with pytest.raises(FmuError, match="refused before anything is unpacked"):
        instance.unpacked(fmu)           # the unpacking itself refuses too (a caller that skipped validate)


def test_the_limits_let_real_fmus_through(linear_fmi2_fmu, injection_fmu, vendor_fmus):  # noqa: F811
    from ilc.plant.archive import check_archive

    for fmu in (linear_fmi2_fmu(2, 2), injection_fmu, vendor_fmus.injection("me")):
        check_archive(fmu)


def test_a_file_that_is_not_a_zip(tmp_path):
    from ilc.plant.archive import check_archive

    bad = tmp_path / "x.fmu"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(FmuError, match="expected an FMU \\(a zip archive\\), found a file that is not one"):
        check_archive(bad)


def test_an_alias_bomb_in_a_runs_campaign_yaml_is_refused(lin, tmp_path):
    _, good = lin
    run = _copy(good, tmp_path / "run")
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [{','.join(['*' + prev] * 9)}]")
    (run / "campaign.yaml").write_text((run / "campaign.yaml").read_text() + "\n".join(lines) + "\n")
    r = ilc("check", run)
    one_line_error(r, f"{run / 'campaign.yaml'}: expected the resolved campaign the run wrote, found aliases")


@pytest.mark.parametrize("name", ["campaign.yaml", "summary.csv", "cycles/cycle_0002.parquet"])
def test_a_file_that_cannot_be_read_is_one_line(lin, tmp_path, monkeypatch, name):
    """EACCES on a read (as root, chmod does not stop reading: the read is refused in the mock)."""
    _, good = lin
    run = _copy(good, tmp_path / "run")
    target = run / name
    real_read_text, real_read_bytes = Path.read_text, Path.read_bytes

    def refuse(real):
        def read(self, *args, **kwargs):
            if self == target:
                raise PermissionError(errno.EACCES, "Permission denied", str(self))
            return real(self, *args, **kwargs)
        return read

    monkeypatch.setattr(Path, "read_text", refuse(real_read_text))
    monkeypatch.setattr(Path, "read_bytes", refuse(real_read_bytes))
    r = ilc("check", run)
    one_line_error(r, f"{target}", "Permission denied")


def test_inspect_refuses_a_hostile_fmu_too(tmp_path, linear_fmi2_fmu):  # noqa: F811
    fmu = _hostile(tmp_path, linear_fmi2_fmu(2, 2), "symlink", _symlink)
    r = ilc("inspect", fmu)
    one_line_error(r, "entry 'resources/link': expected a file or folder, found a symbolic link")


def test_the_total_unpacked_size_is_limited(tmp_path, linear_fmi2_fmu, monkeypatch):  # noqa: F811
    """A limit of the sum of the declared sizes, checked on a real FMU with the limit set just below it."""
    from ilc.plant import archive

    fmu = linear_fmi2_fmu(2, 2)
    with zipfile.ZipFile(fmu) as z:
        total = sum(i.file_size for i in z.infolist())
    monkeypatch.setattr(archive, "MAX_TOTAL", total)
    archive.check_archive(fmu)                                   # exactly at the limit: accepted
    monkeypatch.setattr(archive, "MAX_TOTAL", total - 1)
    with pytest.raises(FmuError, match=f"expected at most {total - 1} bytes unpacked, found more .* declare "
                                       f"{total} bytes\\); the FMU is refused before anything is unpacked"):
        archive.check_archive(fmu)
