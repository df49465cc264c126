"""The README and docs/ document every campaign key and summary column, and their examples run,
so they cannot go stale silently."""

import re
from pathlib import Path

from ilc.campaign import describe_schema

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = ROOT / "docs"


def _page(name: str) -> str:
    return (DOCS / name).read_text()


def test_the_campaign_keys_page_documents_every_key_with_its_default():
    page = _page("campaign-keys.md")
    missing = [key for key, _, default, _ in describe_schema()
               if f"| `{key}` |" not in page]
    assert not missing, f"docs/campaign-keys.md lacks these campaign keys: {missing}"
    for key, _, default, _ in describe_schema():
        row = next(line for line in page.splitlines() if line.startswith(f"| `{key}` |"))
        assert f"`{default}`" in row, f"{key}: docs/campaign-keys.md shows another default than {default!r}"


def test_the_run_directory_page_lists_the_summary_schema():
    from ilc.runs.summary import COLUMNS

    page = _page("run-directory.md")
    rows = [line for line in page.splitlines() if re.match(r"\| `[A-Za-z_]+` \| ", line)]
    assert rows == [f"| `{c.name}` | {c.dtype} | {c.unit or '-'} | {c.meaning} |" for c in COLUMNS]


def test_readme_starts_with_the_two_commands_and_links_every_page():
    head = README[:3000]
    assert "make demo" in head and "make test" in head
    linked = set(re.findall(r"\]\(docs/([a-z-]+\.md)\)", README))
    pages = {p.name for p in DOCS.glob("*.md")}
    assert linked == pages, f"README links {sorted(linked - pages)} (missing) and not {sorted(pages - linked)}"
    assert len(README.splitlines()) < 100        # a quick start, the rest in docs/
    for name in pages:                           # and every relative link of a page leads to a file
        for target in re.findall(r"\]\(([^)#:\s]+)(?:#[^)]*)?\)", _page(name)):
            assert (DOCS / target).exists(), f"docs/{name}: link to {target}, which does not exist"


def _blocks(page: str, lang: str) -> list[str]:
    """The ```lang code blocks of ``docs/<page>``."""
    return [b.split("\n```", 1)[0] for b in _page(page).split(f"```{lang}\n")[1:]]


def test_the_notebook_example_runs(injection_fmu, monkeypatch):
    """docs/python-api.md's example, as written but with 2 cycles instead of 10."""
    import matplotlib

    matplotlib.use("Agg")
    [code] = [b for b in _blocks("python-api.md", "python") if "cycles=10)" in b and "on_cycle" not in b]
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

    job, vendor = _blocks("ci.md", "yaml")[1:]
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
    [code] = [b.split("\n```", 1)[0] for b in page.split("```python\n")[1:] if "on_cycle=progress" in b]
    assert "on_cycle=progress" in code and "cycles=10" in code
    monkeypatch.chdir(ROOT)
    exec(compile(code.replace("cycles=10", "cycles=2"), "docs/python-api.md", "exec"), {})
    out = capsys.readouterr().out
    assert "cycle   1: J_ex" in out and "cycle   2: J_ex" in out and "<RunResult paper: 2 of 100 cycles" in out


def test_the_readme_points_to_the_docs_pages():
    for page in ("docs/cli.md", "docs/python-api.md"):
        assert page in README and (ROOT / page).is_file()
