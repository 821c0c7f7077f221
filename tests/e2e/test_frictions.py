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
