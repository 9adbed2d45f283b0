"""A self-contained HTML page: Plotly's bundled library, geomav's script and style, and the data,
all inside the one file, so that it opens offline, from a mail or an archive, years on.

The library (4.7 MB as plotly.min.js) and the data go in gzip-compressed and base64-encoded, and
the page unpacks them with the browser's own DecompressionStream: a page is less than half of what
the same inlined as text would be. The page is written beside its path and renamed onto it, so a
stop midway never leaves a half-written page where a whole one is expected.
"""

from __future__ import annotations

import base64
import functools
import gzip
import html
import re
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec

from geomav.whole import whole

ASSETS = resources.files(__package__)
READY = "data-ready"  # the body's attribute once everything is drawn (what a test waits for)
FAILED = "data-failed"  # ... or the error that stopped the page from drawing


@functools.cache
def _plotlyjs() -> str:
    """Plotly's bundled library (its Python package ships the very file a CDN serves), read once."""
    from plotly.offline import get_plotlyjs

    return str(get_plotlyjs())


@functools.cache
def _library() -> str:
    return _packed(_plotlyjs().encode())


def library_version() -> str:
    """The version of the plotly.js a page embeds (its banner says it)."""
    found = re.search(r"plotly\.js v(\S+)", _plotlyjs()[:1000])
    return found.group(1) if found else "unknown"


def _packed(data: bytes) -> str:
    return base64.b64encode(gzip.compress(data, compresslevel=6, mtime=0)).decode("ascii")


def _asset(name: str) -> str:
    return ASSETS.joinpath(name).read_text(encoding="utf-8")


def render(title: str, script: str, data: Any) -> str:
    """The page: title, the drawing script's asset name (it defines draw(data)), and its data (what
    msgspec encodes as JSON)."""
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_asset('page.css')}</style>",
        "</head><body>",
        f'<noscript>This page draws with JavaScript: {html.escape(title)}</noscript>',
        f'<script type="application/gzip" id="geomav-library">{_library()}</script>',
        f'<script type="application/gzip" id="geomav-data">{_packed(msgspec.json.encode(data))}</script>',
        f"<script>{_asset('common.js')}\n{_asset(script)}\n{_asset('boot.js')}</script>",
        "</body></html>",
    ])


def write(path: str | Path, page: str) -> int:
    """Write the page whole, or not at all (WriteError: the path, the cause); its size in bytes."""
    path = Path(path)
    path = path.resolve() if path.is_symlink() else path  # the page where the link points, the link kept
    data = page.encode("utf-8")
    with whole(path) as part:
        part.write_bytes(data)
    return len(data)
