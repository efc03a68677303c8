"""The page of a dsnvo HTML report: one self-contained file, plotly.js inlined (gzip + base64,
unpacked by the browser), the figures' data as JSON, a trap that records script and load errors
into the page (read by the tests, shown to a reader), and the table and number helpers the
reports share.
"""

from __future__ import annotations

import base64
import functools
import gzip
import html
import json
import math
import os
from pathlib import Path

import numpy as np

from dsnvo.core.fileio import atomic_write_text

__all__ = ["CSS", "ERROR_TRAP", "fmt", "page", "plotly_js", "plotly_js_packed", "rounded", "table", "write_page"]

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.2em auto;max-width:1280px;color:#222;padding:0 1em}
h1{font-size:1.5em;margin-bottom:.2em} h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
.sub{color:#666;font-size:.9em} table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right} th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
.grid{display:grid;grid-template-columns:1fr 1fr;gap:.6em} .plot{min-height:380px}
.fail{color:#b00} .note{color:#666;font-size:.85em} a{color:#0b5cad}
@media (max-width:900px){.grid{grid-template-columns:1fr}}
"""

# Records any script error, and any element that failed to load (capture phase), into the DOM
# (read by the tests, shown to a reader).
ERROR_TRAP = ("<script>window.__dsnvoErrors=[];function __dsnvoErr(m){window.__dsnvoErrors.push(String(m));"
              "var d=document.getElementById('js-errors');if(d){d.textContent=window.__dsnvoErrors.join('\\n');"
              "d.style.display='block';}}"
              "window.addEventListener('error',function(e){var t=e.target;if(t&&t!==window&&(t.src||t.href)){"
              "__dsnvoErr('failed to load '+(t.src||t.href));}else{__dsnvoErr(e.message);}},true);"
              "window.addEventListener('unhandledrejection',function(e){__dsnvoErr('unhandled rejection: '+String(e.reason));});"
              "</script>")


# ============================================================================ page
@functools.lru_cache(maxsize=1)
def plotly_js() -> str:
    """The plotly.js bundle shipped with the installed plotly (cached), to inline in a report page."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


@functools.lru_cache(maxsize=1)
def plotly_js_packed() -> str:
    """plotly.js, gzip (deterministic: mtime 0) + base64."""
    return base64.b64encode(gzip.compress(plotly_js().encode("utf-8"), 9, mtime=0)).decode("ascii")


def page(title: str, body: list[str], figures: list[tuple[str, object]], compress: bool = True) -> str:
    """Whole HTML page; ``figures`` are (div id, plotly Figure) drawn into ``<div id=...>``.

    With ``compress`` plotly.js is stored gzip+base64 and unpacked by the browser's
    DecompressionStream (about 2.9 MB smaller); without it, it is inlined as plain text.
    """
    specs = []
    for div_id, fig in figures:
        specs.append({"id": div_id, "fig": json.loads(fig.to_json())})
    data = json.dumps(specs, separators=(",", ":")).replace("</", "<\\/")
    draw = ("function __dsnvoDraw(){var S=JSON.parse(document.getElementById('figs').textContent);"
            "S.forEach(function(s){var el=document.getElementById(s.id);if(!el)return;"
            "var L=s.fig.layout||{};L.modebar={orientation:'v'};"
            "Plotly.newPlot(el,s.fig.data,L,{responsive:true,displaylogo:false});});"
            "document.body.setAttribute('data-plots-drawn',String(S.length));"
            # every resource the page fetched from anywhere but itself (0 for a self-contained report)
            "var R=(performance.getEntriesByType('resource')||[]).filter(function(r){"
            "return !/^(data|blob):/.test(r.name);});"
            "document.body.setAttribute('data-external-resources',String(R.length));}")
    if compress:
        packed = plotly_js_packed()
        loader = (
            f"<script id='plotly-gz' type='application/octet-stream'>{packed}</script>\n<script>{draw}\n"
            "(function(){var b=atob(document.getElementById('plotly-gz').textContent.trim());"
            "var u=new Uint8Array(b.length);for(var i=0;i<b.length;i++)u[i]=b.charCodeAt(i);"
            "if(typeof DecompressionStream==='undefined'){document.getElementById('js-errors').textContent="
            "'this browser cannot unpack the embedded plotly.js (no DecompressionStream); regenerate the report '"
            "+'with compress=False';document.getElementById('js-errors').style.display='block';return;}"
            "new Response(new Blob([u]).stream().pipeThrough(new DecompressionStream('gzip'))).text()"
            ".then(function(t){var s=document.createElement('script');s.text=t;document.head.appendChild(s);"
            "__dsnvoDraw();});})();</script>")
    else:
        loader = f"<script>{plotly_js()}</script>\n<script>{draw}\n__dsnvoDraw();</script>"
    return "\n".join([
        "<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>", f"<style>{CSS}</style>", ERROR_TRAP, "</head><body>",
        "<pre id='js-errors' style='display:none;color:#b00;border:1px solid #b00;padding:.5em'></pre>",
        *body,
        f"<script id='figs' type='application/json'>{data}</script>",
        loader, "</body></html>"])


def fmt(v, fmt: str = "{:.4f}", suffix: str = "") -> str:
    """``v`` by ``fmt`` with ``suffix``; "-" for None or a non-finite float, escaped text for a non-number."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    try:
        return fmt.format(float(v)) + suffix
    except (TypeError, ValueError):
        return html.escape(str(v))


def table(header: list[str], rows: list[list[str]]) -> str:
    """An HTML table of ``header`` and ``rows`` (cells are HTML already)."""
    th = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def rounded(a, nd: int = 3) -> list:
    """Rounded plain list (smaller pages)."""
    return np.round(np.asarray(a, float), nd).tolist()


def write_page(path: Path, text: str) -> Path:
    """Atomic write, readable like any file the user creates (the temporary file is 0600)."""
    atomic_write_text(path, text)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)
    return path
