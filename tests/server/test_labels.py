"""Label versions: If-Match, 409 on a stale base (never a lost update), history, revert, bad
masks, verified pixels, accepting the pseudo-label; layers as PNG/.npy with ETags."""

from __future__ import annotations

import io
import threading
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from server.services import models as models_service
from server.services import predictions as predictions_service
from tests.conftest import run_as_worker

from .conftest import Account, new_project, upload


def png(array: np.ndarray, mode: str = "L") -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array.astype(np.uint8), mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def read_png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)))


@pytest.fixture(scope="module")
def ready_scan(client: TestClient, curator: Account, synthetic_ply: Path) -> dict[str, object]:
    """An ingested scan (its project has a 135 x 360 grid)."""
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply)
    run_as_worker(client.app.state.settings, int(scan["ingest_job_id"]))  # type: ignore[attr-defined,arg-type]
    detail = client.get(f"/api/v1/scans/{scan['id']}", headers=curator.headers).json()
    assert detail["status"] == "ready", detail["error"]
    return dict(detail)


def current(client: TestClient, who: Account, scan_id: int) -> tuple[np.ndarray, str]:
    r = client.get(f"/api/v1/scans/{scan_id}/labels", headers=who.headers)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    return read_png(r.content), r.headers["etag"]


def save(
    client: TestClient,
    who: Account,
    scan_id: int,
    mask: np.ndarray,
    if_match: str | None,
    **form: str,
) -> object:
    headers = dict(who.headers)
    if if_match is not None:
        headers["If-Match"] = if_match
    return client.put(
        f"/api/v1/scans/{scan_id}/labels",
        files={"mask": ("mask.png", png(mask), "image/png")},
        data=form,
        headers=headers,
    )


