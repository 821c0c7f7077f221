"""Uploads as users make them: tiny files, bad files (the CLI's reason, no server path, nothing
left behind), the scanner position (query, import, PATCH), the project's grid and what falls off it.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server.db import Job, Scan
from server.db.session import Database
from server.settings import Settings
from spherelabel.io import write_scan
from spherelabel.scan import Scan as CloudScan
from tests.conftest import run_as_worker

from .conftest import TEST_GRID, Account, new_project, toy_scan, unique

OCTET = {"Content-Type": "application/octet-stream"}


def post_file(
    client: TestClient,
    account: Account,
    project_id: object,
    filename: str,
    body: bytes,
    **params: str,
) -> object:
    return client.post(
        f"/api/v1/projects/{project_id}/scans",
        params={"filename": filename, **params},
        content=body,
        headers={**account.headers, **OCTET},
    )


def detail(client: TestClient, account: Account, scan_id: object) -> dict[str, object]:
    r = client.get(f"/api/v1/scans/{scan_id}", headers=account.headers)
    assert r.status_code == 200, r.text
    return dict(r.json())


def run_job(client: TestClient, job_id: object) -> None:
    run_as_worker(client.app.state.settings, int(job_id))  # type: ignore[attr-defined,call-overload]


def shell(n: int, seed: int = 0, radius: float = 6.0, *, upper: bool = False) -> CloudScan:
    """``n`` points on a sphere shell around the scanner at the origin: its lower half (on a
    45–180° grid), or the whole sphere (``upper``)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    if not upper:
        d[:, 2] = -np.abs(d[:, 2])
    xyz = (d * radius).astype(np.float32)
    return CloudScan(xyz=xyz, intensity=rng.uniform(0, 1000, n).astype(np.float32), name="tiny")


def blob_count(settings: Settings) -> int:
    return sum(1 for p in (Path(settings.data_dir) / "blobs").glob("??/*") if p.is_file())


def rows_of(database: Database, project_id: object) -> tuple[int, int]:
    with database.session_factory() as session:
        scans = session.scalar(
            sa.select(sa.func.count(Scan.id)).where(Scan.project_id == project_id)
        )
        jobs = session.scalar(sa.select(sa.func.count(Job.id)).where(Job.project_id == project_id))
    return int(scans or 0), int(jobs or 0)


def cli_reason(folder: Path, name: str, capsys: pytest.CaptureFixture[str]) -> str:
    """What ``spherelabel info NAME`` says, run in the file's folder (the reason after 'error:')."""
    from app.main import main

    capsys.readouterr()
    with contextlib.chdir(folder):
        code = main(["info", name])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    return err.split(": error: ", 1)[1]


