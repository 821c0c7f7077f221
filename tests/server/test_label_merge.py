"""Server-side three-way merge of label saves (masks and verified pixels) and the compact save
body (a patch of the changed region), on SQLite and PostgreSQL."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from server.db.session import Database
from server.services import artefacts as artefacts_service
from server.services.label_merge import MergeConflict, apply_patch, three_way
from server.storage import Storage

from .conftest import Account, ingested
from .label_reads import current, read_png


def png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array.astype(np.uint8), mode="L").save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture(scope="module")
def scan_id(client: TestClient, curator: Account, synthetic_ply: Path) -> int:
    """An ingested scan of its own (135 x 360 grid): the tests here follow its versions."""
    return int(ingested(client, curator, synthetic_ply)["id"])  # type: ignore[arg-type]


def put(
    client: TestClient,
    who: Account,
    sid: int,
    base: int,
    mask: np.ndarray,
    verified: np.ndarray | None = None,
) -> object:
    files = {"mask": ("m.png", png(mask), "image/png")}
    if verified is not None:
        files["verified"] = ("v.png", png(verified), "image/png")
    return client.put(
        f"/api/v1/scans/{sid}/labels",
        files=files,
        data={"tool": "brush", "active_seconds": "2"},
        headers={**who.headers, "If-Match": str(base)},
    )


def patch(
    client: TestClient,
    who: Account,
    sid: int,
    base: int,
    values: np.ndarray,
    row0: int,
    col0: int,
    verified: np.ndarray | None = None,
) -> object:
    files = {"patch": ("p.png", png(values), "image/png")}
    if verified is not None:
        files["verified"] = ("v.png", png(verified), "image/png")
    return client.patch(
        f"/api/v1/scans/{sid}/labels",
        files=files,
        data={"row0": str(row0), "col0": str(col0), "tool": "brush"},
        headers={**who.headers, "If-Match": str(base)},
    )


def test_three_way_keeps_both_sides_and_names_real_conflicts() -> None:
    base = np.full((6, 8), 255, np.uint8)
    ours, head = base.copy(), base.copy()
    ours[0:2, 0:2] = 1
    head[4:6, 6:8] = 2
    ours[3, 3] = head[3, 3] = 4  # the same change on both sides: no conflict
    merged, changed = three_way(base, ours, head, scan_id=1, base_version=1, head_version=2)
    assert changed.size == 5
    assert (merged[0:2, 0:2] == 1).all() and (merged[4:6, 6:8] == 2).all() and merged[3, 3] == 4
    assert np.count_nonzero(merged != 255) == 9
    ours[5, 6:8] = 3  # both changed these two pixels, to different classes
    with pytest.raises(MergeConflict) as err:
        three_way(base, ours, head, scan_id=1, base_version=1, head_version=2)
    body = err.value.body()
    assert body["code"] == "merge_conflict" and body["conflict_pixels"] == 2
    assert body["conflict_region"] == {"row0": 5, "col0": 6, "row1": 6, "col1": 8}
    assert body["current_version"] == 2 and body["base_version"] == 1


def test_apply_patch_wraps_the_azimuth() -> None:
    base = np.zeros((4, 10), np.uint8)
    out = apply_patch(base, np.full((2, 4), 7, np.uint8), 1, 8)
    assert (out[1:3, [8, 9, 0, 1]] == 7).all() and np.count_nonzero(out) == 8
    assert np.count_nonzero(base) == 0  # a copy


def test_a_real_conflict_is_409_with_count_and_region_and_writes_nothing(
    client: TestClient, annotator: Account, curator: Account, scan_id: int
) -> None:
    mask, base = current(client, annotator, scan_id)
    mine, theirs = mask.copy(), mask.copy()
    theirs[10:20, 10:30] = 1
    assert put(client, curator, scan_id, base, theirs).status_code == 200  # type: ignore[attr-defined]
    mine[15:25, 25:40] = 2  # overlaps theirs on rows 15-19, columns 25-29
    r = put(client, annotator, scan_id, base, mine)
    assert r.status_code == 409, r.text  # type: ignore[attr-defined]
    body = r.json()  # type: ignore[attr-defined]
    assert body["code"] == "merge_conflict" and body["conflict_pixels"] == 25
    assert body["conflict_region"] == {"row0": 15, "col0": 25, "row1": 20, "col1": 30}
    assert body["current_version"] == base + 1 and body["base_version"] == base
    after, head = current(client, annotator, scan_id)
    assert head == base + 1 and np.array_equal(after, theirs)


def test_verified_pixels_merge_too(
    client: TestClient, annotator: Account, curator: Account, scan_id: int
) -> None:
    mask, base = current(client, annotator, scan_id)
    ver0 = read_png(
        client.get(
            f"/api/v1/scans/{scan_id}/labels/verified.png", headers=annotator.headers
        ).content
    )
    a_mask, a_ver = mask.copy(), ver0.copy()
    a_mask[40:45, 100:110] = 3
    a_ver[40:45, 100:110] = 1
    b_mask, b_ver = mask.copy(), ver0.copy()
    b_mask[60:65, 200:210] = 4
    b_ver[60:65, 200:210] = 1
    assert put(client, annotator, scan_id, base, a_mask, a_ver).status_code == 200  # type: ignore[attr-defined]
    r = put(client, curator, scan_id, base, b_mask, b_ver)
    assert r.status_code == 200 and r.json()["merged"] is True, r.text  # type: ignore[attr-defined]
    merged_verified = r.json()["verified_pixels"]  # type: ignore[attr-defined]
    ver = read_png(
        client.get(
            f"/api/v1/scans/{scan_id}/labels/verified.png", headers=annotator.headers
        ).content
    )
    assert (ver[40:45, 100:110] > 0).all() and (ver[60:65, 200:210] > 0).all()
    final, _ = current(client, annotator, scan_id)
    assert (final[40:45, 100:110] == 3).all() and (final[60:65, 200:210] == 4).all()
    # a save without a verified mask keeps the head's verified pixels, merged or not
    c_mask = mask.copy()
    c_mask[0:3, 300:305] = 1
    r = put(client, annotator, scan_id, base, c_mask)
    assert r.status_code == 200 and r.json()["verified_sha256"] is not None  # type: ignore[attr-defined]
    assert r.json()["verified_pixels"] == merged_verified  # type: ignore[attr-defined]


def test_a_compact_patch_saves_only_its_region_and_merges(
    client: TestClient, annotator: Account, curator: Account, scan_id: int
) -> None:
    mask, base = current(client, annotator, scan_id)
    h, w = mask.shape
    stroke = np.full((4, 6), 5, np.uint8)
    r = patch(client, annotator, scan_id, base, stroke, 100, w - 3)  # wraps past the width
    assert r.status_code == 200, r.text  # type: ignore[attr-defined]
    assert r.json()["merged"] is False and r.json()["version"] == base + 1  # type: ignore[attr-defined]
    after, v1 = current(client, annotator, scan_id)
    cols = [w - 3, w - 2, w - 1, 0, 1, 2]
    assert (after[100:104][:, cols] == 5).all()
    assert np.count_nonzero(after != mask) == 24
    # another patch on the old base: merged onto v1, both strokes stay
    other = mask[120:122, 50:60].copy()
    other[0, :] = 2  # the second row repeats the base: no change there
    r = patch(client, curator, scan_id, base, other, 120, 50, verified=np.ones((2, 10), np.uint8))
    assert r.status_code == 200, r.text  # type: ignore[attr-defined]
    row = r.json()  # type: ignore[attr-defined]
    assert row["merged"] is True and row["based_on"] == base and row["parent_version"] == v1
    final, _ = current(client, annotator, scan_id)
    assert (final[100:104][:, cols] == 5).all() and (final[120, 50:60] == 2).all()
    assert np.count_nonzero(final != mask) == 34
    ver = read_png(
        client.get(
            f"/api/v1/scans/{scan_id}/labels/verified.png", headers=annotator.headers
        ).content
    )
    assert (ver[120:122, 50:60] > 0).all()
    # overlapping a changed pixel with another class: 409 naming it
    clash = np.full((1, 1), 2 if mask[100, w - 1] != 2 else 3, np.uint8)
    r = patch(client, curator, scan_id, base, clash, 100, w - 1)
    assert r.status_code == 409 and r.json()["conflict_pixels"] == 1  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("values", "row0", "col0", "code"),
    [
        (np.zeros((200, 10), np.uint8), 0, 0, "wrong_size"),  # taller than the grid
        (np.zeros((10, 10), np.uint8), 130, 0, "bad_region"),  # rows past the bottom
        (np.full((3, 3), 99, np.uint8), 0, 0, "unknown_class"),
    ],
)
def test_bad_patches_are_422(
    client: TestClient,
    annotator: Account,
    scan_id: int,
    values: np.ndarray,
    row0: int,
    col0: int,
    code: str,
) -> None:
    _, base = current(client, annotator, scan_id)
    r = patch(client, annotator, scan_id, base, values, row0, col0)
    assert r.status_code == 422 and r.json()["code"] == code, r.text  # type: ignore[attr-defined]


def test_a_verified_patch_must_cover_the_mask_patch(
    client: TestClient, annotator: Account, scan_id: int
) -> None:
    _, base = current(client, annotator, scan_id)
    r = patch(
        client,
        annotator,
        scan_id,
        base,
        np.zeros((3, 3), np.uint8),
        0,
        0,
        np.ones((2, 2), np.uint8),
    )
    assert r.status_code == 422 and r.json()["code"] == "wrong_size", r.text  # type: ignore[attr-defined]
    r = client.patch(
        f"/api/v1/scans/{scan_id}/labels",
        files={"patch": ("p.png", b"not a png", "image/png")},
        data={"row0": "0", "col0": "0"},
        headers={**annotator.headers, "If-Match": str(base)},
    )
    assert r.status_code == 422, r.text


def test_history_names_author_tool_and_pixels_changed(
    client: TestClient, annotator: Account, curator: Account, scan_id: int
) -> None:
    mask, base = current(client, annotator, scan_id)
    mine, theirs = mask.copy(), mask.copy()
    theirs[2:4, 2:12] = 1 if mask[2, 2] != 1 else 2  # 20 pixels
    mine[6:9, 2:12] = 1 if mask[6, 2] != 1 else 2  # 30 pixels, merged onto theirs
    assert put(client, curator, scan_id, base, theirs).status_code == 200  # type: ignore[attr-defined]
    assert put(client, annotator, scan_id, base, mine).status_code == 200  # type: ignore[attr-defined]
    r = client.get(f"/api/v1/scans/{scan_id}/labels/versions?limit=2", headers=annotator.headers)
    newest, before = r.json()
    assert (newest["author"], newest["tool"], newest["pixels_changed"]) == (
        annotator.name,
        "brush",
        30,
    )
    assert (before["author"], before["tool"], before["pixels_changed"]) == (
        curator.name,
        "brush",
        20,
    )


def test_every_version_keeps_exact_tallies_over_fresh_merged_and_whole_saves(
    client: TestClient, annotator: Account, curator: Account, database: Database, scan_id: int
) -> None:
    """The counts a save stores are moved by its changed pixels only; after a mix of whole
    masks, patches on the head and patches merged onto a newer head, every version's class
    histogram and labelled-pixel count equal a recount of its stored mask."""
    rng = np.random.default_rng(7)
    mask, head = current(client, annotator, scan_id)
    start, shape = head, mask.shape
    for step in range(12):
        h, w = int(rng.integers(2, 9)), int(rng.integers(2, 30))
        r, c = int(rng.integers(0, shape[0] - h)), int(rng.integers(0, shape[1]))
        values = rng.choice(np.array([1, 2, 255], np.uint8), size=(h, w))
        if step % 4 == 0:
            whole = current(client, curator, scan_id)[0].copy()
            whole[r : r + h, :w] = values
            got = put(client, curator, scan_id, head, whole)
        else:  # every other patch is on a stale base: merged onto the head
            base = head - 1 if step % 2 and head - 1 > start else head
            got = patch(client, annotator, scan_id, base, values, r, c)
        assert got.status_code == 200, got.text  # type: ignore[attr-defined]
        head = int(got.json()["version"])  # type: ignore[attr-defined]
    storage: Storage = client.app.state.storage  # type: ignore[attr-defined]
    with database.session_factory() as session:
        blobs = artefacts_service.scan_blobs(session, scan_id=scan_id)
        valid = artefacts_service.valid_mask(storage, blobs.get("winner.npy"), shape)
    url = f"/api/v1/scans/{scan_id}/labels/versions"
    for v in range(start + 1, head + 1):
        row = client.get(f"{url}/{v}", headers=annotator.headers).json()
        stored = read_png(client.get(f"{url}/{v}/mask.png", headers=annotator.headers).content)
        ids, n = np.unique(stored, return_counts=True)
        assert row["class_counts"] == {str(i): int(k) for i, k in zip(ids, n, strict=True)}
        assert row["labelled_pixels"] == int(np.count_nonzero(valid & (stored != 255)))


def test_the_shared_head_mask_is_used_only_while_it_is_intact(
    client: TestClient, annotator: Account, database: Database, scan_id: int
) -> None:
    """A save leaves its mask undecoded for the other server processes; another process (a
    fresh cache here) reads it back only if it is still that version and its bytes check out,
    else it decodes the PNG."""
    from server.services import label_history

    mask, base = current(client, annotator, scan_id)
    changed = mask.copy()
    changed[1:3, 1:4] = 2 if mask[1, 1] != 2 else 1
    got = put(client, annotator, scan_id, base, changed)
    assert got.status_code == 200  # type: ignore[attr-defined]
    storage: Storage = client.app.state.storage  # type: ignore[attr-defined]
    with database.session_factory() as session:
        row = label_history.get_version(session, scan_id=scan_id, version=base + 1)
    shared = storage.cache_path(f"head-mask-{scan_id}.raw")
    other = label_history._RecentMasks(4)  # another process: nothing decoded yet
    assert (label_history._shared(storage, row) == changed).all()
    assert (other.get(storage, row) == changed).all()
    blob = bytearray(shared.read_bytes())
    blob[-1] ^= 0xFF  # a torn or stale file: the CRC no longer matches
    shared.write_bytes(bytes(blob))
    assert label_history._shared(storage, row) is None
    assert (label_history._RecentMasks(4).get(storage, row) == changed).all()  # from the PNG
