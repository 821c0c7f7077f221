"""Collecting blobs no row refers to (``spherelabel storage gc``), on both databases."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server.db import Artefact, Job, JobStatus, JobType, Scan
from server.db.migrate import upgrade
from server.db.session import Database
from server.services.blob_refs import collect_garbage, referenced_blobs
from server.settings import Settings
from server.storage import Storage
from spherelabel.errors import ConfigError

from .conftest import Account, ingested, toy_scan

DAY = 86_400.0


def _age(storage: Storage, sha: str, seconds: float = 2 * DAY) -> None:
    then = time.time() - seconds
    os.utime(storage.path(sha), (then, then))


def _scan_blobs(database: Database, scan_id: int) -> set[str]:
    with database.session_factory() as session:
        shas = set(session.scalars(sa.select(Artefact.sha256).where(Artefact.scan_id == scan_id)))
        scan = session.get(Scan, scan_id)
        assert scan is not None
        return shas | {scan.source_sha256}


def test_a_deleted_scans_blobs_go_the_others_stay(
    client: TestClient,
    curator: Account,
    database: Database,
    tmp_path: Path,
) -> None:
    from spherelabel.io import write_scan

    # scans of their own: content-addressed blobs of a file another test ingested are shared
    mine, other = tmp_path / "mine.ply", tmp_path / "other.ply"
    write_scan(toy_scan(seed=8), mine)
    write_scan(toy_scan(seed=7), other)  # other noise: none of its blobs equal the first's
    gone, kept = ingested(client, curator, mine), ingested(client, curator, other)
    storage: Storage = client.app.state.storage  # type: ignore[attr-defined]
    gone_blobs = _scan_blobs(database, int(gone["id"]))  # type: ignore[call-overload]
    kept_blobs = _scan_blobs(database, int(kept["id"]))  # type: ignore[call-overload]
    only_gone = gone_blobs - kept_blobs
    assert only_gone and all(storage.exists(s) for s in gone_blobs | kept_blobs)
    assert client.delete(f"/api/v1/scans/{gone['id']}", headers=curator.headers).status_code == 204
    for sha in gone_blobs | kept_blobs:
        _age(storage, sha)

    with database.session_factory() as session:
        dry = collect_garbage(session, storage, min_age_s=DAY, dry_run=True)
        assert dry.deleted >= len(only_gone)
        assert all(storage.exists(s) for s in only_gone)  # a dry run deletes nothing
        done = collect_garbage(session, storage, min_age_s=DAY)
    assert done.deleted == dry.deleted and done.deleted_bytes > 0
    assert not any(storage.exists(s) for s in only_gone)
    assert all(storage.exists(s) for s in kept_blobs)
    r = client.get(f"/api/v1/scans/{kept['id']}/layers/IRZ.png", headers=curator.headers)
    assert r.status_code == 200 and r.content.startswith(b"\x89PNG")


def test_young_unreferenced_blobs_are_kept(client: TestClient, database: Database) -> None:
    storage: Storage = client.app.state.storage  # type: ignore[attr-defined]
    sha = storage.put_bytes(np.random.default_rng().bytes(64)).sha256  # an ingest not recorded yet
    with database.session_factory() as session:
        assert collect_garbage(session, storage, min_age_s=DAY).young >= 1
        assert storage.exists(sha)
        _age(storage, sha)
        collect_garbage(session, storage, min_age_s=DAY)
    assert not storage.exists(sha)


def test_storing_an_existing_blob_again_makes_it_young(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    sha = storage.put_bytes(b"same content").sha256
    _age(storage, sha)
    storage.put_bytes(b"same content")  # e.g. the same scan uploaded again
    assert time.time() - storage.path(sha).stat().st_mtime < 60
    assert storage.remove_unreferenced(set(), min_age_s=DAY).young == 1


def test_validation_probabilities_count_only_while_the_train_job_runs(
    database: Database,
) -> None:
    probs, weights = "a" * 64, "b" * 64
    with database.session_factory() as session:
        parent = Job(type=JobType.train, status=JobStatus.running, payload={})
        session.add(parent)
        session.flush()
        member = Job(
            type=JobType.train,
            status=JobStatus.succeeded,
            payload={},
            parent_id=parent.id,
            result={"val_probs_sha256": probs, "weights_sha256": weights},
        )
        session.add(member)
        session.commit()
        assert {probs, weights} <= referenced_blobs(session)
        parent.status = JobStatus.succeeded  # joined: nothing reads them any more
        session.commit()
        refs = referenced_blobs(session)
        assert weights in refs and probs not in refs
        session.delete(member)
        session.delete(parent)
        session.commit()


def _gc(data_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SPHERELABEL_DATA_DIR": str(data_dir)}
    env.pop("SPHERELABEL_DATABASE_URL", None)
    return subprocess.run(
        [sys.executable, "-m", "app.main", "storage", "gc", *args],
        capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def test_cli_refuses_what_looks_like_the_wrong_database(tmp_path: Path) -> None:
    data = tmp_path / "data"
    r = _gc(data)
    assert r.returncode == 2 and "no SphereLabel database" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (data / "spherelabel.db").exists()  # not created by the attempt

    db = Database.from_settings(Settings(_env_file=None, data_dir=data))  # type: ignore[call-arg]
    upgrade(db.engine)
    db.dispose()
    storage = Storage(data)
    sha = storage.put_bytes(b"orphan").sha256
    _age(storage, sha)
    r = _gc(data)
    assert r.returncode == 2 and "refers to no blob" in r.stderr and storage.exists(sha)
    r = _gc(data, "--min-age-h", "-1")
    assert r.returncode == 2 and "--min-age-h" in r.stderr
    r = _gc(data, "--dry-run", "--allow-empty")
    assert r.returncode == 0 and "would delete 1 unreferenced" in r.stdout and storage.exists(sha)
    r = _gc(data, "--allow-empty")
    assert r.returncode == 0 and "deleted 1 unreferenced" in r.stdout, r.stderr
    assert not storage.exists(sha)


def test_a_database_without_the_schema_is_refused(tmp_path: Path) -> None:
    db = Database.from_settings(
        Settings(_env_file=None, data_dir=tmp_path, database_url=f"sqlite:///{tmp_path}/x.db")  # type: ignore[call-arg]
    )
    try:
        with db.session_factory() as session, pytest.raises(ConfigError, match="no SphereLabel"):
            collect_garbage(session, Storage(tmp_path), min_age_s=0)
    finally:
        db.dispose()
