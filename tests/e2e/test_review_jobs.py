"""The review queue (keyboard accept, correct opens the region) and the jobs view (a retrain
started from the UI, its progress followed live over Server-Sent Events)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from .conftest import LiveServer, Seeded, login, screenshot

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}


def test_review_queue_accept_by_keyboard(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
    page.wait_for_selector("#view[data-view=review] li.item")
    first = seeded.review_ids[0]  # the highest score comes first
    items = page.eval_on_selector_all("li.item", "els => els.map(e => Number(e.dataset.item))")
    assert items[0] == first and len(items) == 3
    page.wait_for_function(
        "document.querySelector('li.item .meta').innerText.includes('pseudo-label: Canopy')"
    )
    screenshot(page, "review.png")
    _, before = seeded.mask()
    page.keyboard.press("a")
    page.wait_for_function(f"!document.querySelector(\"li.item[data-item='{first}']\")")
    status, _, data = seeded.api("ana", "GET", f"/review/{first}")
    item = json.loads(data)
    assert status == 200 and item["status"] == "resolved" and item["resolution"] == "accepted"
    mask, version = seeded.mask()
    assert version == before + 1 == item["label_version"]
    assert (mask[60:80, 100:130] == 3).all()  # the pseudo-label of the region

    # J / K move through the list, C opens the selected item in the annotate view, on its region
    page.keyboard.press("j")
    assert (
        page.eval_on_selector("li.item.selected", "e => Number(e.dataset.item)")
        == (seeded.review_ids[2])
    )
    page.keyboard.press("k")
    second = page.eval_on_selector("li.item.selected", "e => Number(e.dataset.item)")
    assert second == seeded.review_ids[1]  # the region across the 0/360° seam
    page.keyboard.press("c")
    page.wait_for_selector("#view[data-view=annotate]")
    page.wait_for_selector("#review-done")
    assert f"review={second}" in page.url
    page.wait_for_function("window.__annotate !== undefined")
    x0, y0 = page.evaluate("window.__annotate.toClient(30, 355)")
    x1, y1 = page.evaluate("window.__annotate.toClient(30, 365)")
    page.keyboard.press("4")
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=6)
    page.mouse.up()
    page.click("#review-done")  # saves, then resolves the item as corrected with that version
    page.wait_for_selector("#view[data-view=review]")
    status, _, data = seeded.api("ana", "GET", f"/review/{second}")
    item = json.loads(data)
    mask, version = seeded.mask()
    assert item["resolution"] == "corrected" and item["label_version"] == version
    assert mask[30, 358] == 4 and mask[30, 2] == 4  # the stroke crossed the 0/360° seam
    ctx.close()


def test_jobs_start_a_retrain_and_follow_it_live(
    seeded: Seeded, browser: Any, live_server: LiveServer
) -> None:
    from server.db import JobStatus
    from server.db.session import Database
    from workers import job_rows

    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "cora")
    page.goto(f"{seeded.server.url}/#/jobs/{seeded.project['id']}")
    page.wait_for_selector("#models-body tr[data-model]")
    page.fill("#train-epochs", "20")
    page.click("#start-train")
    page.wait_for_selector("#jobs-body tr[data-status=queued]")
    job_id = int(page.get_attribute("#jobs-body tr[data-status=queued]", "data-job"))
    status, _, data = seeded.api("cora", "GET", f"/jobs/{job_id}")
    job = json.loads(data)
    assert job["type"] == "train" and job["payload"]["epochs"] == 20

    db = Database.from_settings(live_server.settings())
    try:
        with db.session_factory() as session:  # a worker picks the job up and reports progress
            assert job_rows.start_job(session, job_id=job_id, worker="e2e")
            job_rows.report_progress(session, job_id=job_id, fraction=0.4, message="epoch 8/20")
        row = f"#jobs-body tr[data-job='{job_id}']"
        page.wait_for_selector(f"{row}[data-status=running] [aria-valuenow='40.0']", timeout=15_000)
        assert "epoch 8/20" in page.inner_text(row)
        screenshot(page, "jobs.png")
        with db.session_factory() as session:
            job_rows.finish_job(session, job_id=job_id, status=JobStatus.succeeded, message="done")
        page.wait_for_selector(f"{row}[data-status=succeeded]", timeout=15_000)
    finally:
        db.dispose()
    ctx.close()


def test_help_lists_the_shortcuts_of_every_tool(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_function("window.__annotate !== undefined")
    for tool in page.eval_on_selector_all("button.tool", "els => els.map(e => e.title)"):
        assert "(" in tool  # the tooltip names the key
    page.keyboard.press("?")
    text = page.inner_text("#help-body")
    for label in (
        "Brush",
        "Eraser",
        "Flood fill",
        "Polygon",
        "Lasso",
        "Undo",
        "Redo",
        "Save",
        "Zoom in",
        "Fit",
    ):
        assert label in text, label
    page.keyboard.press("?")
    page.keyboard.press("f")
    assert page.get_attribute("button[data-tool=fill]", "aria-pressed") == "true"
    assert np.isfinite(page.evaluate("window.__firstRenderMs"))
    ctx.close()


def test_review_view_names_the_projects_review_map(seeded: Seeded, browser: Any) -> None:
    path = f"/projects/{seeded.project['id']}"
    ctype = {"Content-Type": "application/json"}

    def set_map(name: str) -> None:
        status, _, data = seeded.api(
            "cora", "PATCH", path, json.dumps({"review_map": name}).encode(), ctype
        )
        assert status == 200 and json.loads(data)["review_map"] == name, data

    set_map("entropy")
    try:
        ctx = browser.new_context(viewport=VIEW)
        page = login(ctx, seeded.server, "ana")
        page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
        page.wait_for_selector("#view[data-view=review] li.item figcaption")
        assert "predictive entropy" in page.inner_text("#review-map")
        captions = page.eval_on_selector_all(
            "li.item:first-child figcaption", "els => els.map(e => e.innerText)"
        )
        assert captions == ["base", "pseudo-label", "entropy"]
        ctx.close()
    finally:
        set_map("mutual_info")  # the shared seeded project's default again
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
    page.wait_for_selector("#view[data-view=review] li.item figcaption")
    assert "mutual information" in page.inner_text("#review-map")
    ctx.close()


def test_a_curator_chooses_the_review_map_in_the_review_view(seeded: Seeded, browser: Any) -> None:
    path = f"/projects/{seeded.project['id']}"
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "cora")
    page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
    page.wait_for_selector("#review-map-select")
    assert page.input_value("#review-map-select") == "mutual_info"
    try:
        page.select_option("#review-map-select", "entropy")
        page.wait_for_function(
            "document.getElementById('toast').textContent.includes('predictive entropy')"
        )
        status, _, data = seeded.api("cora", "GET", path)
        assert status == 200 and json.loads(data)["review_map"] == "entropy"
    finally:
        body = json.dumps({"review_map": "mutual_info"}).encode()
        seeded.api("cora", "PATCH", path, body, {"Content-Type": "application/json"})
    ctx.close()
    ctx = browser.new_context(viewport=VIEW)  # annotators read it, they cannot change it
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/review/{seeded.project['id']}")
    page.wait_for_selector("#review-map")
    assert page.locator("#review-map-select").count() == 0
    ctx.close()
