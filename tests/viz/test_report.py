"""report.html: written by every run and by compare, self-contained, and rendered by a real browser.

The browser is Debian's ``chromium`` (``make test`` installs it where it can); without it the
rendering tests are skipped with the reason. Network access of the page is disabled by a host
resolver rule, so a report that needed the internet would log a loading error.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine "
                                   "(apt-get install chromium; `make test` tries to install it)")


def render(page: Path, tmp_path: Path) -> tuple[str, str]:
    """DOM after the page's scripts ran (headless chromium --dump-dom) and the browser's log."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", "--enable-logging=stderr", "--v=0",
           "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=15000", "--window-size=1280,900",
           "--dump-dom", page.resolve().as_uri()]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=25)
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout, p.stderr


def console_errors(log: str) -> list[str]:
    """Lines of chromium's log that report a page error (uncaught exception, console.error, failed load)."""
    return [l for l in log.splitlines()
            if "CONSOLE" in l and ("Uncaught" in l or "ERROR" in l.split("CONSOLE")[0] or "console.error" in l)
            or "Failed to load resource" in l or "net::ERR" in l]


def expected_figures(html_text: str) -> int:
    m = re.search(r"<script id='figs' type='application/json'>(.*?)</script>", html_text, re.S)
    assert m, "figure data block missing"
    return len(json.loads(m.group(1)))


def assert_self_contained(html_text: str) -> None:
    # no element loads anything: no script/link/img/iframe with a src/href to a URL
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)\s*=", html_text, re.I)
    assert "cdn.plot.ly" not in html_text and "cdn.jsdelivr" not in html_text


def test_every_run_writes_a_self_contained_report(recorded_run):
    page = recorded_run / "report.html"
    text = page.read_text()
    assert_self_contained(text)
    assert expected_figures(text) == 6  # top, side, error, status, timing, scale drift
    m = json.loads((recorded_run / "metrics.json").read_text())
    assert m["viz"]["report"]["bytes"] == page.stat().st_size < 3_000_000
    for label in ("ATE RMSE, Sim(3) aligned", "ATE RMSE, SE(3) aligned", "RPE translation", "t_rel", "r_rel",
                  "scale", "tracked fraction", "fps total"):
        assert label in text, label


@needs_browser
def test_run_report_renders_in_chromium_without_js_errors(recorded_run, tmp_path):
    page = recorded_run / "report.html"
    dom, log = render(page, tmp_path)
    n = expected_figures(page.read_text())
    assert f'data-plots-drawn="{n}"' in dom, "the figures were not drawn"
    assert 'data-external-resources="0"' in dom  # nothing fetched from outside the file
    assert dom.count("js-plotly-plot") >= n
    assert dom.count("class=\"main-svg\"") >= n  # plotly drew SVG for every figure
    err = re.search(r'<pre id="js-errors"[^>]*>(.*?)</pre>', dom, re.S)
    assert err is not None and err.group(1).strip() == "", err.group(1) if err else "no error box"
    assert console_errors(log) == []


def test_compare_writes_a_report_linking_every_cell(compared):
    cdir, seq = compared
    page = cdir / "report.html"
    text = page.read_text()
    assert_self_contained(text)
    links = re.findall(r"<a href='([^']+)'", text)
    assert links, "no link to the cells' reports"
    for l in links:
        assert (cdir / l).resolve().is_file(), l
    assert {Path(l).parent.name for l in links} == {"gt-ba-r0", "none-ba-r0"}
    assert expected_figures(text) == 4  # top, side, error, scale drift for the sequence
    assert "gt + BA" in text and "none + BA" in text


@needs_browser
def test_compare_report_renders_in_chromium(compared, tmp_path):
    cdir, _ = compared
    page = cdir / "report.html"
    dom, log = render(page, tmp_path)
    n = expected_figures(page.read_text())
    assert f'data-plots-drawn="{n}"' in dom and 'data-external-resources="0"' in dom
    err = re.search(r'<pre id="js-errors"[^>]*>(.*?)</pre>', dom, re.S)
    assert err is not None and err.group(1).strip() == ""
    # every method overlaid: a trace per method plus ground truth in the top-down view
    assert dom.count("class=\"main-svg\"") >= n
    assert console_errors(log) == []


@needs_browser
def test_uncompressed_report_renders_too(recorded_run, tmp_path):
    from dsnvo.viz.report import write_run_report

    import shutil as sh

    rd = tmp_path / "copy"
    sh.copytree(recorded_run, rd, ignore=sh.ignore_patterns("*.rrd", "state"))
    page = write_run_report(rd, compress=False)
    dom, log = render(page, tmp_path)
    assert f'data-plots-drawn="{expected_figures(page.read_text())}"' in dom
    assert console_errors(log) == []
