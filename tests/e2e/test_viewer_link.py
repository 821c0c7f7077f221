"""2D <-> 3D linking in a real browser: a pixel focus posted by the 3D viewer (through the server's
focus channel) centres the annotate canvas on it; "Show in 3D" posts what is on screen."""

from __future__ import annotations

import json
from typing import Any

import pytest

from .conftest import Seeded, login
from .test_annotate import VIEW, open_scan

pytestmark = pytest.mark.e2e

CENTRED = """([r, c]) => {
  const [x, y] = window.__annotate.toClient(r, c);
  const b = document.getElementById("screen").getBoundingClientRect();
  return Math.abs(x - (b.left + b.width / 2)) < 2 && Math.abs(y - (b.top + b.height / 2)) < 2;
}"""


def post_focus(seeded: Seeded, body: dict[str, Any]) -> dict[str, Any]:
    status, _, data = seeded.api(
        "bob",
        "POST",
        f"/scans/{seeded.scan['id']}/focus",
        json.dumps(body).encode(),
        {"Content-Type": "application/json"},
    )
    assert status == 201, data
    return dict(json.loads(data))


def test_viewer_pick_centres_the_canvas_and_show_in_3d_posts_a_region(
    seeded: Seeded, browser: Any
) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    post_focus(seeded, {"kind": "pixel", "row": 5, "col": 5, "source": "viewer"})  # before: skipped
    open_scan(page, seeded)
    page.wait_for_selector("#show-3d[data-link=listening]", timeout=15_000)
    page.keyboard.press("=")  # zoom in first, so that centring has something to move
    page.keyboard.press("=")
    assert not page.evaluate(CENTRED, [5, 5])  # the old pick did not move the view
    for row, col in ((100, 300), (30, 10)):
        assert not page.evaluate(CENTRED, [row, col])
        post_focus(seeded, {"kind": "pixel", "row": row, "col": col, "source": "viewer"})
        page.wait_for_function(CENTRED, arg=[row, col], timeout=15_000)
    # canvas -> viewer: what is on screen becomes the scan's region focus
    page.click("#show-3d")
    page.wait_for_selector("#toast:has-text('Region sent to the 3D viewer')", timeout=10_000)
    status, _, data = seeded.api("bob", "GET", f"/scans/{seeded.scan['id']}/focus?kind=region")
    assert status == 200, data
    region = json.loads(data)
    r0, c0, r1, c1 = region["bbox"]
    assert region["source"] == "canvas" and region["user"] == "ana"
    assert r0 <= 30 < r1 and (c0 <= 10 < c1 if c0 < c1 else (c0 <= 10 or c1 > 10))
    ctx.close()
