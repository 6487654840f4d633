"""A small report builder: stages with text, tables, figures and the command that reproduces
each, written as both Markdown and self-contained-looking HTML (figures stay PNG files)."""

from __future__ import annotations

import html
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from vinedata.atomic import atomic_path


def _fmt(v: Any, decimals: int | None = None) -> str:
    """Counts as integers; other numbers with `decimals` places (3 by default, none from
    1000 up); NaN and None as a dash."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        v = float(v)
        if math.isnan(v):
            return "–"
        if decimals is None:
            decimals = 3 if abs(v) < 1000 else 0
        return f"{v:.{decimals}f}"
    return str(v)


@dataclass
class Table:
    """Rows of a table; `decimals` sets the places of a column's floats (a mean of counts
    keeps one: `3.9` clusters), every other float has three, and integers print as integers."""

    rows: list[dict[str, Any]]
    caption: str = ""
    decimals: dict[str, int] = field(default_factory=dict)

    @property
    def columns(self) -> list[str]:
        cols: list[str] = []
        for r in self.rows:
            cols += [c for c in r if c not in cols]
        return cols

    def cell(self, row: dict[str, Any], column: str) -> str:
        return _fmt(row.get(column, ""), self.decimals.get(column))

    def markdown(self) -> str:
        cols = self.columns
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(self.cell(r, c) for c in cols) + " |" for r in self.rows]
        if self.caption:
            lines.append(f"\n*{self.caption}*")
        return "\n".join(lines)

    def html(self) -> str:
        cols = self.columns
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(self.cell(r, c))}</td>" for c in cols)
                       + "</tr>" for r in self.rows)
        cap = f"<caption>{html.escape(self.caption)}</caption>" if self.caption else ""
        return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


@dataclass
class Section:
    title: str
    command: str = ""
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (relative path, caption)
    seconds: float | None = None


@dataclass
class Report:
    title: str
    intro: str = ""
    sections: list[Section] = field(default_factory=list)

    def section(self, title: str, command: str = "") -> Section:
        s = Section(title, command)
        self.sections.append(s)
        return s

    def markdown(self) -> str:
        out = [f"# {self.title}", "", self.intro, ""]
        for s in self.sections:
            out += [f"## {s.title}", ""]
            if s.seconds is not None:
                out += [f"_{s.seconds:.1f} s_", ""]
            if s.command:
                out += ["```", s.command, "```", ""]
            out += [t + "\n" for t in s.text]
            out += [t.markdown() + "\n" for t in s.tables]
            out += [f"![{cap}]({path})\n\n*{cap}*\n" for path, cap in s.figures]
        return "\n".join(out)

    def html(self) -> str:
        css = ("body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222;"
               "padding:0 1em}h1{color:#2c5e1a}h2{border-bottom:1px solid #ccc;margin-top:2em}"
               "pre{background:#f4f4f4;padding:.6em;overflow-x:auto}"
               "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
               "padding:.25em .6em;text-align:right}th{background:#eef4ea}"
               "caption{caption-side:bottom;font-style:italic;padding:.3em}"
               "figure{display:inline-block;margin:.5em;max-width:520px;vertical-align:top}"
               "figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.9em}"
               "nav a{margin-right:1em}.t{color:#777;font-size:.9em}")
        nav = " ".join(f'<a href="#s{i}">{html.escape(s.title)}</a>'
                       for i, s in enumerate(self.sections))
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}"
                 f"</title><style>{css}</style></head><body><h1>{html.escape(self.title)}</h1>",
                 f"<p>{html.escape(self.intro)}</p><nav>{nav}</nav>"]
        for i, s in enumerate(self.sections):
            parts.append(f'<h2 id="s{i}">{html.escape(s.title)}</h2>')
            if s.seconds is not None:
                parts.append(f"<p class='t'>{s.seconds:.1f} s</p>")
            if s.command:
                parts.append(f"<pre>{html.escape(s.command)}</pre>")
            parts += [f"<p>{html.escape(t)}</p>" for t in s.text]
            parts += [t.html() for t in s.tables]
            parts += [f"<figure><img src='{html.escape(p)}' alt='{html.escape(c)}'>"
                      f"<figcaption>{html.escape(c)}</figcaption></figure>" for p, c in s.figures]
        parts.append("</body></html>")
        return "\n".join(parts)

    def write(self, outdir: str | Path) -> tuple[Path, Path]:
        outdir = Path(outdir)
        md, ht = outdir / "report.md", outdir / "report.html"
        for path, text in ((md, self.markdown()), (ht, self.html())):
            with atomic_path(path, overwrite=True) as tmp:
                tmp.write_text(text)
        return md, ht


def rows_from(mapping: dict[str, dict[str, Any]], key: str = "name",
              columns: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """{name: {col: value}} -> [{key: name, col: value}] (tables from nested results)."""
    rows = []
    for name, vals in mapping.items():
        row = {key: name}
        row.update({c: vals[c] for c in (columns or vals) if c in vals})
        rows.append(row)
    return rows
