"""report.html in a real browser (issue 18): no console errors, every image loads, no horizontal
overflow at 1280 px.  Playwright driving the system's Chromium where pip has Playwright, else the
Chromium command line (headless, with a small script added to a copy of the page); skipped, with the
reason, where there is no Chromium."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ilc.report.pages import write_report

from .test_report_sections import _store

WIDTH = 1280
pytestmark = pytest.mark.slow       # a browser start per test: `make test` (CI) runs them, test-fast does not


def _chromium() -> str | None:
    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome",
                                                        "google-chrome-stable")) if p), None)


#: measured in the page once it has loaded: the checks, as JSON
_PROBE = """
(() => {
  const imgs = Array.from(document.images);
  return JSON.stringify({
    images: imgs.length,
    broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt),
    scroll_width: document.documentElement.scrollWidth,
    inner_width: window.innerWidth,
    errors: window.__errors || [],
  });
})()
"""

#: put first into <head>: records console.error and uncaught errors for the probe
_RECORDER = """<script>window.__errors = [];
const _e = console.error; console.error = (...a) => { window.__errors.push(a.join(' ')); _e(...a); };
window.addEventListener('error', ev => window.__errors.push(String(ev.message || ev.target.src || ev)), true);
</script>"""


def _with_playwright(page: Path, chromium: str) -> dict:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        tab = browser.new_page(viewport={"width": WIDTH, "height": 900})
        errors: list[str] = []
        tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        tab.on("pageerror", lambda e: errors.append(str(e)))
        tab.on("requestfailed", lambda r: errors.append(f"failed to load {r.url[:60]}"))
        tab.goto(page.as_uri(), wait_until="load")
        got = json.loads(tab.evaluate(_PROBE))
        browser.close()
    got["errors"] += errors
    return got


def _with_command_line(page: Path, chromium: str, tmp_path: Path) -> dict:
    """A copy of the page with the recorder first and the probe last, dumped after load."""
    text = page.read_text(encoding="utf-8")
    probe = (f"<script>window.addEventListener('load', () => {{ const d = document.createElement('pre'); "
             f"d.id = '__probe'; d.textContent = {_PROBE.strip()}; document.body.appendChild(d); }});</script>")
    copy = tmp_path / "probed.html"
    copy.write_text(text.replace("<head>", "<head>" + _RECORDER, 1).replace("</body>", probe + "</body>", 1),
                    encoding="utf-8")
    r = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", f"--window-size={WIDTH},900",
                        "--virtual-time-budget=5000", "--dump-dom", copy.as_uri()],
                       capture_output=True, text=True, timeout=120)
    dom = r.stdout
    assert 'id="__probe"' in dom, f"the page did not finish loading in Chromium: {r.stderr[-500:]}"
    import html

    return json.loads(html.unescape(dom.split('id="__probe">', 1)[1].split("</pre>", 1)[0]))


@pytest.fixture(scope="module")
def report_page(tmp_path_factory, injection_fmu) -> Path:
    store = _store(tmp_path_factory.mktemp("browser"), "frozen_sprue.yaml", cycles=12)
    return write_report(store)[1]


def test_the_report_renders_cleanly_in_chromium(report_page, tmp_path):
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium): the browser check needs one")
    try:
        import playwright  # noqa: F401

        got = _with_playwright(report_page, chromium)
    except ImportError:
        got = _with_command_line(report_page, chromium, tmp_path)
    assert got["errors"] == [], got["errors"]
    assert got["images"] == 4 and got["broken"] == [], got
    assert got["scroll_width"] <= got["inner_width"] == WIDTH, got      # no horizontal scroll bar


def test_the_command_line_check_agrees(report_page, tmp_path):
    """The fallback for a CI without Playwright works too (and sees the same page)."""
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium): the browser check needs one")
    got = _with_command_line(report_page, chromium, tmp_path)
    assert got["errors"] == [] and got["images"] == 4 and got["broken"] == []
    assert got["scroll_width"] <= got["inner_width"], got


def test_the_check_sees_a_broken_page(tmp_path):
    """A page with a missing image, a script error and a 3000 px table fails each check."""
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium): the browser check needs one")
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>'
                   '<img alt="gone" src="missing.png"><table style="width:3000px"><tr><td>x</td></tr></table>'
                   "<script>undefined_function();</script></body></html>")
    runs = [_with_command_line(bad, chromium, tmp_path)]
    try:
        import playwright  # noqa: F401

        runs.append(_with_playwright(bad, chromium))
    except ImportError:
        pass
    for got in runs:
        assert got["broken"] == ["gone"] and got["scroll_width"] > WIDTH
        assert any("undefined_function" in e for e in got["errors"]), got["errors"]
