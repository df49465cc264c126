"""The README documents every campaign key, so the table cannot go stale silently."""

from pathlib import Path

from ilc.campaign import describe_schema

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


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
