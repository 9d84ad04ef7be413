"""One look for every HTML page the tool writes: a page shell, tables, embedded figures."""

from __future__ import annotations

import base64
import html
from pathlib import Path

STYLE = """body{font-family:sans-serif;max-width:1150px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;font-size:14px}
th{background:#eee}tr.bad td{background:#fde2e2}tr.ok td{background:#e6f4e6}img{max-width:100%}
.summary{font-size:16px;background:#f4f4f8;padding:0.8em 1em;border-radius:6px}"""


def page(title: str, body: str) -> str:
    """A whole HTML document; ``body`` is trusted HTML (escape what comes from outside)."""
    return (f'<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}'
            f"</title><style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1>"
            f"{body}</body></html>")


def image(path: Path) -> str:
    """A PNG embedded in the page (the page stays one self-contained file)."""
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(Path(path).stem)}">'


def fmt(x) -> str:
    if isinstance(x, float):
        return "n/a" if x != x else f"{x:.4g}"
    return html.escape(str(x))


def table(header: list, rows: list, classes: list | None = None) -> str:
    """An HTML table; cells are escaped; ``classes`` marks rows ("ok", "bad")."""
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join(
        f"<tr class='{(classes or [''] * len(rows))[i]}'>" + "".join(f"<td>{fmt(c)}</td>" for c in r)
        + "</tr>" for i, r in enumerate(rows))
    return f"<table><tr>{head}</tr>{body}</table>"
