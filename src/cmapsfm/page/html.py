"""HTML building blocks: escaped text, tables, embedded pictures, the page skeleton."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from typing import Iterable

from .. import __version__


@dataclass(frozen=True)
class Section:
    """One section of a page: its anchor, heading and HTML body."""

    id: str
    title: str
    body: str


def esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def number(value: object) -> str:
    """Thousands separated integers, floats to 3 significant decimals."""
    if isinstance(value, bool) or value is None:
        return esc("" if value is None else value)
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:,.3f}".rstrip("0").rstrip(".") if abs(value) < 1000 else f"{value:,.0f}"
    return esc(value)


def table(headers: Iterable[str], rows: Iterable[Iterable[object]], *,
          numeric_from: int = 1) -> str:
    """A table; columns from ``numeric_from`` on are right-aligned numbers."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = [f'<td class="{"n" if k >= numeric_from else "t"}">{number(v)}</td>'
                 for k, v in enumerate(row)]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def picture(data: bytes, alt: str, *, mime: str = "image/png", caption: str = "",
            width: int | None = None) -> str:
    """A figure with the picture embedded as a data URI (the page needs no other file)."""
    src = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
    size = f' style="max-width:{width}px"' if width else ""
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{src}" alt="{esc(alt)}"{size}>{cap}</figure>'


def paragraph(text: str, cls: str = "") -> str:
    attr = f' class="{cls}"' if cls else ""
    return f"<p{attr}>{esc(text)}</p>"


_STYLE = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0;color:#1d2329;
background:#f6f7f8}
header{background:#12324a;color:#fff;padding:14px 28px}
header h1{margin:0;font-size:20px}
header p{margin:4px 0 0;color:#c9d8e4;font-size:13px}
nav{padding:8px 28px;background:#e6ebef;font-size:13px}
nav a{margin-right:14px;color:#12324a}
main{padding:8px 28px 40px;max-width:1280px}
section{background:#fff;border:1px solid #dde3e8;border-radius:6px;padding:6px 20px 16px;
margin:16px 0}
h2{font-size:17px;border-bottom:1px solid #e3e8ec;padding-bottom:6px}
.verdict{font-size:17px;font-weight:600}
.good{color:#116633}.bad{color:#a4161a}.note{color:#55606a;font-size:13px}
table{border-collapse:collapse;margin:8px 0;font-size:13px}
th,td{border-bottom:1px solid #e3e8ec;padding:3px 10px}
th{text-align:left;background:#f0f3f5}
td.n{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:10px 0;display:inline-block;vertical-align:top}
figure img{max-width:100%;height:auto;border:1px solid #dde3e8;cursor:zoom-in}
figure img.big{max-width:none;cursor:zoom-out}
figcaption{font-size:12px;color:#55606a;max-width:900px}
.cols{display:flex;gap:16px;align-items:flex-start;overflow-x:auto}
.cols>div{flex:1 1 0;min-width:260px}
"""

# Clicking a picture shows it at full size; clicking again fits it to the page.
_SCRIPT = ("document.querySelectorAll('figure img').forEach(i=>i.addEventListener('click',"
           "()=>i.classList.toggle('big')));")


def document(title: str, subtitle: str, sections: list[Section]) -> str:
    """The whole page: header, a table of contents, then the sections in order."""
    nav = "".join(f'<a href="#{s.id}">{esc(s.title)}</a>' for s in sections)
    body = "".join(f'<section id="{s.id}"><h2>{esc(s.title)}</h2>{s.body}</section>'
                   for s in sections)
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width,initial-scale=1">'
            f'<meta name="generator" content="cmapsfm {esc(__version__)}">'
            f"<title>{esc(title)}</title><style>{_STYLE}</style></head><body>"
            f"<header><h1>{esc(title)}</h1><p>{esc(subtitle)}</p></header>"
            f"<nav>{nav}</nav><main>{body}</main><script>{_SCRIPT}</script></body></html>\n")
