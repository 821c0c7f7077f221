"""The annotate view's controls and keys that the other browser tests do not drive: base-map
cycling, fill-mode cycling, the colour-blind map, brush size, tool buttons, per-class show/hide,
overlay keys and accepting the pseudo-label."""

from __future__ import annotations

from typing import Any

import pytest

from .conftest import Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}

FIRST_OF = """(v) => { const a = window.__annotate;
  for (let r = 0; r < 135; r++)
    for (let c = 0; c < 360; c++) if (a.labelAt(r, c) === v) return [r, c];
  return null; }"""


def test_annotate_controls_and_keys(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_function("window.__annotate !== undefined")

    bases = page.eval_on_selector_all("#base-layer option", "os => os.map(o => o.value)")
    assert len(bases) >= 2, bases
    assert page.input_value("#base-layer") == bases[0]
    page.keyboard.press("n")
    assert page.input_value("#base-layer") == bases[1]
    page.keyboard.press("Shift+N")
    assert page.input_value("#base-layer") == bases[0]

    modes = page.eval_on_selector_all("#fill-mode option", "os => os.map(o => o.value)")
    mode = page.input_value("#fill-mode")
    page.keyboard.press("Shift+F")
    assert page.input_value("#fill-mode") == modes[(modes.index(mode) + 1) % len(modes)]
    page.wait_for_function("document.querySelector('#toast')?.textContent.startsWith('Fill: ')")

    cb = page.is_checked("#colourblind")
    page.keyboard.press("k")
    assert page.is_checked("#colourblind") is not cb
    stored = page.evaluate("localStorage.getItem('spherelabel.colourblind')")
    assert stored == ("0" if cb else "1")

    size = float(page.input_value("#brush-size"))
    page.keyboard.press("]")
    bigger = float(page.input_value("#brush-size"))
    assert bigger > size
    page.keyboard.press("[")
    assert float(page.input_value("#brush-size")) < bigger

    page.click("button.tool[data-tool=eraser]")
    assert page.get_attribute("button.tool[data-tool=eraser]", "aria-pressed") == "true"
    assert page.get_attribute("#screen", "data-tool") == "eraser"
    page.keyboard.press("2")  # a class takes the brush back
    assert page.get_attribute("#screen", "data-tool") == "brush"

    cid = int(page.get_attribute(".palette button.class", "data-class") or "0")
    at = page.evaluate(FIRST_OF, cid)
    assert at is not None, f"no pixel of class {cid} in the seeded mask"
    alpha = f"window.__annotate.overlayAlpha('labels', {at[0]}, {at[1]})"
    assert page.evaluate(alpha) > 0
    eye = f"button.eye[data-hide-class='{cid}']"
    page.click(eye)
    assert page.get_attribute(eye, "aria-pressed") == "true"
    assert page.evaluate(alpha) == 0
    page.click(eye)
    assert page.get_attribute(eye, "aria-pressed") == "false"
    assert page.evaluate(alpha) > 0

    shown = page.is_checked("#layer-labels")
    page.keyboard.press("w")
    assert page.is_checked("#layer-labels") is not shown

    assert page.is_disabled("#undo")
    page.eval_on_selector(
        "#accept-threshold", "e => { e.value = '0'; e.dispatchEvent(new Event('input')); }"
    )
    assert page.text_content("#accept-threshold + output") == "0.00"
    page.uncheck("#accept-only-unlabelled")
    page.click("#accept-confident")
    page.wait_for_function(
        "document.querySelector('#toast')?.textContent.startsWith('Accepted the pseudo-label on')"
    )
    assert page.get_attribute("#save-state", "data-state") == "dirty"
    assert page.is_enabled("#undo")
    page.click("#undo")
    assert page.is_disabled("#undo") and page.is_enabled("#redo")
    ctx.close()