def test_save_needs_if_match_and_merges_a_stale_base(
    client: TestClient, annotator: Account, curator: Account, ready_scan: dict[str, object]
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    mask, tag = current(client, annotator, sid)
    assert save(client, annotator, sid, mask, None).status_code == 428  # type: ignore[attr-defined]
    edited = mask.copy()
    edited[:10, :10] = 2
    first = save(client, annotator, sid, edited, tag)
    assert first.status_code == 200, first.text  # type: ignore[attr-defined]
    v = first.json()["version"]  # type: ignore[attr-defined]
    assert first.json()["merged"] is False  # type: ignore[attr-defined]
    # a second person saves on the same (now stale) base: strict, 409 with the current version
    other = mask.copy()
    other[20:30, 20:30] = 3
    stale = save(client, curator, sid, other, tag, merge="false")
    assert stale.status_code == 409  # type: ignore[attr-defined]
    body = stale.json()  # type: ignore[attr-defined]
    assert body["code"] == "stale_version" and body["current_version"] == v
    # by default the disjoint change is merged onto the head: both edits are kept
    merged = save(client, curator, sid, other, tag)
    assert merged.status_code == 200, merged.text  # type: ignore[attr-defined]
    row = merged.json()  # type: ignore[attr-defined]
    assert row["merged"] is True and row["based_on"] == int(tag.split("-")[0].strip('"v'))
    assert row["version"] == v + 1 and row["parent_version"] == v
    mask2, tag2 = current(client, annotator, sid)
    assert np.array_equal(mask2[:10, :10], edited[:10, :10])  # the first save was not lost
    assert np.array_equal(mask2[20:30, 20:30], other[20:30, 20:30])
    assert tag2 == merged.headers["etag"]  # type: ignore[attr-defined]
    # a base from the future is refused
    assert save(client, curator, sid, other, f'"v{v + 5}"').status_code == 409  # type: ignore[attr-defined]


def test_concurrent_saves_on_one_base_never_lose_an_update(
    client: TestClient, annotator: Account, ready_scan: dict[str, object]
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    mask, tag = current(client, annotator, sid)
    results: list[tuple[int, int]] = []

    def one(k: int, **form: str) -> None:
        m = mask.copy()
        m[k, :] = 1 + k % 3
        r = save(client, annotator, sid, m, tag, **form)
        results.append((r.status_code, r.json().get("version", 0)))  # type: ignore[attr-defined]

    for form in ({"merge": "false"}, {}):
        results.clear()
        threads = [threading.Thread(target=one, args=(k,), kwargs=form) for k in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        codes = sorted(code for code, _ in results)
        if form:  # strict: one wins, the others learn of it
            assert codes == [200] + [409] * 5
            mask, tag = current(client, annotator, sid)
        else:  # merged: every row saved, each in its own version
            assert codes == [200] * 6
            assert len({v for _, v in results}) == 6
    final, _ = current(client, annotator, sid)
    for k in range(6):
        assert (final[k, :] == 1 + k % 3).all()


def test_history_versions_revert(
    client: TestClient, annotator: Account, ready_scan: dict[str, object]
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    mask, tag = current(client, annotator, sid)
    a = mask.copy()
    a[50:60, 100:120] = 4
    ra = save(client, annotator, sid, a, tag, message="roots", tool="brush", active_seconds="12.5")
    va = ra.json()  # type: ignore[attr-defined]
    assert va["message"] == "roots" and va["parent_version"] == va["version"] - 1
    assert va["class_counts"]["4"] >= 200
    b = a.copy()
    b[50:60, 100:120] = 5
    rb = save(client, annotator, sid, b, ra.headers["etag"])  # type: ignore[attr-defined]
    hist = client.get(f"/api/v1/scans/{sid}/labels/versions", headers=annotator.headers).json()
    numbers = [h["version"] for h in hist]
    assert numbers == sorted(numbers, reverse=True) and numbers[0] == rb.json()["version"]  # type: ignore[attr-defined]
    old = client.get(
        f"/api/v1/scans/{sid}/labels/versions/{va['version']}/mask.png", headers=annotator.headers
    )
    assert np.array_equal(read_png(old.content), a)
    assert "immutable" in old.headers["cache-control"]
    r = client.post(
        f"/api/v1/scans/{sid}/labels/revert",
        json={"to_version": va["version"]},
        headers={**annotator.headers, "If-Match": rb.headers["etag"]},  # type: ignore[attr-defined]
    )
    assert r.status_code == 200, r.text
    assert r.json()["reverted_from"] == va["version"]
    assert r.json()["version"] == rb.json()["version"] + 1  # type: ignore[attr-defined]
    assert np.array_equal(current(client, annotator, sid)[0], a)
    missing = client.get(f"/api/v1/scans/{sid}/labels/versions/99999", headers=annotator.headers)
    assert missing.status_code == 404


@pytest.mark.parametrize(
    ("make", "code"),
    [
        (lambda h, w: png(np.zeros((h + 1, w))), "wrong_size"),
        (lambda h, w: png(np.full((h, w), 17)), "unknown_class"),
        (lambda h, w: png(np.zeros((h, w, 3)), "RGB"), "wrong_mode"),
        (lambda h, w: b"\x89PNG\r\n\x1a\n garbage", "corrupt_file"),
        (lambda h, w: b"GIF89a not a png", "corrupt_file"),
    ],
)
def test_bad_masks_are_422_naming_the_problem(
    client: TestClient, annotator: Account, ready_scan: dict[str, object], make: object, code: str
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    h, w = int(ready_scan["height"]), int(ready_scan["width"])  # type: ignore[arg-type]
    _, tag = current(client, annotator, sid)
    r = client.put(
        f"/api/v1/scans/{sid}/labels",
        files={"mask": ("m.png", make(h, w), "image/png")},  # type: ignore[operator]
        headers={**annotator.headers, "If-Match": tag},
    )
    assert r.status_code == 422, r.text
    assert r.json()["code"] == code and r.json()["detail"]


def test_unknown_scan_and_not_ready_scan(
    client: TestClient, annotator: Account, curator: Account, synthetic_ply: Path
) -> None:
    assert client.get("/api/v1/scans/987654/labels", headers=annotator.headers).status_code == 404
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply)
    r = client.get(f"/api/v1/scans/{scan['id']}/labels", headers=annotator.headers)
    assert r.status_code == 409 and r.json()["code"] == "scan_not_ready"


def test_verified_mask_and_progress(
    client: TestClient, annotator: Account, ready_scan: dict[str, object]
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    mask, tag = current(client, annotator, sid)
    verified = np.zeros_like(mask)
    verified[:5] = 1
    r = client.put(
        f"/api/v1/scans/{sid}/labels",
        files={
            "mask": ("m.png", png(mask), "image/png"),
            "verified": ("v.png", png(verified), "image/png"),
        },
        headers={**annotator.headers, "If-Match": tag},
    )
    assert r.status_code == 200, r.text
    assert r.json()["verified_pixels"] > 0
    got = client.get(f"/api/v1/scans/{sid}/labels/verified.png", headers=annotator.headers)
    assert np.array_equal(read_png(got.content) > 0, verified > 0)
    detail = client.get(f"/api/v1/scans/{sid}", headers=annotator.headers).json()
    assert 0 < detail["verified_pct"] < 100


def test_layers_png_npy_etag(
    client: TestClient, annotator: Account, ready_scan: dict[str, object]
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    h, w = int(ready_scan["height"]), int(ready_scan["width"])  # type: ignore[arg-type]
    layers = client.get(f"/api/v1/scans/{sid}/layers", headers=annotator.headers).json()
    by_name = {layer["name"]: layer for layer in layers}
    assert {"IRZ", "N3", "CAP", "intensity", "density", "ground_truth"} <= set(by_name)
    r = client.get(by_name["IRZ"]["png"], headers=annotator.headers)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert read_png(r.content).shape == (h, w, 3)
    tag = r.headers["etag"]
    again = client.get(by_name["IRZ"]["png"], headers={**annotator.headers, "If-None-Match": tag})
    assert again.status_code == 304
    arr = np.load(io.BytesIO(client.get(by_name["IRZ"]["npy"], headers=annotator.headers).content))
    assert arr.shape == (3, h, w) and arr.dtype == np.float32
    ch = np.load(
        io.BytesIO(client.get(by_name["intensity"]["npy"], headers=annotator.headers).content)
    )
    assert ch.shape == (h, w)
    assert np.array_equal(ch, arr[0])
    rng = client.get(f"/api/v1/scans/{sid}/layers/range_m.png", headers=annotator.headers)
    assert rng.status_code == 200
    assert (
        client.get(f"/api/v1/scans/{sid}/layers/nope.png", headers=annotator.headers).status_code
        == 404
    )


def test_previews_are_rendered_on_demand_from_the_cube(
    client: TestClient, annotator: Account, ready_scan: dict[str, object]
) -> None:
    """Ingest stores no previews; each layer PNG is rendered from the stored cube on its first
    request, as ``spherelabel project`` would have written it, then served from the cache."""
    from server.services import artefacts as artefacts_service
    from spherelabel.maps import density_map
    from spherelabel.render import colormap_lut, map_indices

    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    h, w = int(ready_scan["height"]), int(ready_scan["width"])  # type: ignore[arg-type]
    state = client.app.state  # type: ignore[attr-defined]
    with state.db.session_factory() as session:
        blobs = artefacts_service.scan_blobs(session, scan_id=sid)
    assert not [name for name in blobs if name.startswith("previews/")]
    cube = state.storage.load_array(blobs["cube.npy"])
    valid = state.storage.load_array(blobs["winner.npy"]) >= 0
    manifest = client.get(f"/api/v1/scans/{sid}/layers", headers=annotator.headers).json()
    base = f"/api/v1/scans/{sid}/layers"
    plasma = colormap_lut("plasma")

    def shown(name: str) -> np.ndarray:
        r = client.get(f"{base}/{name}.png", headers=annotator.headers)
        assert r.status_code == 200 and r.headers["content-type"] == "image/png", r.text
        return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGB"))

    channels = [layer["name"] for layer in manifest if layer["kind"] == "channel"]
    k = channels.index("intensity")
    assert np.array_equal(shown("intensity"), plasma[map_indices(cube[k], valid)])
    counts = state.storage.load_array(blobs["density.npy"])
    assert np.array_equal(shown("density"), plasma[map_indices(density_map(counts), valid)])
    for stack in (layer for layer in manifest if layer["kind"] == "stack"):
        groups = len(stack["channels"]) // 3  # a stack: one RGB panel per group
        assert shown(stack["name"]).shape == (groups * h, w, 3)
    truth = shown("ground_truth")
    assert truth.shape == (h, w, 3) and truth[valid].any()
    first = client.get(f"{base}/CAP.png", headers=annotator.headers)
    for path in state.storage.cache_dir.glob("*.png"):  # the cache may be emptied at any time
        path.unlink()
    again = client.get(f"{base}/CAP.png", headers=annotator.headers)
    assert again.headers["etag"] == first.headers["etag"] and again.content == first.content
    r = client.get(f"/api/v1/scans/{sid}/thumbnail.png?width=90", headers=annotator.headers)
    assert r.status_code == 200 and read_png(r.content).shape[1] == 90


def test_prediction_layers_and_accepting_the_pseudo_label(
    client: TestClient, annotator: Account, curator: Account, ready_scan: dict[str, object]
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    pid = int(ready_scan["project_id"])  # type: ignore[arg-type]
    h, w = int(ready_scan["height"]), int(ready_scan["width"])  # type: ignore[arg-type]
    state = client.app.state  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    pseudo = np.full((h, w), 3, dtype=np.uint8)
    confidence = np.where(np.arange(w)[None, :] < w // 2, 0.95, 0.5).repeat(h, 0).astype(np.float32)
    with state.db.session_factory() as session:
        mv = models_service.register_model_version(
            session, project_id=pid, members=[{"name": "m0"}]
        )
        predictions_service.record_prediction(
            session,
            state.storage,
            scan_id=sid,
            model_version_id=mv.id,
            maps={
                "pseudo_label": pseudo,
                "confidence": confidence,
                "mutual_info": rng.random((h, w), dtype=np.float32) * 0.2,
                "entropy": rng.random((h, w), dtype=np.float32),
            },
        )
    names = [
        layer["name"]
        for layer in client.get(f"/api/v1/scans/{sid}/layers", headers=annotator.headers).json()
    ]
    assert {"pseudo_label", "confidence", "mutual_info", "entropy"} <= set(names)
    for name in ("pseudo_label", "mutual_info", "confidence"):
        r = client.get(f"/api/v1/scans/{sid}/layers/{name}.png", headers=annotator.headers)
        assert r.status_code == 200 and read_png(r.content).shape == (h, w, 3)
    detail = client.get(f"/api/v1/scans/{sid}", headers=annotator.headers).json()
    assert detail["mean_uncertainty"] is not None and 0 < detail["mean_uncertainty"] < 0.2
    before, tag = current(client, annotator, sid)
    r = client.post(
        f"/api/v1/scans/{sid}/labels/accept",
        json={
            "region": {"row0": 0, "col0": w - 10, "row1": 20, "col1": w + 10},
            "min_confidence": 0.9,
        },
        headers={**annotator.headers, "If-Match": tag},
    )
    assert r.status_code == 200, r.text
    assert r.json()["source"] == "pseudo" and r.json()["model_version_id"] == mv.id
    after, _ = current(client, annotator, sid)
    changed = after != before
    # only inside the wrapped region (cols w-10..w-1 and 0..9), rows < 20, confidence >= 0.9
    assert not changed[20:].any() and not changed[:, 10 : w - 10].any()
    assert (after[:20, :10][before[:20, :10] != 0] == 3).all()  # confident half: accepted
    assert np.array_equal(after[:, w - 10 :], before[:, w - 10 :])  # confidence 0.5 there


def _bomb_png(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` × ``height`` (one tiny IDAT: never decodable)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )


@pytest.mark.parametrize(
    ("field", "data"),
    [
        ("mask", _bomb_png(100_000, 100_000)),
        ("verified", _bomb_png(100_000, 100_000)),
        # a GIF of 65535 x 65535: Pillow's own bomb check refuses it
        ("mask", b"GIF89a\xff\xff\xff\xff\0\0\0,\0\0\0\0\xff\xff\xff\xff\0\x02\x02D\x01\0;"),
    ],
)
def test_a_decompression_bomb_is_422_not_500(
    client: TestClient,
    annotator: Account,
    ready_scan: dict[str, object],
    field: str,
    data: bytes,
) -> None:
    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    mask, tag = current(client, annotator, sid)
    files = {"mask": ("m.png", png(mask), "image/png"), field: ("b.png", data, "image/png")}
    r = client.put(
        f"/api/v1/scans/{sid}/labels", files=files, headers={**annotator.headers, "If-Match": tag}
    )
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "wrong_size" and r.json()["detail"]


def _blob_count(client: TestClient) -> int:
    storage = client.app.state.storage  # type: ignore[attr-defined]
    return sum(1 for p in storage.blob_dir.glob("??/*") if p.is_file())


def test_a_stale_save_is_409_before_decoding_and_writes_nothing(
    client: TestClient, annotator: Account, ready_scan: dict[str, object]
) -> None:
    from server.db import LabelSource
    from server.errors import StaleVersion
    from server.services import labels as labels_service
    from server.services import scans as scans_service

    sid = int(ready_scan["id"])  # type: ignore[arg-type]
    mask, tag = current(client, annotator, sid)
    edited = mask.copy()
    edited[5:9, 5:9] = 1
    assert save(client, annotator, sid, edited, tag).status_code == 200  # type: ignore[attr-defined]
    before = _blob_count(client)
    # the stale base is named first, whatever the body: not a PNG at all, still 409
    r = client.put(
        f"/api/v1/scans/{sid}/labels",
        files={"mask": ("m.png", b"not a png", "image/png")},
        data={"merge": "false"},
        headers={**annotator.headers, "If-Match": tag},
    )
    assert r.status_code == 409 and r.json()["code"] == "stale_version", r.text
    # a lost race: the scan was read at version v, someone saved v+1, then this save runs
    state = client.app.state  # type: ignore[attr-defined]
    with state.db.session_factory() as session:
        scan = scans_service.get_scan(session, scan_id=sid)
        base = scan.head_version
        _, tag_now = current(client, annotator, sid)
        winner = edited.copy()
        winner[10:12, 10:12] = 2
        ok = save(client, annotator, sid, winner, tag_now)
        assert ok.status_code == 200  # type: ignore[attr-defined]
        after_winner = _blob_count(client)
        loser = edited.copy()
        loser[40:60, 40:60] = 3  # content no version has: its blob must not appear
        with pytest.raises(StaleVersion):
            labels_service.save_version(
                session,
                state.storage,
                scan=scan,
                base_version=base,
                mask=loser,
                verified=loser > 0,
                author_id=annotator.id,
                source=LabelSource.manual,
            )
    assert after_winner == before + 1
    assert _blob_count(client) == after_winner  # neither the mask nor the verified PNG
