"""The annotate view in a real browser against the real server: paint, undo, redo, save, reload;
disjoint saves merged by the server and the 409 conflict flow between two browser contexts; the
draft surviving a server crash."""

from __future__ import annotations

import json
from typing import Any

import pytest

from .conftest import LiveServer, Seeded, login, screenshot

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}


def open_scan(page: Any, seeded: Seeded) -> None:
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_selector("#view[data-view=annotate]", timeout=30_000)
    page.wait_for_function("window.__annotate !== undefined")


def stroke(page: Any, row: int, col0: int, col1: int) -> None:
    """Drag the brush along a grid row from col0 to col1."""
    x0, y0 = page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", [row, col0])
    x1, y1 = page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", [row, col1])
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=12)
    page.mouse.up()


def label_at(page: Any, row: int, col: int) -> int:
    return int(page.evaluate("([r, c]) => window.__annotate.labelAt(r, c)", [row, col]))


def wait_saved(page: Any, timeout: float = 20_000) -> None:
    page.wait_for_selector("#save-state[data-state=saved]", timeout=timeout)


def test_login_and_projects_views(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    page.goto(f"{seeded.server.url}/")
    page.wait_for_selector("#login-submit")  # not logged in: the app sends us to the login form
    screenshot(page, "login.png")
    page.fill("#login-user", "ana")
    page.fill("#login-password", "wrong password")
    page.click("#login-submit")
    page.wait_for_selector("#login-error:not(:empty)")
    page.fill("#login-password", "correct horse battery")
    page.click("#login-submit")
    page.wait_for_selector(f"[data-scan-row='{seeded.scan['id']}'] canvas.thumb")
    row = page.inner_text(f"[data-scan-row='{seeded.scan['id']}']")
    assert "plot-01" in row and "ready" in row and "%" in row
    screenshot(page, "projects.png")
    ctx.close()


def test_paint_undo_redo_save_reload(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    open_scan(page, seeded)
    assert page.evaluate("window.__firstRenderMs") < 10_000
    before = label_at(page, 100, 175)
    assert before != 4
    page.keyboard.press("4")  # Roots
    stroke(page, 100, 150, 200)
    assert label_at(page, 100, 175) == 4
    page.keyboard.press("Control+z")
    assert label_at(page, 100, 175) == before
    page.keyboard.press("Control+Shift+z")
    assert label_at(page, 100, 175) == 4
    assert page.get_attribute("[data-class='4']", "aria-checked") == "true"  # tool state kept
    page.keyboard.press("Control+s")
    wait_saved(page)
    mask, version = seeded.mask()
    assert version == page.evaluate("window.__annotate.version()")
    assert (mask[100, 155:196] == 4).all()
    assert mask[80, 175] != 4  # the brush (radius 4) did not reach 20 rows up
    _, _, data = seeded.api("ana", "GET", f"/scans/{seeded.scan['id']}")
    assert json.loads(data)["verified_pct"] > 0  # painted pixels count as verified
    page.keyboard.press("m")  # mutual information overlay on, for the picture
    x, y = page.evaluate("window.__annotate.toClient(70, 115)")
    page.mouse.move(x, y)
    screenshot(page, "annotate.png")
    readout = page.inner_text("#readout")
    assert "MI" in readout and "points" in readout and "pseudo-label" in readout
    page.keyboard.press("?")
    assert page.is_visible("#help") and "Brush" in page.inner_text("#help-body")
    page.keyboard.press("Escape")
    assert not page.is_visible("#help")
    page.reload()
    page.wait_for_function("window.__annotate !== undefined")
    assert label_at(page, 100, 175) == 4
    assert page.get_attribute("#save-state", "data-state") in ("clean", "saved")
    ctx.close()


def test_disjoint_saves_are_merged_by_the_server(seeded: Seeded, browser: Any) -> None:
    """Two people paint apart on one scan: the second save is a compact PATCH on a stale base,
    merged by the server (no conflict panel), and its canvas then shows the first one's work."""
    mine_ctx = browser.new_context(viewport=VIEW)
    theirs_ctx = browser.new_context(viewport=VIEW)
    mine = login(mine_ctx, seeded.server, "ana")
    open_scan(mine, seeded)
    mine.keyboard.press("5")
    stroke(mine, 60, 40, 80)

    theirs = login(theirs_ctx, seeded.server, "bob")
    open_scan(theirs, seeded)
    theirs.keyboard.press("4")
    stroke(theirs, 70, 250, 300)
    theirs.keyboard.press("Control+s")
    wait_saved(theirs)
    _, their_version = seeded.mask()
    assert label_at(mine, 70, 275) != 4  # not on my canvas yet

    methods: list[str] = []
    labels_url = f"/scans/{seeded.scan['id']}/labels"
    mine.on("request", lambda r: methods.append(r.method) if r.url.endswith(labels_url) else None)
    mine.keyboard.press("Control+s")
    wait_saved(mine)
    assert "PATCH" in methods and "PUT" not in methods  # only the stroke's box went up
    assert mine.is_hidden("#conflict-panel")
    mask, version = seeded.mask()
    assert version == their_version + 1
    assert (mask[60, 45:76] == 5).all() and (mask[70, 255:296] == 4).all()
    assert label_at(mine, 70, 275) == 4  # the merged head is what I see now
    assert mine.evaluate("window.__annotate.version()") == version
    mine_ctx.close()
    theirs_ctx.close()


def test_conflict_shows_changes_and_merges(seeded: Seeded, browser: Any) -> None:
    mine_ctx = browser.new_context(viewport=VIEW)
    theirs_ctx = browser.new_context(viewport=VIEW)
    mine = login(mine_ctx, seeded.server, "ana")
    open_scan(mine, seeded)
    mine.keyboard.press("5")
    stroke(mine, 110, 40, 80)

    theirs = login(theirs_ctx, seeded.server, "bob")
    open_scan(theirs, seeded)
    theirs.keyboard.press("4")
    stroke(theirs, 112, 50, 120)  # over my stroke, another class: a real conflict
    theirs.keyboard.press("Control+s")
    wait_saved(theirs)
    _, their_version = seeded.mask()

    mine.keyboard.press("Control+s")
    mine.wait_for_selector("#conflict-panel:not([hidden])")
    assert mine.get_attribute("#save-state", "data-state") == "conflict"
    assert int(mine.inner_text("#conflict-theirs").replace(",", "")) > 100
    assert int(mine.inner_text("#conflict-mine").replace(",", "")) > 100
    assert mine.is_checked("#layer-diff")  # the diff overlay is shown
    _, still = seeded.mask()
    assert still == their_version  # nothing was overwritten
    mine.click("#conflict-merge")
    wait_saved(mine)
    mask, version = seeded.mask()
    assert version == their_version + 1
    assert (mask[110, 45:76] == 5).all() and (mask[112, 85:116] == 4).all()
    mine_ctx.close()
    theirs_ctx.close()


def test_draft_survives_a_server_crash(
    seeded: Seeded, browser: Any, live_server: LiveServer
) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    open_scan(page, seeded)
    key = f"ana/{seeded.scan['id']}"
    try:
        live_server.kill()
        page.keyboard.press("5")
        stroke(page, 90, 300, 340)
        page.keyboard.press("Control+s")
        page.wait_for_selector("#save-state[data-state=offline]")
        has_draft = "k => import('/js/drafts.js').then(m => m.loadDraft(k)).then(d => !!d)"
        assert page.evaluate(has_draft, key)
        page.close()  # the tab is closed while the server is down
    finally:
        live_server.start()
    page = ctx.new_page()
    open_scan(page, seeded)
    page.wait_for_selector("#draft-panel:not([hidden])")
    assert label_at(page, 90, 320) != 5  # the server's mask until the draft is taken back
    page.click("#draft-restore")
    assert label_at(page, 90, 320) == 5
    page.keyboard.press("Control+s")
    wait_saved(page)
    mask, _ = seeded.mask()
    assert (mask[90, 305:336] == 5).all()
    assert not page.evaluate(has_draft, key)

    # down again mid-edit, with the tab open: the save is retried until the server is back
    try:
        live_server.kill()
        page.keyboard.press("4")
        stroke(page, 95, 300, 340)
        page.keyboard.press("Control+s")
        page.wait_for_selector("#save-state[data-state=offline]")
    finally:
        live_server.start()
    wait_saved(page, timeout=40_000)
    mask, _ = seeded.mask()
    assert (mask[95, 305:336] == 4).all()
    ctx.close()


def test_fill_lasso_picker_and_accept_tools(seeded: Seeded, browser: Any) -> None:
    """The other tools on the client (nothing saved): each changes what it should."""
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    open_scan(page, seeded)

    def click(row: float, col: float) -> None:
        x, y = page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", [row, col])
        page.mouse.click(x, y)

    # flood fill by the pseudo-label region: the wrong Canopy block of the prediction
    page.keyboard.press("f")
    page.select_option("#fill-mode", "pseudo")
    page.keyboard.press("5")
    page.keyboard.press("f")
    click(70, 115)
    assert label_at(page, 61, 101) == 5 and label_at(page, 79, 129) == 5
    assert label_at(page, 85, 115) != 5  # outside the block
    page.keyboard.press("Control+z")
    assert label_at(page, 70, 115) != 5

    # lasso: drag a closed outline, filled on release
    page.keyboard.press("2")
    page.keyboard.press("o")
    pts = [(100, 20), (100, 60), (125, 60), (125, 20), (100, 20)]
    xy = [page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", list(p)) for p in pts]
    page.mouse.move(*xy[0])
    page.mouse.down()
    for p in xy[1:]:
        page.mouse.move(*p, steps=6)
    page.mouse.up()
    assert label_at(page, 112, 40) == 2

    # eyedropper (Alt+click) picks the class under the cursor
    page.keyboard.press("1")
    page.keyboard.down("Alt")
    click(112, 40)
    page.keyboard.up("Alt")
    assert page.get_attribute("[data-class='2']", "aria-checked") == "true"

    # accept the pseudo-label in a dragged box
    page.keyboard.press("a")
    a = page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", [62, 102])
    b = page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", [66, 110])
    page.mouse.move(*a)
    page.mouse.down()
    page.mouse.move(*b, steps=5)
    page.mouse.up()
    assert label_at(page, 64, 105) == 3  # the pseudo-label (Canopy) there
    assert page.get_attribute("#save-state", "data-state") == "dirty"
    ctx.close()
