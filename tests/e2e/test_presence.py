"""Presence in the annotate view: someone else opening and painting the same scan shows up in
the toolbar before any save, and goes when they leave. The others come over the presence event
stream; the periodic heartbeat is all but off here (every 300 s), so only the stream and the
heartbeat sent at once on the first edit can bring the painting within seconds."""

from __future__ import annotations

from typing import Any

import pytest

from .conftest import Seeded, login
from .test_annotate import VIEW, stroke

pytestmark = pytest.mark.e2e


def _open(page: Any, seeded: Seeded, every_ms: int) -> None:
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}?presence={every_ms}")
    page.wait_for_function("window.__annotate !== undefined")


def wait_alone(page: Any, seeded: Seeded, user: str) -> None:
    """Wait until ``page``'s presence chip is hidden; failing, say what it and the server show."""
    try:
        page.wait_for_selector("#presence[hidden]", state="attached", timeout=10_000)
    except Exception as e:
        _, _, body = seeded.api(user, "GET", f"/scans/{seeded.scan['id']}/presence")
        shown = page.inner_text("#presence")
        raise AssertionError(f"chip still shows {shown!r}; the server: {body.decode()}") from e


def test_others_painting_shows_within_seconds(seeded: Seeded, browser: Any) -> None:
    mine_ctx = browser.new_context(viewport=VIEW)
    theirs_ctx = browser.new_context(viewport=VIEW)
    mine = login(mine_ctx, seeded.server, "ana")
    _open(mine, seeded, 300_000)
    theirs = login(theirs_ctx, seeded.server, "bob")
    _open(theirs, seeded, 300_000)
    mine.wait_for_selector("#presence:not([hidden]) [data-user=bob]", timeout=10_000)
    assert "painting" not in mine.inner_text("#presence")
    theirs.keyboard.press("3")
    stroke(theirs, 80, 100, 140)  # not saved: only presence tells
    mine.wait_for_selector("#presence [data-user=bob].painting", timeout=5_000)
    assert "bob (painting)" in mine.inner_text("#presence")
    theirs.goto(f"{seeded.server.url}/#/projects")  # leaves the annotate view
    theirs.wait_for_selector("#view[data-view=projects]")
    wait_alone(mine, seeded, "ana")
    theirs.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    mine.wait_for_selector("#presence:not([hidden]) [data-user=bob]", timeout=10_000)
    theirs.close()  # the tab, not the view: its pagehide says it left
    wait_alone(mine, seeded, "ana")
    mine_ctx.close()
    theirs_ctx.close()


def test_without_the_stream_the_heartbeats_answer(seeded: Seeded, browser: Any) -> None:
    """A proxy that drops event streams: the heartbeats' answers still show the others."""
    mine_ctx = browser.new_context(viewport=VIEW)
    theirs_ctx = browser.new_context(viewport=VIEW)
    mine = login(mine_ctx, seeded.server, "ana")
    refused: list[str] = []

    def refuse(route: Any) -> None:
        refused.append(route.request.url)
        route.abort()

    mine.route("**/presence/events", refuse)
    _open(mine, seeded, 300)
    theirs = login(theirs_ctx, seeded.server, "bob")
    _open(theirs, seeded, 300)
    theirs.keyboard.press("3")
    stroke(theirs, 90, 100, 140)
    mine.wait_for_selector("#presence [data-user=bob].painting", timeout=10_000)
    assert refused  # it did try the stream
    theirs.goto(f"{seeded.server.url}/#/projects")
    wait_alone(mine, seeded, "ana")
    mine_ctx.close()
    theirs_ctx.close()
