"""The label history in the annotate view: versions with author, tool and pixels changed, one
shown as an overlay of where it differs, and a revert to it."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from .conftest import Seeded, login
from .test_annotate import VIEW, label_at, open_scan, stroke, wait_saved

pytestmark = pytest.mark.e2e


def test_history_lists_shows_and_reverts(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    open_scan(page, seeded)
    page.keyboard.press("5")
    stroke(page, 90, 20, 60)
    page.keyboard.press("Control+s")
    wait_saved(page)
    kept, first = seeded.mask()
    before = label_at(page, 97, 40)
    page.keyboard.press("4")
    stroke(page, 97, 20, 60)
    page.keyboard.press("Control+s")
    wait_saved(page)
    _, second = seeded.mask()
    assert second == first + 1 and label_at(page, 97, 40) == 4

    page.click("#history-panel summary")
    page.wait_for_selector(f"#history-list li[data-version='{second}']")
    text = page.inner_text(f"#history-list li[data-version='{second}']")
    assert "ana" in text and "brush" in text and " px" in text, text
    newest = page.locator(f"#history-list li[data-version='{second}'] button[data-revert]")
    assert newest.count() == 0  # the current version has nothing to revert to

    page.click(f"button[data-show='{first}']")  # where v(first) differs from the canvas
    page.wait_for_function("document.querySelector('#layer-diff').checked")
    page.click(f"button[data-show='{first}']")
    page.wait_for_function("!document.querySelector('#layer-diff').checked")

    page.click(f"button[data-revert='{first}']")
    page.wait_for_selector(f"#history-list li[data-version='{second + 1}']")
    mask, version = seeded.mask()
    assert version == second + 1 and np.array_equal(mask, kept)
    assert label_at(page, 97, 40) == before and label_at(page, 90, 40) == 5
    assert page.evaluate("window.__annotate.version()") == version
    ctx.close()
