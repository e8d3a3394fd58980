"""One self-contained HTML page: PNG figures embedded as base64, tables of numbers beside them.

Every ``<img>`` marks its own load in the DOM (``data-loaded="1"``, or ``"error"``),
and ``<body data-images-loaded="N">`` counts the loaded ones, so a headless browser's
DOM dump shows whether each image decoded.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["Section", "page", "table"]

_ONLOAD = ("this.setAttribute('data-loaded','1');"
           "document.body.setAttribute('data-images-loaded',"
           "document.querySelectorAll('img[data-loaded=\"1\"]').length)")
_ONERROR = "this.setAttribute('data-loaded','error')"

_STYLE = """
body { font-family: sans-serif; margin: 2em; color: #222; }
section { display: flex; flex-wrap: wrap; gap: 1.5em; margin-bottom: 2.5em; align-items: flex-start; }
section h2 { width: 100%; margin-bottom: 0.2em; }
img { max-width: 1000px; width: 100%; border: 1px solid #ddd; }
.fig { flex: 2 1 640px; }
.numbers { flex: 1 1 300px; }
table { border-collapse: collapse; font-size: 0.9em; margin-bottom: 1em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }
th { background: #f0f0f0; }
td.l, th.l { text-align: left; }
p.note { color: #555; max-width: 60em; }
"""


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_cell(x) for x in v)
    return str(v)


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], *, css_class: str = "") -> str:
    """An HTML table of ``rows`` (values formatted compactly; first column left-aligned)."""
    head = "".join(f"<th{' class=l' if i == 0 else ''}>{html.escape(h)}</th>" for i, h in enumerate(headers))
    body = "".join(
        "<tr>" + "".join(f"<td{' class=l' if i == 0 else ''}>{html.escape(_cell(v))}</td>" for i, v in enumerate(r))
        + "</tr>" for r in rows)
    cls = f' class="{css_class}"' if css_class else ""
    return f"<table{cls}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


class Section:
    """A figure (a PNG file) with its HTML tables of numbers."""

    def __init__(self, title: str, png: Path | None, numbers_html: str = "", note: str = "") -> None:
        self.title = title
        self.png = png
        self.numbers_html = numbers_html
        self.note = note

    def render(self) -> str:
        parts = [f"<section id=\"{html.escape(self.png.stem if self.png else self.title)}\">",
                 f"<h2>{html.escape(self.title)}</h2>"]
        if self.note:
            parts.append(f"<p class=\"note\">{html.escape(self.note)}</p>")
        if self.png is not None:
            data = base64.b64encode(self.png.read_bytes()).decode("ascii")
            parts.append(f"<div class=\"fig\"><img alt=\"{html.escape(self.png.name)}\" "
                         f"data-file=\"{html.escape(self.png.name)}\" onload=\"{html.escape(_ONLOAD)}\" "
                         f"onerror=\"{html.escape(_ONERROR)}\" src=\"data:image/png;base64,{data}\"></div>")
        if self.numbers_html:
            parts.append(f"<div class=\"numbers\">{self.numbers_html}</div>")
        parts.append("</section>")
        return "\n".join(parts)


def page(title: str, intro_html: str, sections: Sequence[Section]) -> str:
    """The whole document."""
    body = "\n".join(s.render() for s in sections)
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head>\n"
            f"<body data-images-loaded=\"0\" data-images=\"{sum(1 for s in sections if s.png)}\">\n"
            f"<h1>{html.escape(title)}</h1>\n{intro_html}\n{body}\n</body></html>\n")
