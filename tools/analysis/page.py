"""One page of a report, written twice: as HTML (self-contained: the PNGs embedded, it opens offline) and as
Markdown beside its PNGs. Used by the run report and by the evaluation over seeds."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Section:
    """One heading of a page, with a paragraph and a table (first row the header) under it."""

    title: str
    note: str = ""
    rows: list[list[str]] | None = None
    level: int = 2


def render_markdown(title: str, sections: list[Section], figures: list[tuple[str, str, bytes]]) -> str:
    """The page as Markdown; the figures by file name (written beside it)."""

    def md(tab: list[list[str]]) -> str:
        if len(tab) < 2:
            return "(none)\n"
        out = ["| " + " | ".join(tab[0]) + " |", "|" + "---|" * len(tab[0])]
        out += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in tab[1:]]
        return "\n".join(out) + "\n"

    parts = [f"# {title}\n"]
    for sec in sections:
        parts.append("#" * sec.level + f" {sec.title}\n")
        if sec.note:
            parts.append(sec.note + "\n")
        if sec.rows is not None:
            parts.append(md(sec.rows))
    if figures:
        parts.append("## Figures\n")
    for name, caption, _ in figures:
        parts.append(f"![{name}]({name})\n\n{caption}\n")
    return "\n".join(parts)


def render_html(title: str, sections: list[Section], figures: list[tuple[str, str, bytes]]) -> str:
    """The page as one HTML file that opens offline: styles inline, the PNGs embedded as data URIs."""

    def tab(t: list[list[str]]) -> str:
        if len(t) < 2:
            return "<p>(none)</p>"
        head = "".join(f"<th>{html.escape(c)}</th>" for c in t[0])
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in t[1:])
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"

    body = [f"<h1>{html.escape(title)}</h1>"]
    for sec in sections:
        body.append(f"<h{sec.level}>{html.escape(sec.title)}</h{sec.level}>")
        if sec.note:
            body.append(f"<p>{html.escape(sec.note)}</p>")
        if sec.rows is not None:
            body.append(tab(sec.rows))
    if figures:
        body.append("<h2>Figures</h2>")
    body += [f'<figure><img alt="{html.escape(n)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'
             f"<figcaption>{html.escape(c)}</figcaption></figure>" for n, c, png in figures]
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #bbb;padding:2px 8px;"
             "font-size:13px;text-align:right}th{background:#eee}td:first-child{text-align:left}"
             "figure{margin:1.5em 0}img{max-width:100%}figcaption{font-size:13px;color:#444}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>" + "".join(body) + "</body></html>\n")


def write_page(out: Path, title: str, sections: list[Section], figures: list[tuple[str, str, bytes]]) -> None:
    """report.html, report.md and the figures' PNGs in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    for name, _, png in figures:
        (out / name).write_bytes(png)
    (out / "report.md").write_text(render_markdown(title, sections, figures))
    (out / "report.html").write_text(render_html(title, sections, figures))
