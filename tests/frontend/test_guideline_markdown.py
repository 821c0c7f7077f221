"""The guideline's markdown subset (frontend/js/annotate/guideline.js): structure, and raw HTML or
script links never becoming elements."""

from __future__ import annotations

from typing import Any

from .conftest import run


def _render(page: Any, text: str) -> dict[str, Any]:
    return dict(
        run(
            page,
            """
        const { renderMarkdown } = await m("annotate/guideline");
        const div = document.createElement("div");
        div.append(renderMarkdown(arg));
        const tags = [...div.querySelectorAll("*")].map((e) => e.tagName.toLowerCase());
        const links = [...div.querySelectorAll("a")].map((a) => a.getAttribute("href"));
        return { html: div.innerHTML, text: div.textContent, tags, links };
    """,
            text,
        )
    )


def test_headings_lists_tables_and_inline_marks(page: Any) -> None:
    out = _render(
        page,
        "# Title\n\nSome **bold** and *italic* and `code`.\n\n- one\n- two\n\n"
        "1. first\n2. second\n\n"
        "| a | b |\n|---|---|\n| 1 | **2** |\n\n---\n",
    )
    assert out["tags"] == [
        "h3", "p", "strong", "em", "code", "ul", "li", "li", "ol", "li", "li",
        "table", "thead", "tr", "th", "th", "tbody", "tr", "td", "td", "strong", "hr",
    ]  # fmt: skip
    assert "Some bold and italic and code." in out["text"]


def test_html_stays_text_and_unsafe_links_are_not_links(page: Any) -> None:
    out = _render(
        page,
        '<img src=x onerror="alert(1)"> <b>x</b>\n\n[ok](https://example.org) '
        "[bad](javascript:alert(1)) [data](data:text/html,x) [rel](docs/guide.md)",
    )
    assert "img" not in out["tags"] and "b" not in out["tags"]
    assert "&lt;img" in out["html"] and '<img src=x onerror="alert(1)">' in out["text"]
    assert out["links"] == ["https://example.org", "docs/guide.md"]
    assert "[bad](javascript:alert(1))" in out["text"]
