"""The README documents every campaign key, and its examples run, so they cannot go stale silently."""

from pathlib import Path

from ilc.campaign import describe_schema

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_documents_every_campaign_key_with_its_default():
    missing = [key for key, _, default, _ in describe_schema()
               if f"| `{key}` |" not in README]
    assert not missing, f"README.md lacks these campaign keys: {missing}"
    for key, _, default, _ in describe_schema():
        row = next(line for line in README.splitlines() if line.startswith(f"| `{key}` |"))
        assert f"`{default}`" in row, f"{key}: README shows another default than {default!r}"


def test_readme_starts_with_the_two_commands():
    head = README[:3000]
    assert "make demo" in head and "make test" in head


def _blocks(heading: str, lang: str) -> list[str]:
    """The ```lang code blocks of the README section under ``## heading``."""
    section = README.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return [b.split("\n```", 1)[0] for b in section.split(f"```{lang}\n")[1:]]


def test_the_notebook_example_runs(injection_fmu, monkeypatch):
    """The README's Python example, as written but with 2 cycles instead of 10."""
    import matplotlib

    matplotlib.use("Agg")
    [code] = _blocks("From Python (a notebook)", "python")
    assert "cycles=10" in code
    monkeypatch.chdir(ROOT)                 # the example names campaigns/paper.yaml
    scope: dict = {}
    exec(compile(code.replace("cycles=10", "cycles=2"), "README.md", "exec"), scope)
    result = scope["result"]
    assert len(result.summary) == 2 and result.run_dir is None
    assert set(scope["traj"].cycle) == {1, 2} and scope["u_next"].shape == (result.campaign.trajectories.N,)
    assert [o.key for o in result.check()][:2] == ["run", "expect.within"]


def test_the_ci_job_and_its_vendor_campaign(tmp_path):
    """The CI job runs `ilc run ... --junit` and hands GitLab that file; its vendor
    campaign, beside a copy of the shipped campaigns, is a valid campaign file."""
    import yaml
    from click.testing import CliRunner

    from ilc.campaign import validate_campaign
    from ilc.cli import cli

    job, vendor = _blocks("Checks for CI", "yaml")[1:]
    [(name, spec)] = yaml.safe_load(job).items()
    run = next(line for line in spec["script"] if line.startswith("ilc run"))
    junit = run.split("--junit ")[1].split()[0]
    assert spec["artifacts"]["reports"]["junit"] == junit and spec["artifacts"]["when"] == "always"
    copy = next(line for line in spec["script"] if line.startswith("ilc campaigns --copy"))
    ci = tmp_path / "ci"
    ci.mkdir()
    r = CliRunner().invoke(cli, ["campaigns", "--copy", str(ci / copy.split()[-1].split("/", 1)[1])])
    assert r.exit_code == 0, r.output
    (ci / "vendor.yaml").write_text(vendor)
    assert validate_campaign(ci / "vendor.yaml", check_fmu=False) == []


def test_the_python_api_page_shows_progress_with_on_cycle_and_runs(injection_fmu, monkeypatch, capsys):
    """docs/python-api.md's example, as written but with 2 cycles instead of 10: it prints a line per cycle."""
    import matplotlib

    matplotlib.use("Agg")
    page = (ROOT / "docs" / "python-api.md").read_text()
    [code] = [b.split("\n```", 1)[0] for b in page.split("```python\n")[1:]]
    assert "on_cycle=progress" in code and "cycles=10" in code
    monkeypatch.chdir(ROOT)
    exec(compile(code.replace("cycles=10", "cycles=2"), "docs/python-api.md", "exec"), {})
    out = capsys.readouterr().out
    assert "cycle   1: J_ex" in out and "cycle   2: J_ex" in out and "<RunResult paper: 2 of 100 cycles" in out


def test_the_readme_points_to_the_docs_pages():
    for page in ("docs/cli.md", "docs/python-api.md"):
        assert page in README and (ROOT / page).is_file()