def test_a_100_point_ply_uploads_and_ingests(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    path = write_scan(shell(100, upper=True), tmp_path / "tiny.ply")
    assert path.stat().st_size < 2500  # the 2 KB file of the report
    full = {**TEST_GRID, "zenith_min_deg": 0.0}
    project = new_project(client, curator, grid=full)
    r = post_file(client, curator, project["id"], "tiny.ply", path.read_bytes())
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    (scan,) = r.json()  # type: ignore[attr-defined]
    assert scan["status"] == "queued" and scan["source_bytes"] == path.stat().st_size
    run_job(client, scan["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready", got["error"]
    assert got["stats"]["source"]["points"] == 100
    # too few points to estimate a position: the file's origin, inside the points, is kept
    assert got["pose_provenance"] == "file" and got["scanner_position"] == [0.0, 0.0, 0.0]
    assert got["off_grid_points"] == 0


def _bad_files(tmp: Path) -> list[tuple[str, bytes, int, str]]:
    las = write_scan(toy_scan(step_deg=4.0), tmp / "good.las").read_bytes()
    laz = write_scan(toy_scan(step_deg=4.0), tmp / "good.laz").read_bytes()
    ply = write_scan(shell(500), tmp / "good.ply").read_bytes()
    return [
        ("corrupt.ply", b"ply\nformat nonsense\n", 422, "corrupt_file"),
        ("cut.ply", ply[: len(ply) - 700], 422, "corrupt_file"),
        ("cut.las", las[: len(las) - 1000], 422, "corrupt_file"),
        ("cut.laz", laz[: len(laz) // 2], 422, "corrupt_file"),
        ("notes.docx", b"PK\x05\x06 not a scan", 415, "unsupported_format"),
        ("empty.ply", b"", 422, "corrupt_file"),
        ("table.xyz", b"1 2\n3\n", 422, "corrupt_file"),
    ]


def test_bad_uploads_give_the_clis_reason_no_server_path_and_leave_nothing(
    client: TestClient,
    curator: Account,
    database: Database,
    settings: Settings,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    project = new_project(client, curator)
    blobs = blob_count(settings)
    for name, body, status, code in _bad_files(tmp_path):
        r = post_file(client, curator, project["id"], name, body)
        assert r.status_code == status, (name, r.text)  # type: ignore[attr-defined]
        problem = r.json()  # type: ignore[attr-defined]
        assert problem["code"] == code, problem
        reason = problem["detail"]
        assert "\n" not in reason and reason.startswith(f"{name}: ")
        for secret in (str(settings.data_dir), "/tmp", "work-", "blob-"):
            assert secret not in reason, reason
        (tmp_path / "cli").mkdir(exist_ok=True)
        (tmp_path / "cli" / name).write_bytes(body)
        assert reason == cli_reason(tmp_path / "cli", name, capsys)
    assert rows_of(database, project["id"]) == (0, 0)
    assert blob_count(settings) == blobs


def test_a_refused_name_leaves_no_blob(
    client: TestClient, curator: Account, database: Database, settings: Settings, tmp_path: Path
) -> None:
    project = new_project(client, curator)
    first = write_scan(shell(300, seed=1), tmp_path / "a.ply").read_bytes()
    second = write_scan(shell(300, seed=2), tmp_path / "b.ply").read_bytes()
    r = post_file(client, curator, project["id"], "a.ply", first, name="plot")
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    blobs = blob_count(settings)
    r = post_file(client, curator, project["id"], "b.ply", second, name="plot")
    assert r.status_code == 409 and "plot" in r.json()["detail"]  # type: ignore[attr-defined]
    assert blob_count(settings) == blobs
    assert rows_of(database, project["id"]) == (1, 1)


def test_scanner_position_is_checked_at_the_door(
    client: TestClient, curator: Account, database: Database, tmp_path: Path
) -> None:
    project = new_project(client, curator)
    body = write_scan(shell(200), tmp_path / "p.ply").read_bytes()
    for bad in ("1,2", "1,2,x", "nan,0,0", "1,2,3,4"):
        r = post_file(client, curator, project["id"], "p.ply", body, scanner_position=bad)
        assert r.status_code == 422, r.text  # type: ignore[attr-defined]
        assert "scanner_position" in r.json()["detail"]  # type: ignore[attr-defined]
    utm = shell(200)
    utm.offset = np.array([512_000.0, 6_543_000.0, 100.0])
    las = write_scan(utm, tmp_path / "utm.las").read_bytes()
    r = post_file(client, curator, project["id"], "utm.las", las, scanner_position="0,0,0")
    assert r.status_code == 422, r.text  # type: ignore[attr-defined]
    detail_text = r.json()["detail"]  # type: ignore[attr-defined]
    assert detail_text.startswith("utm.las: the scanner position given is") and "km" in detail_text
    two = _two_scan_ptx()
    r = post_file(client, curator, project["id"], "two.ptx", two, scanner_position="0,0,0")
    assert r.status_code == 422 and "holds 2" in r.json()["detail"]  # type: ignore[attr-defined]
    assert rows_of(database, project["id"]) == (0, 0)
    r = post_file(client, curator, project["id"], "p.ply", body, scanner_position="0.5, 0, -0.25")
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    (scan,) = r.json()  # type: ignore[attr-defined]
    run_job(client, scan["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready", got["error"]
    assert got["pose_provenance"] == "given" and got["given_position"] == [0.5, 0.0, -0.25]
    assert got["scanner_position"] == pytest.approx([0.5, 0.0, -0.25])


def _two_scan_ptx() -> bytes:
    out = io.StringIO()
    rng = np.random.default_rng(3)
    for _ in range(2):
        out.write("4\n5\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
        for p in rng.uniform(-5, 5, (20, 3)):
            out.write(f"{p[0]:.3f} {p[1]:.3f} {p[2]:.3f} 0.5\n")
    return out.getvalue().encode()


def test_patch_scanner_position_reingests_and_validates(
    client: TestClient, curator: Account, annotator: Account, tmp_path: Path
) -> None:
    project = new_project(client, curator)
    body = write_scan(shell(400), tmp_path / "p.ply").read_bytes()
    r = post_file(client, curator, project["id"], "p.ply", body, import_labels="false")
    (scan,) = r.json()  # type: ignore[attr-defined]
    url = f"/api/v1/scans/{scan['id']}"
    busy = client.patch(url, json={"scanner_position": [0, 0, 0]}, headers=curator.headers)
    assert busy.status_code == 409 and "being ingested" in busy.json()["detail"]
    run_job(client, scan["ingest_job_id"])
    for bad in ({}, {"scanner_position": [1, 2]}, {"scanner_position": [1, 2, 3], "x": 1}):
        r = client.patch(url, json=bad, headers=curator.headers)
        assert r.status_code == 422, r.text
    denied = client.patch(url, json={"scanner_position": [0, 0, 0]}, headers=annotator.headers)
    assert denied.status_code == 403
    r = client.patch(url, json={"scanner_position": [0.0, 0.0, 0.1]}, headers=curator.headers)
    assert r.status_code == 200, r.text
    again = r.json()
    assert again["status"] == "queued" and again["given_position"] == [0.0, 0.0, 0.1]
    assert again["ingest_job_id"] != scan["ingest_job_id"]
    run_job(client, again["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready" and got["pose_provenance"] == "given"
    missing = client.patch(
        "/api/v1/scans/987654321", json={"scanner_position": None}, headers=curator.headers
    )
    assert missing.status_code == 404


def test_a_scan_with_label_versions_keeps_its_pose(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    project = new_project(client, curator)
    body = write_scan(toy_scan(), tmp_path / "lab.ply").read_bytes()
    (scan,) = post_file(client, curator, project["id"], "lab.ply", body).json()  # type: ignore[attr-defined]
    run_job(client, scan["ingest_job_id"])
    assert detail(client, curator, scan["id"])["head_version"] == 1
    r = client.patch(
        f"/api/v1/scans/{scan['id']}", json={"scanner_position": [0, 0, 0]}, headers=curator.headers
    )
    assert r.status_code == 409 and "label version" in r.json()["detail"]


def test_points_piled_on_a_few_pixels_fail_the_scan_instead_of_a_one_pixel_ready(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    """A far given position: every point on a few pixels -> failed, with the way out."""
    project = new_project(client, curator)
    body = write_scan(shell(5000), tmp_path / "far.ply").read_bytes()
    r = post_file(client, curator, project["id"], "far.ply", body, scanner_position="600,0,600")
    (scan,) = r.json()  # type: ignore[attr-defined]
    run_job(client, scan["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "failed"
    error = str(got["error"])
    assert "\n" not in error and "pixel" in error and "PATCH /api/v1/scans" in error
    assert "/tmp" not in error


def test_project_grid_defaults_to_the_full_sphere_and_is_fixed_once_scans_exist(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    r = client.post("/api/v1/projects", json={"name": unique("full")}, headers=curator.headers)
    assert r.status_code == 201, r.text
    full = r.json()
    assert full["grid"]["zenith_min_deg"] == 0 and full["grid"]["zenith_max_deg"] == 180
    assert full["shape"] == [720, 1440]
    project = new_project(client, curator)
    assert project["shape"] == [135, 360]  # a grid given: as given (GridParams' 45–180°)
    url = f"/api/v1/projects/{project['id']}"
    grid = {**TEST_GRID, "zenith_min_deg": 85, "zenith_max_deg": 110, "step_v_deg": 0.5}
    r = client.patch(url, json={"grid": grid}, headers=curator.headers)
    assert r.status_code == 200, r.text
    assert r.json()["shape"] == [50, 360] and r.json()["grid"]["zenith_min_deg"] == 85
    bad = client.patch(
        url, json={"grid": {"zenith_min_deg": 100, "zenith_max_deg": 90}}, headers=curator.headers
    )
    assert bad.status_code == 422
    body = write_scan(shell(2000), tmp_path / "s.ply").read_bytes()
    at = {"scanner_position": "0,0,0"}
    (scan,) = post_file(client, curator, project["id"], "s.ply", body, **at).json()  # type: ignore[attr-defined]
    r = client.patch(url, json={"grid": TEST_GRID}, headers=curator.headers)
    assert r.status_code == 409 and "scan" in r.json()["detail"]
    run_job(client, scan["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready", got["error"]
    # the shell's points lie at zenith 90–180°: those beyond 110° (~66 %) fall off, counted
    assert got["height"] == 50
    assert 0.55 < float(got["off_grid_fraction"]) < 0.8  # type: ignore[arg-type]
    assert got["off_grid_points"] == got["stats"]["ingest"]["off_grid"]["off_grid"]
    assert got["stats"]["ingest"]["off_grid"]["below"] == got["off_grid_points"]


UTM = np.array([512_345.0, 6_543_210.0, 123.0])


def _registered(scanner_frame: np.ndarray, shift: np.ndarray, yaw_deg: float) -> CloudScan:
    """(N, 3) scanner-frame points turned by ``yaw_deg`` (and tilted 1°) and moved to ``shift``,
    as a registered export holds them: no pose, an offset near the points."""
    a, tilt = np.radians(yaw_deg), np.radians(1.0)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    world = scanner_frame.astype(np.float64) @ (rz @ rx).T + shift
    offset = np.round(world.mean(axis=0) / 1000) * 1000
    return CloudScan(xyz=(world - offset).astype(np.float32), offset=offset, name="registered")


@pytest.mark.slow
def test_the_riegl_scan_in_utm_rotated_is_estimated_and_ready(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    from spherelabel.io import read_scan
    from spherelabel.projection import GridParams
    from spherelabel.projection import project as project_points
    from tests.conftest import shared_file

    riegl = read_scan(shared_file("tls/rtls_riegl_vz400i_single_scan.laz"))
    keep = np.random.default_rng(0).choice(len(riegl), 250_000, replace=False)
    local = riegl.scanner_xyz()[np.sort(keep)]
    path = write_scan(_registered(local, UTM, yaw_deg=30.0), tmp_path / "riegl-utm.laz")
    project = new_project(client, curator, grid={**TEST_GRID, "zenith_min_deg": 0.0})
    r = post_file(client, curator, project["id"], path.name, path.read_bytes())
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    (scan,) = r.json()  # type: ignore[attr-defined]
    run_job(client, scan["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready", got["error"]
    assert got["pose_provenance"] == "estimated" and got["pose_score"] is not None
    position = np.asarray(got["scanner_position"])
    assert np.linalg.norm(position - UTM) < 0.2, position - UTM
    # as many pixels as the scan has seen from its own origin (not one pixel at ~6,500 km)
    grid = GridParams.model_validate({**TEST_GRID, "zenith_min_deg": 0.0})
    reference = int(np.count_nonzero(project_points(local, grid).winner >= 0))
    assert got["stats"]["ingest"]["valid_pixels"] > 0.9 * reference


@pytest.mark.slow
def test_a_merged_plot_fails_with_the_hint_and_is_ready_once_its_position_is_given(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    from spherelabel.synthetic import SynthParams, generate_plot

    coarse = SynthParams(step_v_deg=0.5, step_h_deg=0.45)
    stations = np.array([[0.0, 0.0], [8.0, 4.0]])
    scans = generate_plot("forest", 3, stations, coarse)
    world = np.concatenate([s.world_xyz() for s in scans])
    shift = UTM - world.mean(axis=0).round()
    merged = CloudScan(xyz=(world + shift - UTM).astype(np.float32), offset=UTM, name="merged")
    path = write_scan(merged, tmp_path / "merged.las")
    project = new_project(client, curator)
    r = post_file(client, curator, project["id"], path.name, path.read_bytes())
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    (scan,) = r.json()  # type: ignore[attr-defined]
    run_job(client, scan["ingest_job_id"])
    failed = detail(client, curator, scan["id"])
    assert failed["status"] == "failed" and failed["height"] is None
    error = str(failed["error"])
    assert "\n" not in error and error.startswith("merged.las: no scanner position found")
    assert f"PATCH /api/v1/scans/{scan['id']}" in error
    station = (scans[0].scanner_position + shift).tolist()
    r = client.patch(
        f"/api/v1/scans/{scan['id']}", json={"scanner_position": station}, headers=curator.headers
    )
    assert r.status_code == 200, r.text
    run_job(client, r.json()["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready", got["error"]
    assert got["pose_provenance"] == "given" and got["error"] is None
    assert got["scanner_position"] == pytest.approx(station)


def test_import_takes_a_scanner_position_too(
    client: TestClient, curator: Account, settings: Settings
) -> None:
    assert settings.import_dir is not None
    name = f"{unique('imp')}.ply"
    write_scan(shell(300), settings.import_dir / name)
    project = new_project(client, curator)
    url = f"/api/v1/projects/{project['id']}/scans/import"
    bad = client.post(url, json={"path": name, "scanner_position": [0, 0]}, headers=curator.headers)
    assert bad.status_code == 422
    r = client.post(
        url, json={"path": name, "scanner_position": [0, 0, -0.5]}, headers=curator.headers
    )
    assert r.status_code == 201, r.text
    (scan,) = r.json()
    assert detail(client, curator, scan["id"])["given_position"] == [0.0, 0.0, -0.5]
