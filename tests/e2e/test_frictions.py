"""Small frictions of the browser app: no top bar (with "Log out") on the login page; the chosen
class survives a reload of the annotate view."""

from __future__ import annotations

from typing import Any

import pytest

from .conftest import Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}


def test_the_login_page_has_no_top_bar(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    page.goto(f"{seeded.server.url}/#/login")
    page.wait_for_selector("#login-submit")
    assert page.is_hidden("#topbar") and page.is_hidden("#logout")
    page = login(ctx, seeded.server, "ana")
    assert page.is_visible("#topbar") and page.is_visible("#logout")
    ctx.close()


def test_the_chosen_class_survives_a_reload(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_function("window.__annotate !== undefined")
    checked = "[data-class][aria-checked=true]"
    first = page.get_attribute(checked, "data-class")
    page.keyboard.press("3")
    third = page.get_attribute(checked, "data-class")
    assert third != first
    page.reload()
    page.wait_for_function("window.__annotate !== undefined")
    assert page.get_attribute(checked, "data-class") == third
    ctx.close()


COMMONEST = """(v) => { const a = window.__annotate; const n = new Map(); let at = null;
  for (let r = 0; r < 135; r++) for (let c = 0; c < 360; c++) {
    const k = a.labelAt(r, c); n.set(k, (n.get(k) || 0) + 1);
    if (v !== null && k === v && !at && r > 40) at = [r, c];
  }
  if (v === null) v = [...n.entries()].filter(([k]) => k !== 255).sort((x, y) => y[1] - x[1])[0][0];
  return [v, n.get(v) || 0, at]; }"""


def test_a_class_fill_is_bounded_by_features_and_asks_before_a_big_change(
    seeded: Seeded, browser: Any
) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_function("window.__annotate !== undefined")
    v, _, _ = page.evaluate(COMMONEST, None)
    v, n0, at = page.evaluate(COMMONEST, v)  # the commonest class: one region of the scan
    assert n0 > 20000 and at is not None  # a fill by class alone could take them all
    page.keyboard.press("1")
    if page.get_attribute("[data-class][aria-checked=true]", "data-class") == str(v):
        page.keyboard.press("2")
    page.keyboard.press("f")
    page.select_option("#fill-mode", "class")
    page.wait_for_timeout(500)  # the base map's pixels, which bound the fill
    asked: list[str] = []

    def dismiss(d: Any) -> None:
        asked.append(d.message)
        d.dismiss()

    page.on("dialog", dismiss)
    x, y = page.evaluate("([r, c]) => window.__annotate.toClient(r, c)", at)
    page.mouse.click(x, y)
    _, n1, _ = page.evaluate(COMMONEST, v)
    if asked:  # a big region: asked first, and refused here, so nothing changed
        assert "pixels" in asked[0] and n1 == n0
    else:  # the connected region of similar features only
        assert 0 < n0 - n1 <= 20000
    ctx.close()


def test_classes_hide_one_by_one_and_the_pseudo_label_is_hatched(
    seeded: Seeded, browser: Any
) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_function("window.__annotate !== undefined")
    alpha = "([o, r, c]) => window.__annotate.overlayAlpha(o, r, c)"
    r, c = 110, 200
    k = page.evaluate("([r, c]) => window.__annotate.labelAt(r, c)", [r, c])
    assert k != 255 and page.evaluate(alpha, ["labels", r, c]) > 0
    page.click(f"[data-hide-class='{k}']")
    assert page.get_attribute(f"[data-hide-class='{k}']", "aria-pressed") == "true"
    assert page.evaluate(alpha, ["labels", r, c]) == 0  # hidden on the canvas, still in the mask
    assert page.evaluate("([r, c]) => window.__annotate.labelAt(r, c)", [r, c]) == k
    page.click(f"[data-hide-class='{k}']")
    assert page.evaluate(alpha, ["labels", r, c]) > 0
    # the pseudo-label (a Canopy block at rows 56–84, columns 96–134) is drawn in stripes
    on, off = page.evaluate(alpha, ["pseudo", 64, 100]), page.evaluate(alpha, ["pseudo", 64, 102])
    assert on > 0 and off == 0
    ctx.close()
