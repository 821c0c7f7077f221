"""The Python client against a real server (SQLite and PostgreSQL): login and tokens, typed
errors, idempotent streamed uploads, batches past a refused file, labels with versions, jobs
followed through server-sent events, downloads, a model imported and promoted."""

from __future__ import annotations

import io
import socket
import threading
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from client import (
    Client,
    JobFailed,
    NotAuthenticated,
    NotFound,
    Refused,
    ServerUnreachable,
    VersionConflict,
    file_sha256,
    upload_batch,
    upload_file,
)
from server.schemas.scans import ScanRead
from tests.conftest import member_checkpoint

from .conftest import FAST, Live


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_login_then_the_token_is_used(server: Live) -> None:
    with Client(server.url, "", policy=FAST) as api:
        api.login(server.user, "a long password")
        assert api.me().name == server.user
        pid = server.project()
        assert pid in [p.id for p in api.projects()]
    with Client(server.url, "", policy=FAST) as api, pytest.raises(NotAuthenticated) as err:
        api.login(server.user, "not the password")
    assert "HTTP 401" in str(err.value)


def test_a_bad_token_a_wrong_url_and_an_unknown_project_are_typed_errors(server: Live) -> None:
    with Client(server.url, "not-a-token", policy=FAST) as api, pytest.raises(NotAuthenticated):
        api.projects()
    t0 = time.perf_counter()
    nowhere = Client(f"http://127.0.0.1:{_free_port()}", "x", policy=FAST)
    with nowhere as api, pytest.raises(ServerUnreachable) as err:
        api.projects()
    assert time.perf_counter() - t0 < 5 and "no answer from" in str(err.value)
    with server.client() as api, pytest.raises(NotFound) as missing:
        api.project("no-such-project")
    assert "no-such-project" in str(missing.value) and "\n" not in str(missing.value)


def test_an_upload_is_sent_once_and_found_by_its_content(
    server: Live, scan_files: list[Path]
) -> None:
    pid = server.project()
    with server.client() as api:
        seen: list[float] = []
        first = upload_file(api, pid, scan_files[0], progress=lambda f, m: seen.append(f))
        assert first.status == "uploaded" and seen[-1] == pytest.approx(1.0)
        assert first.scans[0].source_sha256 == file_sha256(scan_files[0]) == first.sha256
        again = upload_file(api, pid, scan_files[0])
        assert again.status == "skipped"
        assert [s.id for s in again.scans] == [s.id for s in first.scans]
        assert len(api.scans(pid)) == 1


def test_a_batch_goes_on_past_a_refused_file(
    server: Live, scan_files: list[Path], tmp_path: Path
) -> None:
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat nonsense\nend_header\n" + b"\0" * 100)
    pid = server.project()
    with server.client() as api:
        done = upload_batch(api, pid, [scan_files[0], bad, scan_files[1]])
    assert [d.status for d in done] == ["uploaded", "refused", "uploaded"]
    assert "broken.ply" in done[1].error and "HTTP 4" in done[1].error
    assert "/" not in done[1].error.split("broken.ply")[0]  # no server path in the reason


def test_a_copy_in_the_same_batch_is_sent_once(
    server: Live, scan_files: list[Path], tmp_path: Path
) -> None:
    copy = tmp_path / "same-content.ply"
    copy.write_bytes(scan_files[0].read_bytes())
    pid = server.project()
    with server.client() as api:
        done = upload_batch(api, pid, [scan_files[0], copy, scan_files[1]])
        assert [d.status for d in done] == ["uploaded", "skipped", "uploaded"]
        assert done[1].scans == done[0].scans and len(api.scans(pid)) == 2


def _big_ply(path: Path, points: int) -> Path:
    """A binary PLY of ``points`` random points, written in pieces (little memory here)."""
    rng = np.random.default_rng(0)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {points}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    )
    with path.open("wb") as fh:
        fh.write(header.encode())
        for start in range(0, points, 1 << 20):
            n = min(1 << 20, points - start)
            fh.write(rng.uniform(-20, 20, (n, 3)).astype("<f4").tobytes())
    return path


