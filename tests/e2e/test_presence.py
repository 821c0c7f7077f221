"""Presence in the annotate view: someone else opening and painting the same scan shows up in
the toolbar before any save, and goes when they leave."""

from __future__ import annotations

from typing import Any

import pytest

from .conftest import Seeded, login
from .test_annotate import VIEW, stroke

pytestmark = pytest.mark.e2e


def _open(page: Any, seeded: Seeded) -> None:
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}?presence=300")
    page.wait_for_function("window.__annotate !== undefined")


def test_others_on_the_scan_show_before_a_conflict(seeded: Seeded, browser: Any) -> None:
    mine_ctx = browser.new_context(viewport=VIEW)
    theirs_ctx = browser.new_context(viewport=VIEW)
    mine = login(mine_ctx, seeded.server, "ana")
    _open(mine, seeded)
    theirs = login(theirs_ctx, seeded.server, "bob")
    _open(theirs, seeded)
    mine.wait_for_selector("#presence:not([hidden]) [data-user=bob]", timeout=10_000)
    assert "painting" not in mine.inner_text("#presence")
    theirs.keyboard.press("3")
    stroke(theirs, 80, 100, 140)  # not saved: only the heartbeat tells
    mine.wait_for_selector("#presence [data-user=bob].painting", timeout=10_000)
    assert "bob (painting)" in mine.inner_text("#presence")
    theirs.goto(f"{seeded.server.url}/#/projects")  # leaves the annotate view
    theirs.wait_for_selector("#view[data-view=projects]")
    mine.wait_for_selector("#presence[hidden]", state="attached", timeout=10_000)
    mine_ctx.close()
    theirs_ctx.close()
