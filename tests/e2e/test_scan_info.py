"""The scan's facts in the annotate view: the pose it was projected from, its provenance and what
fell off the grid (a warning above 1 %); a failed scan shows its reason in the scan list."""

from __future__ import annotations

import json
from typing import Any

import pytest

from .conftest import Seeded, login

pytestmark = pytest.mark.e2e
VIEW = {"width": 1400, "height": 860}


def test_scan_info_shows_pose_provenance_and_off_grid_points(seeded: Seeded, browser: Any) -> None:
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "ana")
    page.goto(f"{seeded.server.url}/#/scan/{seeded.scan['id']}")
    page.wait_for_selector("#scan-info")
    text = page.inner_text("#scan-info")
    assert "Scanner at" in text and "Pose" in text
    assert str(seeded.scan["pose_provenance"]) in text
    off = page.locator("#off-grid")
    assert off.inner_text().startswith(f"{seeded.scan['off_grid_points']:,} points off the grid")
    warn = float(seeded.scan["off_grid_fraction"]) > 0.01
    assert ("warn" in (off.get_attribute("class") or "")) is warn
    ctx.close()


def test_a_failed_scan_shows_its_reason_in_the_list(seeded: Seeded, browser: Any) -> None:
    body = json.dumps({"name": "failing-plots", "grid": {"step_v_deg": 1, "step_h_deg": 1}})
    status, _, data = seeded.api(
        "cora", "POST", "/projects", body.encode(), {"Content-Type": "application/json"}
    )
    assert status == 201, data
    project = json.loads(data)
    rows = "".join(f"{x} 0 {x % 7}\n" for x in range(1, 40)) + "1 2 3\nnot a number here\n"
    status, _, data = seeded.api(
        "cora",
        "POST",
        f"/projects/{project['id']}/scans?filename=deep.xyz",
        b"1 2 3\n" * 20000 + rows.encode(),
        {"Content-Type": "application/octet-stream"},
    )
    assert status == 201, data  # the door reads the first rows only; the ingest finds the rest
    (scan,) = json.loads(data)
    from tests.conftest import run_as_worker

    run_as_worker(seeded.server.settings(), int(scan["ingest_job_id"]))
    ctx = browser.new_context(viewport=VIEW)
    page = login(ctx, seeded.server, "cora")
    page.goto(f"{seeded.server.url}/#/projects/{project['id']}")
    page.wait_for_selector(f"[data-scan-row='{scan['id']}'] .scan-error")
    reason = page.inner_text(f"[data-scan-row='{scan['id']}'] .scan-error")
    assert reason.startswith("deep.xyz: line ") and "not a number" in reason
    ctx.close()