@pytest.mark.slow
def test_a_large_upload_streams_in_bounded_memory(server: Live, tmp_path: Path) -> None:
    path = _big_ply(tmp_path / "large.ply", 6_000_000)  # 72 MB
    pid = server.project()
    with server.client() as api:
        tracemalloc.start()
        try:
            done = upload_file(api, pid, path)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert done.status == "uploaded" and done.scans[0].source_bytes == path.stat().st_size
    size_mib = path.stat().st_size >> 20
    assert peak < 16 * 2**20, f"peak {peak / 2**20:.1f} MiB for a {size_mib} MiB file"


@pytest.fixture(scope="module")
def ready(server: Live, scan_files: list[Path]) -> ScanRead:
    """A scan uploaded by the client and ingested (in-process, by the worker's code)."""
    pid = server.project()
    with server.client() as api:
        (scan,) = upload_file(api, pid, scan_files[2]).scans
    assert scan.ingest_job_id is not None
    server.run_job(scan.ingest_job_id)
    return scan


def test_labels_round_trip_and_a_stale_save_is_a_version_conflict(
    server: Live, ready: ScanRead
) -> None:
    with server.client() as api:
        start = api.labels(ready.id)
        assert start.mask.dtype == np.uint8 and start.mask.ndim == 2
        mine = start.mask.copy()
        mine[10:20, 10:40] = 1
        saved = api.save_labels(ready.id, mine, base=start, message="from a script")
        assert saved.version.version == start.version + 1 and not saved.merged
        now = api.labels(ready.id)
        assert now.version == saved.version.version and np.array_equal(now.mask, mine)
        theirs = start.mask.copy()
        theirs[10:20, 10:40] = 2  # the same pixels, another class, on the old base
        with pytest.raises(VersionConflict) as err:
            api.save_labels(ready.id, theirs, base=start)
        assert err.value.current_version == saved.version.version
        assert [v.version for v in api.label_versions(ready.id)][0] == saved.version.version


def test_disjoint_patches_on_a_stale_base_merge_and_strict_saves_refuse(
    server: Live, ready: ScanRead
) -> None:
    with server.client() as api:
        start = api.labels(ready.id)
        a = api.save_patch(ready.id, np.full((5, 8), 3, np.uint8), row0=30, col0=50, base=start)
        assert not a.merged
        # another stroke elsewhere, still on the old base: merged onto the head
        b = api.save_patch(ready.id, np.full((4, 6), 4, np.uint8), row0=60, col0=100, base=start)
        assert b.merged and b.version.version == a.version.version + 1
        head = api.labels(ready.id).mask
        assert np.all(head[30:35, 50:58] == 3) and np.all(head[60:64, 100:106] == 4)
        theirs = start.mask.copy()
        theirs[0:2, 0:2] = 5  # touches nothing the others changed, but asks for no merge
        with pytest.raises(VersionConflict) as err:
            api.save_labels(ready.id, theirs, base=start, merge=False)
        assert err.value.current_version == b.version.version


def test_a_pixel_list_from_numpy_saves_merges_and_verifies(server: Live, ready: ScanRead) -> None:
    with server.client() as api:
        start = api.labels(ready.id)
        changed = np.zeros(start.mask.shape, bool)
        changed[40:42, 70:73] = True
        a = api.save_pixels(ready.id, *np.nonzero(changed), 5, base=start, verified=True,
                            tool="lasso")  # fmt: skip
        assert not a.merged and a.etag.startswith(f'"v{a.version.version}-')
        # another edit on the old base, per-pixel classes as lists: merged onto the head
        b = api.save_pixels(ready.id, [80, 81], [7, 7], [1, 255], base=start)
        assert b.merged and b.version.version == a.version.version + 1
        head = api.labels(ready.id).mask
        assert np.all(head[changed] == 5) and head[80, 7] == 1 and head[81, 7] == 255
        verified = np.asarray(Image.open(io.BytesIO(api.request(
            "GET", f"/scans/{ready.id}/labels/verified.png").content)))  # fmt: skip
        assert np.all(verified[changed] > 0) and verified[80, 7] == 0
        with pytest.raises(Refused, match="pixel 1 has column 100000"):
            api.save_pixels(ready.id, [0, 0], [0, 100_000], 1, base=b.etag)
        with pytest.raises(TypeError, match="rows must be a 1-D list or array of integers"):
            api.save_pixels(ready.id, np.array([0.5]), [0], 1, base=b.etag)
        with pytest.raises(VersionConflict):
            api.save_pixels(ready.id, [40], [70], 2, base=start, merge=False)


