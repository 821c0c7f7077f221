"""The pixel-list save body (``PATCH …/labels/pixels``): exactly the listed pixels change, a stale
base is merged or refused like the other saves, the verified flag, and every bad list is a 422
that says what is wrong; on SQLite and PostgreSQL."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.schemas.labels import MAX_PIXELS
from server.services.label_merge import apply_pixels, check_unique, pixel_index

from .conftest import Account, ingested, new_project, upload
from .label_reads import current, verified_now


@pytest.fixture(scope="module")
def scan_id(client: TestClient, curator: Account, synthetic_ply: Path) -> int:
    """An ingested scan of its own (135 x 360 grid): the tests here follow its versions."""
    return int(ingested(client, curator, synthetic_ply)["id"])  # type: ignore[arg-type]


def pixels(
    client: TestClient, who: Account, sid: int, base: int | None, **body: Any
) -> httpx.Response:
    headers = dict(who.headers)
    if base is not None:
        headers["If-Match"] = str(base)
    return client.patch(f"/api/v1/scans/{sid}/labels/pixels", json=body, headers=headers)


def other_class(value: int) -> int:
    """A class id that differs from ``value`` (1 unless that is it)."""
    return 1 if value != 1 else 2


def test_pixel_index_apply_and_duplicates() -> None:
    at = pixel_index((4, 10), np.array([0, 3, 3]), np.array([9, 0, 0]))
    assert at.tolist() == [9, 30, 30]
    out = apply_pixels(np.zeros((4, 10), np.uint8), at, np.array([5, 6, 6], np.uint8))
    assert out[0, 9] == 5 and out[3, 0] == 6 and np.count_nonzero(out) == 2
    check_unique(at, np.array([5, 6, 6], np.uint8), (4, 10), "classes")  # same class twice: fine
    with pytest.raises(Exception, match=r"row 0, column 9\) is listed twice .*\(5 at 1, 7 at 3\)"):
        check_unique(np.array([30, 9, 5, 9]), np.array([1, 5, 2, 7], np.uint8), (4, 10), "classes")


def test_a_pixel_list_changes_exactly_those_pixels_and_records_the_edit(
    client: TestClient, annotator: Account, scan_id: int
) -> None:
    mask, base = current(client, annotator, scan_id)
    rows, cols = [3, 3, 50, 134, 50], [0, 359, 77, 200, 77]  # (50, 77) twice, same class
    classes = [other_class(int(mask[r, c])) for r, c in zip(rows, cols, strict=True)]
    same = (10, 10)  # a pixel listed with its base class: no change
    r = pixels(
        client,
        annotator,
        scan_id,
        base,
        rows=[*rows, same[0]],
        cols=[*cols, same[1]],
        classes=[*classes, int(mask[same])],
        tool="lasso",
        active_seconds=1.5,
        message="four pixels",
    )
    assert r.status_code == 200, r.text
    row = r.json()
    assert row["version"] == base + 1 and row["merged"] is False and row["based_on"] == base
    assert r.headers["x-label-version"] == str(base + 1)
    assert r.headers["etag"].startswith(f'"v{base + 1}-')
    after, head = current(client, annotator, scan_id)
    assert head == base + 1
    expected = mask.copy()
    expected[rows, cols] = classes
    assert np.array_equal(after, expected) and np.count_nonzero(after != mask) == 4
    history = client.get(
        f"/api/v1/scans/{scan_id}/labels/versions?limit=1", headers=annotator.headers
    ).json()
    assert (history[0]["tool"], history[0]["pixels_changed"], history[0]["message"]) == (
        "lasso",
        4,
        "four pixels",
    )
    # one class for all, 255 erases
    r = pixels(client, annotator, scan_id, head, rows=rows[:2], cols=cols[:2], class_id=255)
    assert r.status_code == 200, r.text
    erased, _ = current(client, annotator, scan_id)
    assert (erased[rows[:2], cols[:2]] == 255).all()
    assert np.count_nonzero(erased != after) == 2


def test_a_stale_base_is_merged_or_refused(
    client: TestClient, annotator: Account, curator: Account, scan_id: int
) -> None:
    mask, base = current(client, annotator, scan_id)
    theirs = {"rows": [20, 21], "cols": [30, 30], "class_id": other_class(int(mask[20, 30]))}
    r = pixels(client, curator, scan_id, base, **theirs)
    assert r.status_code == 200, r.text
    head = r.json()["version"]
    # disjoint pixels on the old base: merged onto the head, both edits kept
    mine = {"rows": [60, 61], "cols": [90, 91], "classes": [3, 4]}
    r = pixels(client, annotator, scan_id, base, **mine)
    assert r.status_code == 200, r.text
    row = r.json()
    assert row["merged"] is True and row["based_on"] == base and row["parent_version"] == head
    now, merged_head = current(client, annotator, scan_id)
    assert merged_head == head + 1
    assert (now[[20, 21], [30, 30]] == theirs["class_id"]).all()
    assert now[60, 90] == 3 and now[61, 91] == 4
    assert np.count_nonzero(now != mask) == 4 - int(mask[60, 90] == 3) - int(mask[61, 91] == 4)
    # the same pixel they changed, to another class: 409 naming it; nothing stored
    clash = 3 if theirs["class_id"] != 3 else 4
    r = pixels(client, annotator, scan_id, base, rows=[21], cols=[30], class_id=clash)
    assert r.status_code == 409, r.text
    body = r.json()
    assert body["code"] == "merge_conflict" and body["conflict_pixels"] == 1
    assert body["conflict_region"] == {"row0": 21, "col0": 30, "row1": 22, "col1": 31}
    assert body["current_version"] == merged_head
    # elsewhere, but strict: 409 stale_version
    r = pixels(client, annotator, scan_id, base, rows=[100], cols=[5], class_id=2, merge=False)
    assert r.status_code == 409 and r.json()["code"] == "stale_version", r.text
    assert r.json()["current_version"] == merged_head
    assert current(client, annotator, scan_id)[1] == merged_head


def test_verified_true_false_and_null(client: TestClient, annotator: Account, scan_id: int) -> None:
    _, base = current(client, annotator, scan_id)
    before = verified_now(client, annotator, scan_id)
    rows, cols = [5, 5, 6], [40, 41, 40]
    r = pixels(client, annotator, scan_id, base, rows=rows, cols=cols, class_id=2, verified=True)
    assert r.status_code == 200, r.text
    n_marked = r.json()["verified_pixels"]
    marked = verified_now(client, annotator, scan_id)
    assert marked[rows, cols].all()
    assert np.count_nonzero(marked != before) == np.count_nonzero(~before[rows, cols])
    # null: the verified pixels stay as they are, the class changes
    r = pixels(client, annotator, scan_id, base + 1, rows=rows, cols=cols, class_id=3)
    assert r.status_code == 200, r.text
    assert np.array_equal(verified_now(client, annotator, scan_id), marked)
    assert r.json()["verified_pixels"] == n_marked
    # false: un-verified, only those listed
    r = pixels(
        client,
        annotator,
        scan_id,
        base + 2,
        rows=rows[:2],
        cols=cols[:2],
        class_id=3,
        verified=False,
    )
    assert r.status_code == 200, r.text
    cleared = verified_now(client, annotator, scan_id)
    assert not cleared[rows[:2], cols[:2]].any() and cleared[6, 40]
    assert np.count_nonzero(cleared != marked) == 2


TOO_MANY = MAX_PIXELS + 1


@pytest.mark.parametrize(
    ("body", "code", "says"),
    [
        ({"rows": [0, 135], "cols": [0, 0], "class_id": 1}, "bad_pixel", "pixel 1 has row 135"),
        ({"rows": [0, 1, 2], "cols": [0, 1, 360], "class_id": 1}, "bad_pixel", "column 360"),
        ({"rows": [0, -1], "cols": [0, 0], "class_id": 1}, "validation_error", "rows.1"),
        ({"rows": [0, 1], "cols": [0, 1], "classes": [1, 99]}, "unknown_class", "[99]"),
        ({"rows": [0], "cols": [0], "class_id": 99}, "unknown_class", "in the pixel list"),
        ({"rows": [0], "cols": [0], "class_id": 256}, "validation_error", "class_id"),
        (
            {"rows": [7, 8, 7], "cols": [9, 9, 9], "classes": [1, 1, 2]},
            "duplicate_pixel",
            "pixel (row 7, column 9) is listed twice with different classes (1 at 0, 2 at 2)",
        ),
        ({"rows": [], "cols": [], "class_id": 1}, "validation_error", "at least 1"),
        (
            {"rows": [0] * TOO_MANY, "cols": [0] * TOO_MANY, "class_id": 1},
            "validation_error",
            f"at most {MAX_PIXELS}",
        ),
        (
            {"rows": [0, 1], "cols": [0], "class_id": 1},
            "validation_error",
            "rows, cols need one entry per pixel each; got 2 rows, 1 cols",
        ),
        (
            {"rows": [0], "cols": [0], "classes": [1, 2]},
            "validation_error",
            "got 1 rows, 1 cols, 2 classes",
        ),
        ({"rows": [0], "cols": [0]}, "validation_error", "exactly one of classes"),
        (
            {"rows": [0], "cols": [0], "classes": [1], "class_id": 1},
            "validation_error",
            "exactly one of classes",
        ),
        ({"rows": ["1"], "cols": [0], "class_id": 1}, "validation_error", "rows.0"),
        ({"rows": [0], "cols": [0], "class_id": 1, "verified": 1}, "validation_error", "verified"),
    ],
)
def test_bad_pixel_lists_are_422_saying_why(
    client: TestClient,
    annotator: Account,
    scan_id: int,
    body: dict[str, Any],
    code: str,
    says: str,
) -> None:
    _, base = current(client, annotator, scan_id)
    r = pixels(client, annotator, scan_id, base, **body)
    assert r.status_code == 422, r.text
    assert r.json()["code"] == code and says in r.json()["detail"], r.json()["detail"]
    assert current(client, annotator, scan_id)[1] == base


def test_if_match_unknown_and_unready_scans(
    client: TestClient, annotator: Account, curator: Account, scan_id: int, synthetic_ply: Path
) -> None:
    body = {"rows": [0], "cols": [0], "class_id": 1}
    r = pixels(client, annotator, scan_id, None, **body)
    assert r.status_code == 428 and r.json()["code"] == "precondition_required", r.text
    r = pixels(client, annotator, 987654, 0, **body)
    assert r.status_code == 404, r.text
    _, head = current(client, annotator, scan_id)
    r = pixels(client, annotator, scan_id, head + 5, **body)  # a base past the head
    assert r.status_code == 409 and r.json()["code"] == "stale_version", r.text
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply)
    r = pixels(client, annotator, int(scan["id"]), 0, **body)  # type: ignore[arg-type]
    assert r.status_code == 409 and r.json()["code"] == "scan_not_ready", r.text
