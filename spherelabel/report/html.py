"""Self-contained HTML pages: sections, tables (top three shaded per column), figures.

Tables shade the best, second and third value of each ranked column dark, medium and light blue,
as the paper's feature-comparison tables do. Figures are PNG files next to the page, linked by
relative path, so the folder can be zipped or served as it is.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SHADES = ("#6baed6", "#9ecae1", "#deebf7")
"""Background of the best, second and third value (dark, medium, light blue)."""

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .85em; }
th, td { border: 1px solid #ccc; padding: .25em .55em; text-align: right; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
td.top1 { background: #6baed6; font-weight: bold; } td.top2 { background: #9ecae1; }
td.top3 { background: #deebf7; }
figure { display: inline-block; margin: .5em 1em .5em 0; vertical-align: top; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .8em; color: #555; max-width: 560px; }
p.note { color: #666; font-size: .9em; } nav a { margin-right: 1em; }
"""

Cell = str | int | float | None


def fmt(value: Cell, digits: int = 3) -> str:
    """A cell as text: floats to ``digits`` decimals (large ones with separators), None as –."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 10_000 else f"{value:.{digits}f}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def top_ranks(values: Sequence[Any], *, higher_better: bool = True, top: int = 3) -> list[int]:
    """Rank (1 = best) of each value among the numeric ones, 0 outside the top ``top``; equal
    values share a rank."""
    numeric = sorted(
        {float(v) for v in values if isinstance(v, int | float) and not math.isnan(float(v))},
        reverse=higher_better,
    )[:top]
    out = []
    for v in values:
        if isinstance(v, int | float) and not math.isnan(float(v)) and float(v) in numeric:
            out.append(numeric.index(float(v)) + 1)
        else:
            out.append(0)
    return out


def table(
    headers: Sequence[str],
    rows: Sequence[Sequence[Any]],
    *,
    ranked: Mapping[int, bool] | None = None,
    top: int = 3,
    digits: int = 3,
) -> str:
    """An HTML table; ``ranked`` maps a column index to ``higher_better`` and shades its top
    ``top`` cells (classes ``top1``..``top3``)."""
    ranks: dict[int, list[int]] = {
        col: top_ranks([r[col] for r in rows], higher_better=hb, top=top)
        for col, hb in (ranked or {}).items()
    }
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = []
    for i, row in enumerate(rows):
        cells = []
        for j, value in enumerate(row):
            rank = ranks.get(j, [0] * len(rows))[i]
            cls = f' class="top{rank}"' if rank else ""
            cells.append(f"<td{cls}>{html.escape(fmt(value, digits))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def figure(src: str, caption: str) -> str:
    return (
        f'<figure><img src="{html.escape(src)}" alt="{html.escape(caption)}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def paragraph(text: str, *, note: bool = False) -> str:
    cls = ' class="note"' if note else ""
    return f"<p{cls}>{html.escape(text)}</p>"


@dataclass
class Page:
    """An HTML page of sections, each with an id (anchor), a title and body HTML."""

    title: str
    intro: str = ""
    sections: list[tuple[str, str, str]] = field(default_factory=list)

    def add(self, anchor: str, title: str, *parts: str) -> None:
        self.sections.append((anchor, title, "\n".join(parts)))

    def render(self) -> str:
        nav = " ".join(f'<a href="#{a}">{html.escape(t)}</a>' for a, t, _ in self.sections)
        body = "\n".join(
            f'<section id="{a}"><h2>{html.escape(t)}</h2>\n{b}\n</section>'
            for a, t, b in self.sections
        )
        intro = paragraph(self.intro) if self.intro else ""
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(self.title)}</title><style>{STYLE}</style></head><body>"
            f"<h1>{html.escape(self.title)}</h1>{intro}<nav>{nav}</nav>\n{body}\n</body></html>\n"
        )

    def write(self, path: str | Path) -> Path:
        from ..io.atomic import atomic_output

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path) as fh:
            fh.write(self.render().encode("utf-8"))
        return path
