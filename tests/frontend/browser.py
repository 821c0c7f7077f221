"""One headless Chromium for the whole test session, shared by tests/frontend and tests/e2e.

Playwright's sync API cannot run two instances in one thread, so the session fixtures of both
folders take this shared browser (reference-counted, closed when the last one lets go).
"""

from __future__ import annotations

from typing import Any

from experiments.bench.frontend_bench import launch_chromium

_state: dict[str, Any] = {"users": 0, "playwright": None, "manager": None, "browser": None}


def acquire() -> Any:
    """The shared browser, started on first use."""
    if _state["browser"] is None:
        from playwright.sync_api import sync_playwright

        manager = sync_playwright()
        _state["manager"] = manager
        _state["playwright"] = manager.start()
        _state["browser"] = launch_chromium(_state["playwright"])
    _state["users"] += 1
    return _state["browser"]


def release() -> None:
    _state["users"] -= 1
    if _state["users"] == 0 and _state["browser"] is not None:
        _state["browser"].close()
        _state["playwright"].stop()
        _state.update(playwright=None, manager=None, browser=None)