def test_follow_reports_progress_from_server_sent_events(
    server: Live, scan_files: list[Path]
) -> None:
    pid = server.project()
    with server.client() as api:
        (scan,) = upload_file(api, pid, scan_files[1]).scans
        assert scan.ingest_job_id is not None
        worker = threading.Timer(0.3, server.run_job, args=(scan.ingest_job_id,))
        worker.start()
        seen: list[tuple[float, str]] = []
        job = api.follow(scan.ingest_job_id, lambda f, m: seen.append((f, m)))
        worker.join()
    assert job.status.value == "succeeded"
    fractions = [f for f, _ in seen]
    assert len(seen) >= 2 and fractions == sorted(fractions) and fractions[-1] == 1.0


def test_a_cancelled_job_is_job_failed_when_followed(server: Live, ready: ScanRead) -> None:
    with server.client() as api:
        job = api.submit({"type": "export", "payload": {"scan_ids": [ready.id]}})
        api.cancel(job.id)
        with pytest.raises(JobFailed) as err:
            api.follow(job.id)
        assert err.value.job.status.value == "cancelled"
        assert api.follow(job.id, check=False).status.value == "cancelled"


def test_the_dataset_downloads_to_a_folder(server: Live, ready: ScanRead, tmp_path: Path) -> None:
    with server.client() as api:
        path = api.download_dataset(ready.project_id, tmp_path / "out")
    assert path.parent == tmp_path / "out" and path.suffix == ".zip"
    assert not list(path.parent.glob("*.part"))
    with zipfile.ZipFile(path) as archive:
        assert "scans.json" in archive.namelist()


@pytest.mark.slow
def test_labelled_clouds_export_through_a_job(
    server: Live, ready: ScanRead, tmp_path: Path
) -> None:
    with server.client() as api:
        base = api.labels(ready.id)
        if base.version == 0:
            mask = base.mask.copy()
            mask[30:40, 0:60] = 1
            api.save_labels(ready.id, mask, base=base)
        worker = threading.Thread(target=_run_next_export, args=(server, ready.project_id))
        worker.start()
        files = api.export_clouds([ready.id], tmp_path, fmt="ply")
        worker.join()
    assert any(f.suffix == ".ply" and f.stat().st_size > 1000 for f in files)


def _run_next_export(server: Live, project_id: int) -> None:
    """Wait for the export job the client queues, then run it as a worker would."""
    with server.client() as api:
        for _ in range(200):
            queued = api.jobs(type="export", status="queued", project_id=project_id)
            if queued:
                server.run_job(queued[0].id)
                return
            time.sleep(0.05)


def test_an_imported_model_is_promoted_with_its_predictions(
    server: Live, ready: ScanRead, tmp_path: Path
) -> None:
    files = [member_checkpoint(tmp_path / f"{i}_unet_tiny.pt", half=True) for i in range(2)]
    bad = member_checkpoint(tmp_path / "grid.pt", grid={"step_v_deg": 2.0, "step_h_deg": 2.0})
    with server.client() as api:
        current = api.labels(ready.id)  # the imported ground truth: half of it stays
        half = current.mask.copy()
        half[: half.shape[0] // 2] = 255
        api.save_labels(ready.id, half, base=current, message="half")
        with pytest.raises(Refused, match="grid step_v_deg is 2.0 in the checkpoint") as err:
            api.import_model(ready.project_id, [bad])
        assert err.value.status == 422 and err.value.body["code"] == "checkpoint_mismatch"
        version = api.import_model(ready.project_id, files, name="lab")
        assert version.status.value == "candidate" and version.name == "lab"
        before = {j.id for j in api.jobs(project_id=ready.project_id, type="predict")}
        active = api.promote(version.id)
        assert active.status.value == "active"
        queued = [j for j in api.jobs(project_id=ready.project_id, type="predict")
                  if j.id not in before]  # fmt: skip
    # the refresh of a training's promotion: the scan people have not fully labelled
    assert len(queued) == 1 and queued[0].payload == {
        "project_id": ready.project_id,
        "scan_ids": [ready.id],
        "model_version_id": version.id,
    }
