"""Settings from SPHERELABEL_* / .env (never at import), migrations in step with the models,
and the ``spherelabel serve | users | db`` commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from server.db import Base, utcnow
from server.db.migrate import alembic_config, current_revision, upgrade
from server.db.session import create_db_engine
from server.settings import Settings

from .conftest import BACKENDS, fresh_database

HEAD = "0004"


def test_settings_come_from_prefixed_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("SPHERELABEL_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("SPHERELABEL_CORS_ORIGINS", "http://a.example, http://b.example")
    monkeypatch.setenv("SPHERELABEL_MAX_UPLOAD_BYTES", "1234")
    s = Settings(_env_file=None)  # type: ignore[call-arg]
    assert s.data_dir == tmp_path / "d"
    assert s.cors_origins == ["http://a.example", "http://b.example"]
    assert s.max_upload_bytes == 1234
    assert s.sqlalchemy_url == f"sqlite:///{(tmp_path / 'd' / 'spherelabel.db').resolve()}"
    assert s.huey_url.endswith("/d/queue.db")


def test_settings_read_a_dotenv_file(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    (tmp_path / ".env").write_text("SPHERELABEL_IMPORT_DIR=/srv/scans\nSPHERELABEL_SECRET_KEY=k\n")
    monkeypatch.chdir(tmp_path)
    s = Settings()  # type: ignore[call-arg]
    assert s.import_dir == Path("/srv/scans") and s.secret_bytes() == b"k"


def test_generated_secret_is_kept(tmp_path: Path) -> None:
    s = Settings(_env_file=None, data_dir=tmp_path)  # type: ignore[call-arg]
    key = s.secret_bytes()
    assert len(key) > 40 and Settings(_env_file=None, data_dir=tmp_path).secret_bytes() == key  # type: ignore[call-arg]
    assert (tmp_path / "secret_key").stat().st_mode & 0o077 == 0


def test_importing_the_server_creates_nothing(tmp_path: Path) -> None:
    code = "import server.app, server.cli, server.deps, server.db.session, workers.ingest"
    env = {**os.environ, "SPHERELABEL_DATA_DIR": str(tmp_path / "never")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=tmp_path)
    assert not (tmp_path / "never").exists() and not (tmp_path / "data").exists()


def test_server_never_imports_torch_or_models() -> None:
    code = (
        "import sys, server.app, server.cli, workers.ingest; "
        "from server.app import create_app; "
        "print(','.join(m for m in ('torch', 'models') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("kind", BACKENDS)
def test_migrations_match_the_models(kind: str, tmp_path: Path) -> None:
    with fresh_database(kind, tmp_path) as url:
        engine = create_db_engine(url)
        try:
            upgrade(engine)
            upgrade(engine)  # idempotent
            assert current_revision(engine) == HEAD
            with engine.connect() as conn:
                diff = compare_metadata(
                    MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata
                )
            assert diff == []
            names = set(sa.inspect(engine).get_table_names())
            assert set(Base.metadata.tables) <= names
        finally:
            engine.dispose()


def _insert_project(conn: sa.Connection) -> None:
    """Project 1 'p' with the columns every revision has."""
    conn.execute(sa.text(
        "INSERT INTO projects (id, name, description, class_schema, grid, features, "
        "maps, created_at) VALUES (1, 'p', '', '{}', '{}', '{}', '{}', :t)"
    ), {"t": utcnow()})  # fmt: skip


@pytest.mark.parametrize("kind", BACKENDS)
def test_migration_0002_keeps_rows_and_job_history(kind: str, tmp_path: Path) -> None:
    """0001 with data -> 0002: rows survive the (batch) table copy, a deleted scan's job stays
    with scan_id NULL, the guideline column exists; and 0002 downgrades."""
    with fresh_database(kind, tmp_path) as url:
        engine = create_db_engine(url)
        try:
            upgrade(engine, "0001")
            with engine.begin() as conn:
                _insert_project(conn)
                conn.execute(sa.text(
                    "INSERT INTO scans (id, project_id, name, source_name, source_format, "
                    "source_sha256, source_bytes, source_index, status, stats, head_version, "
                    "labelled_fraction, verified_fraction, created_at) VALUES (1, 1, 's', 's.ply',"
                    " 'ply', :sha, 1, 0, 'ready', '{}', 0, 0, 0, :t)"
                ), {"sha": "0" * 64, "t": utcnow()})  # fmt: skip
                conn.execute(sa.text(
                    "INSERT INTO jobs (id, type, status, payload, progress, message, log, result,"
                    " project_id, scan_id, cancel_requested, attempts, created_at) VALUES (7, "
                    "'ingest', 'succeeded', '{}', 1, '', '', '{}', 1, 1, false, 1, :t)"
                ), {"t": utcnow()})  # fmt: skip
            upgrade(engine, "0002")
            with engine.begin() as conn:
                conn.execute(sa.text("DELETE FROM scans WHERE id = 1"))
                row = conn.execute(sa.text("SELECT scan_id, parent_id FROM jobs WHERE id = 7"))
                assert row.one() == (None, None)
                assert conn.execute(sa.text("SELECT guideline FROM projects")).scalar() is None
            command.downgrade(alembic_config(engine), "0001")
            assert current_revision(engine) == "0001"
            upgrade(engine)
            assert current_revision(engine) == HEAD
        finally:
            engine.dispose()


@pytest.mark.parametrize("kind", BACKENDS)
def test_migration_0003_gives_existing_projects_the_papers_review_map(
    kind: str, tmp_path: Path
) -> None:
    with fresh_database(kind, tmp_path) as url:
        engine = create_db_engine(url)
        try:
            upgrade(engine, "0002")
            with engine.begin() as conn:
                _insert_project(conn)
            upgrade(engine, "0003")
            with engine.begin() as conn:
                got = conn.execute(sa.text("SELECT name, review_map FROM projects")).one()
                assert tuple(got) == ("p", "mutual_info")
            command.downgrade(alembic_config(engine), "0002")
            with engine.connect() as conn:
                assert conn.execute(sa.text("SELECT name FROM projects")).scalar() == "p"
        finally:
            engine.dispose()


@pytest.mark.parametrize("kind", BACKENDS)
def test_migration_0004_makes_existing_users_members_of_existing_projects(
    kind: str, tmp_path: Path
) -> None:
    """0003 with users and projects -> 0004: everyone is a member of everything with their
    global role (admins as curators), so nothing breaks on upgrade; and 0004 downgrades."""
    with fresh_database(kind, tmp_path) as url:
        engine = create_db_engine(url)
        try:
            upgrade(engine, "0003")
            with engine.begin() as conn:
                _insert_project(conn)
                conn.execute(sa.text(
                    "INSERT INTO projects (id, name, description, class_schema, grid, features, "
                    "maps, created_at, review_map) VALUES (2, 'q', '', '{}', '{}', '{}', '{}', :t,"
                    " 'entropy')"
                ), {"t": utcnow()})  # fmt: skip
                for uid, name, role in [(1, "ana", "annotator"), (2, "cy", "curator"),
                                        (3, "root", "admin")]:  # fmt: skip
                    conn.execute(sa.text(
                        "INSERT INTO users (id, name, role, active, created_at) VALUES "
                        "(:id, :name, :role, true, :t)"
                    ), {"id": uid, "name": name, "role": role, "t": utcnow()})  # fmt: skip
            upgrade(engine, "0004")
            with engine.begin() as conn:
                rows = conn.execute(sa.text(
                    "SELECT project_id, user_id, role FROM project_members "
                    "ORDER BY project_id, user_id"
                )).all()  # fmt: skip
                roles = {1: "annotator", 2: "curator", 3: "curator"}
                assert [tuple(r) for r in rows] == [(p, u, roles[u]) for p in (1, 2) for u in roles]
                stamp = conn.execute(sa.text("SELECT created_at FROM project_members")).first()
                assert stamp is not None and stamp[0] is not None
                with pytest.raises(sa.exc.IntegrityError):  # one membership per user and project
                    conn.execute(sa.text(
                        "INSERT INTO project_members (project_id, user_id, role, created_at) "
                        "VALUES (1, 1, 'curator', :t)"
                    ), {"t": utcnow()})  # fmt: skip
            with engine.begin() as conn:
                conn.execute(sa.text("DELETE FROM projects WHERE id = 2"))  # cascades
                left = conn.execute(sa.text("SELECT count(*) FROM project_members")).scalar()
                assert left == 3
            command.downgrade(alembic_config(engine), "0003")
            assert "project_members" not in sa.inspect(engine).get_table_names()
            upgrade(engine)
            assert current_revision(engine) == HEAD
        finally:
            engine.dispose()


def run_cli(*args: str, data: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SPHERELABEL_DATA_DIR": str(data)}
    env.pop("SPHERELABEL_DATABASE_URL", None)
    return subprocess.run(
        [sys.executable, "-m", "app.main", *args],
        capture_output=True,
        text=True,
        env=env,
        stdin=subprocess.DEVNULL,
        cwd=data.parent,
    )


@pytest.mark.slow
def test_cli_db_and_users(tmp_path: Path) -> None:
    data = tmp_path / "data"
    up = run_cli("db", "upgrade", data=data)
    assert up.returncode == 0 and HEAD in up.stdout
    made = run_cli("users", "add", "ana", "--role", "curator", data=data)
    assert made.returncode == 0 and "password:" in made.stdout  # generated and shown once
    again = run_cli(
        "users", "add", "ana", "--role", "curator", "--password", "long enough", data=data
    )
    assert (
        again.returncode == 2 and "exists" in again.stderr and len(again.stderr.splitlines()) == 1
    )
    short = run_cli("users", "add", "bob", "--role", "admin", "--password", "short", data=data)
    assert short.returncode == 2
    bad_role = run_cli("users", "add", "bob", "--role", "boss", data=data)
    assert bad_role.returncode == 2
    listed = run_cli("users", "list", data=data)
    assert "ana\tcurator" in listed.stdout
    token = run_cli("users", "token", "ana", data=data)
    assert token.returncode == 0 and token.stdout.startswith("slt_")
    assert run_cli("users", "token", "ghost", data=data).returncode == 2
    assert run_cli("serve", "--help", data=data).returncode == 0
    assert run_cli("bench", "api", "--help", data=data).returncode == 0
