"""The review queue's real count (beyond the page the view loads), a note on skip, and the
assign control for the project's curator (not only admins)."""

from __future__ import annotations

import json
from typing import Any

import pytest

from .conftest import Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}


def _open_total(seeded: Seeded) -> int:
    status, headers, _ = seeded.api(
        "cora", "GET", f"/review?project_id={seeded.project['id']}&status=open&limit=1"
    )
    assert status == 200
    return int(headers["X-Total-Count"])


def test_the_count_is_the_real_total_skip_takes_a_note_curators_assign(
    seeded: Seeded, browser: Any
) -> None:
    # more open items than the view loads at once (its page is 200), all of low score
    items = [
        {"region": {"row0": 120, "col0": 4 * k % 356, "row1": 124, "col1": 4 * k % 356 + 4},
         "score": 0.001 + k * 1e-6}
        for k in range(205)
    ]  # fmt: skip
    body = json.dumps({"scan_id": seeded.scan["id"], "items": items}).encode()
    status, _, data = seeded.api(
        "cora", "POST", "/review", body, {"Content-Type": "application/json"}
    )
    assert status == 201, data
    total = _open_total(seeded)
    assert total > 200

    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "cora")  # the project's curator, not an admin
    page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
    page.wait_for_selector("#view[data-view=review] li.item")
    count = page.inner_text("#review-count")
    assert count.startswith(f"{total} items") and "200" in count, count
    assert page.locator("li.item").count() == 200

    # the curator sees the assign control and sends the first item to ana
    first = page.eval_on_selector("li.item", "e => Number(e.dataset.item)")
    page.select_option("li.item.selected select.assign", label="ana")
    for _ in range(50):  # the view assigns, then reloads the queue
        status, _, data = seeded.api("cora", "GET", f"/review/{first}")
        if json.loads(data)["assignee_id"] is not None:
            break
        page.wait_for_timeout(100)
    status, _, data = seeded.api("cora", "GET", f"/review/{first}")
    assert json.loads(data)["assignee_id"] is not None

    # skip asks for a note, which is stored with the item and shown on it
    page.once("dialog", lambda d: d.accept("only sky and scanner noise here"))
    page.keyboard.press("s")
    page.wait_for_function(f"!document.querySelector(\"li.item[data-item='{first}']\")")
    status, _, data = seeded.api("cora", "GET", f"/review/{first}")
    item = json.loads(data)
    assert item["resolution"] == "skipped" and item["note"] == "only sky and scanner noise here"
    assert page.inner_text("#review-count").startswith(f"{total - 1} items")
    # cancelling the note's prompt skips nothing
    second = page.eval_on_selector("li.item.selected", "e => Number(e.dataset.item)")
    page.once("dialog", lambda d: d.dismiss())
    page.keyboard.press("s")
    page.wait_for_timeout(300)
    status, _, data = seeded.api("cora", "GET", f"/review/{second}")
    assert json.loads(data)["status"] == "open"
    ctx.close()
