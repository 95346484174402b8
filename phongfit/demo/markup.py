"""The page's HTML: sections as :class:`Fragment` s, escaping and small element helpers,
and the whole page (inline CSS, relative script links, no external files)."""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field


@dataclass
class Fragment:
    """One section of the page: its id, title, HTML body and the files it wrote."""

    id: str
    title: str
    html: str
    files: list[str] = field(default_factory=list)


def fmt(v: float | None, digits: int = 4) -> str:
    """``v`` to ``digits`` significant digits; a dash for None and non-finite values."""
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.{digits}g}"


def esc(s: str) -> str:
    """``s`` escaped for HTML text and attribute values."""
    return html.escape(str(s), quote=True)


def img(src: str, alt: str, cls: str = "") -> str:
    """An ``<img>`` with its alternative text (every image of the page has one)."""
    c = f' class="{cls}"' if cls else ""
    return f'<img src="{esc(src)}" alt="{esc(alt)}"{c}>'


def para(*sentences: str) -> str:
    """One paragraph of already-escaped sentences."""
    return "<p>" + " ".join(sentences) + "</p>"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;
margin:0 auto;padding:1em 1.5em;color:#222;line-height:1.5;background:#fafafa}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:2em}h3{font-size:1.05em;margin:1.2em 0 .4em}
section p{max-width:60em}
img{max-width:100%;height:auto;border:1px solid #ddd;background:#fff}
img.render,img.anim,canvas.render{image-rendering:pixelated}
img.render,canvas.render{width:100%;height:auto}.row>figure{flex:1 1 170px;max-width:400px}
.row>figure.small-f{max-width:240px}canvas.plot{max-width:100%;height:auto;border:1px solid #ddd}
img.anim{width:min(100%,960px)}figure{margin:0}figcaption{font-size:.88em;color:#555}
.row{display:flex;flex-wrap:wrap;gap:1em;align-items:center}
.controls{display:flex;flex-wrap:wrap;gap:.6em}
fieldset{border:1px solid #ccc;padding:.3em .6em;min-width:0}
fieldset label{display:block;white-space:nowrap}input[type=range]{width:11em;max-width:60vw;
vertical-align:middle}input[type=color]{width:2.2em;height:1.4em;padding:0;
vertical-align:middle}
.relerr span{display:inline-block;margin-right:1em;font-family:monospace}
table{border-collapse:collapse;margin:.8em 0;font-size:.92em;max-width:100%}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#eee}td:first-child{text-align:left;font-family:monospace}
.small{font-size:.88em;color:#555}nav a{margin-right:.8em;display:inline-block}
footer{margin-top:3em;color:#777;font-size:.85em}
@media (max-width:600px){body{padding:.5em .6em}table{font-size:.75em;width:100%;
table-layout:fixed}td,th{padding:.15em .2em;overflow-wrap:anywhere}th{font-weight:600}}
"""


def render_page(title: str, intro: str, sections: list[Fragment], footer: str,
                scripts: tuple[str, ...] = ()) -> str:
    """The whole page: a simple template with inline CSS, the ``scripts`` (relative
    links, loaded at the end of the body), no external files."""
    nav = " ".join(f'<a href="#{s.id}">{esc(s.title)}</a>' for s in sections)
    body = "\n".join(f'<section id="{s.id}">\n<h2>{esc(s.title)}</h2>\n{s.html}\n</section>'
                     for s in sections)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            f"<h1>{esc(title)}</h1>\n<p>{intro}</p>\n<nav>{nav}</nav>\n{body}\n"
            f"<footer>{footer}</footer>\n"
            + "".join(f'<script src="{esc(src)}"></script>\n' for src in scripts)
            + "</body>\n</html>\n")


__all__ = ["Fragment", "fmt", "esc", "img", "para", "render_page"]
