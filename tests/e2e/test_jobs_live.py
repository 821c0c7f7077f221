"""The jobs view while jobs run: jobs started elsewhere (ensemble members, a follow-up predict)
appear without a reload, and a running job shows an estimate of the time left."""

from __future__ import annotations

import json
from typing import Any

import pytest

from .conftest import LiveServer, Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}


def _submit_predict(seeded: Seeded) -> int:
    body = json.dumps({"type": "predict", "payload": {"project_id": seeded.project["id"]}})
    status, _, data = seeded.api(
        "cora", "POST", "/jobs", body.encode(), {"Content-Type": "application/json"}
    )
    assert status in (200, 201, 202), data
    return int(json.loads(data)["id"])


def test_new_jobs_appear_live_with_an_eta(
    seeded: Seeded, browser: Any, live_server: LiveServer
) -> None:
    from server.db.session import Database
    from workers import job_rows

    first = _submit_predict(seeded)  # running when the page opens
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "cora")
    page.goto(f"{seeded.server.url}/#/jobs/{seeded.project['id']}")
    page.wait_for_selector(f"#jobs-body tr[data-job='{first}']")
    second = _submit_predict(seeded)  # as a worker's follow-up would: not through this page
    db = Database.from_settings(live_server.settings())
    try:
        page.wait_for_selector(f"#jobs-body tr[data-job='{second}']", timeout=15_000)
        with db.session_factory() as session:
            assert job_rows.start_job(session, job_id=first, worker="e2e")
        page.wait_for_timeout(1500)
        with db.session_factory() as session:
            job_rows.report_progress(session, job_id=first, fraction=0.5, message="half")
        row = f"#jobs-body tr[data-job='{first}']"
        page.wait_for_selector(f"{row}[data-status=running] .eta", timeout=15_000)
        assert "left" in page.inner_text(f"{row} .eta")
    finally:
        for jid in (first, second):
            seeded.api("cora", "POST", f"/jobs/{jid}/cancel")
        db.dispose()
    ctx.close()
