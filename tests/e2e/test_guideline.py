"""The project's annotation guideline: a curator edits it in the annotate view, an annotator sees
it rendered there (markdown subset; HTML in it stays text), without an edit box."""

from __future__ import annotations

import json
from typing import Any

import pytest

from .conftest import Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}
GUIDE = """# Mangrove guideline

Paint **stems** before canopy; see [the guide](https://example.org/guide).

- Roots down to the *mud line*
- Skip what you cannot tell: `skip`

| key | class |
|---|---|
| 2 | Stem |

<img src=x onerror="window.__pwned = 1"> <script>window.__pwned = 2</script>
"""


def _route_exists(seeded: Seeded) -> None:
    status, _, _ = seeded.api("ana", "GET", f"/projects/{seeded.project['id']}/guideline")
    if status in (404, 405):
        pytest.skip("the server has no /projects/{id}/guideline route yet")


def _open_annotate(page: Any, seeded: Seeded) -> None:
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_selector("#view[data-view=annotate]")
    page.wait_for_selector("#guideline-panel #guideline-body", state="attached")


def test_curator_edits_annotator_reads(seeded: Seeded, browser: Any) -> None:
    _route_exists(seeded)
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "cora")
    _open_annotate(page, seeded)
    page.click("#guideline-edit")
    page.fill("#guideline-text", GUIDE)
    page.click("#guideline-save")
    page.wait_for_selector("#guideline-body h3:has-text('Mangrove guideline')")
    status, _, data = seeded.api("ana", "GET", f"/projects/{seeded.project['id']}/guideline")
    assert status == 200 and json.loads(data)["markdown"] == GUIDE
    ctx.close()

    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    _open_annotate(page, seeded)
    body = page.locator("#guideline-body")
    assert body.locator("h3").inner_text() == "Mangrove guideline"
    assert body.locator("strong").first.inner_text() == "stems"
    assert body.locator("li").all_inner_texts() == [
        "Roots down to the mud line",
        "Skip what you cannot tell: skip",
    ]
    assert body.locator("td").all_inner_texts() == ["2", "Stem"]
    link = body.locator("a")
    assert link.get_attribute("href") == "https://example.org/guide"
    assert link.get_attribute("rel") == "noopener noreferrer"
    # the HTML is shown as text: no element made from it, nothing ran
    assert body.locator("img, script").count() == 0
    assert "<img src=x" in body.inner_text()
    assert page.evaluate("window.__pwned") is None
    assert page.locator("#guideline-edit, #guideline-text").count() == 0  # no edit box

    # collapsed stays collapsed on the next visit (per project, in localStorage)
    page.click("#guideline-panel > summary")
    assert page.evaluate("document.getElementById('guideline-panel').open") is False
    page.wait_for_function(  # the toggle event, which stores it, comes in a later task
        "Object.keys(localStorage).some(k => k.startsWith('spherelabel.guideline.open.')"
        " && localStorage.getItem(k) === '0')"
    )
    page.reload()
    page.wait_for_selector("#guideline-panel #guideline-body", state="attached")
    assert page.evaluate("document.getElementById('guideline-panel').open") is False
    ctx.close()


def test_annotator_cannot_save_the_guideline(seeded: Seeded) -> None:
    _route_exists(seeded)
    body = json.dumps({"markdown": "# mine"}).encode()
    path = f"/projects/{seeded.project['id']}/guideline"
    status, _, _ = seeded.api("ana", "PUT", path, body, {"Content-Type": "application/json"})
    assert status == 403
