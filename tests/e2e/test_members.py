"""Project members in the browser: the project's curator adds a user in the members panel, who
then logs in and sees the project; a user who is no member sees none (and the project's page
answers as if it did not exist); an annotator member sees the list without the controls."""

from __future__ import annotations

from typing import Any

import pytest

from .conftest import Seeded, login, screenshot

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 900}


def _project_page(page: Any, seeded: Seeded) -> None:
    page.goto(f"{seeded.server.url}/#/projects/{seeded.project['id']}")
    page.wait_for_selector("#members-panel tr[data-member=cora]")


def test_a_curator_adds_a_member_who_then_sees_the_project(browser: Any, seeded: Seeded) -> None:
    name = seeded.project["name"]
    ctx = browser.new_context(viewport=VIEW)
    try:
        page = login(ctx, seeded.server, "cora")
        _project_page(page, seeded)
        assert page.locator("#members-panel").get_attribute("data-role") == "curator"
        assert page.locator("#member-add").is_visible()
        assert page.locator("#members-panel tr[data-member=dan]").count() == 0
        page.fill("#member-user", "dan")
        page.select_option("#member-role", "annotator")
        page.click("#member-add-submit")
        row = page.locator("#members-panel tr[data-member=dan]")
        row.wait_for()
        assert row.locator("select.member-role").input_value() == "annotator"
        # an unknown user name: a toast with the server's one line, the list unchanged
        page.fill("#member-user", "nobody")
        page.click("#member-add-submit")
        page.wait_for_selector("#toast.show.error")
        assert "nobody" in page.locator("#toast").inner_text()
        # the last curator cannot be demoted: 409 as a toast, cora stays curator
        page.locator("#members-panel tr[data-member=cora] select.member-role").select_option(
            "annotator"
        )
        page.wait_for_function(
            "document.querySelector('#toast').textContent.includes('last curator')"
        )
        page.wait_for_function(  # the list reloads as the server has it
            "document.querySelector('#members-panel tr[data-member=cora] select').value"
            " === 'curator'"
        )
        screenshot(page, "members_panel.png")
    finally:
        ctx.close()

    ctx = browser.new_context(viewport=VIEW)
    try:
        page = login(ctx, seeded.server, "dan")
        page.wait_for_selector(f".project-list a[data-project='{seeded.project['id']}']")
        assert name in page.locator(".project-list").inner_text()
        _project_page(page, seeded)
        # a member who is an annotator there reads the list but gets no controls
        assert page.locator("#members-panel").get_attribute("data-role") == "annotator"
        assert not page.locator("#member-add").is_visible()
        assert page.locator("#members-panel button.member-remove").count() == 0
    finally:
        ctx.close()

    status, _, data = seeded.api("cora", "DELETE", f"/projects/{seeded.project['id']}/members/dan")
    assert status == 204, data


def test_a_non_member_sees_no_project(browser: Any, seeded: Seeded) -> None:
    ctx = browser.new_context(viewport=VIEW)
    try:
        page = login(ctx, seeded.server, "eve")
        page.wait_for_selector(".projects-page aside p.muted")
        assert page.locator(".project-list li").count() == 0
        assert seeded.project["name"] not in page.locator("#view").inner_text()
        page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
        page.wait_for_selector("#view[data-view=review]")
        assert "No project" in page.locator("#view").inner_text()
        page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
        page.wait_for_selector("#view[data-view=error]")
        assert "does not exist" in page.locator("#view").inner_text()
    finally:
        ctx.close()
    status, _, _ = seeded.api("eve", "GET", f"/projects/{seeded.project['id']}")
    assert status == 404
