"""CLI of the server: ``spherelabel serve``, ``spherelabel users …``, ``spherelabel db …`` and
``spherelabel bench api``. FastAPI, uvicorn and SQLAlchemy are imported inside the handlers."""

from __future__ import annotations

import argparse
import getpass
import secrets
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from spherelabel.errors import ConfigError, SphereLabelError

ROLES = ("annotator", "curator", "admin")
VIEWER_FOLDERS_POLL_S = 2.0


def register(sub: argparse._SubParsersAction[Any]) -> None:
    serve = sub.add_parser("serve", help="run the API server (uvicorn) under /api/v1")
    serve.add_argument("--host", default="127.0.0.1", help="interface (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    serve.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    serve.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    serve.set_defaults(func=_serve)

    users = sub.add_parser("users", help="manage accounts (annotator, curator, admin)")
    users_sub = users.add_subparsers(dest="users_command", required=True)
    add = users_sub.add_parser("add", help="create an account")
    add.add_argument("name", help="user name ([A-Za-z0-9_.@-], up to 64)")
    add.add_argument("--role", required=True, choices=ROLES)
    add.add_argument(
        "--password", help="password (8+ characters); default: asked, or generated and printed"
    )
    add.set_defaults(func=_users_add)
    lst = users_sub.add_parser("list", help="list accounts")
    lst.set_defaults(func=_users_list)
    token = users_sub.add_parser("token", help="create a long-lived API token for batch use")
    token.add_argument("name", help="the user")
    token.add_argument("--label", default="cli", help="what the token is for")
    token.add_argument("--days", type=int, default=None, help="expiry (default: never)")
    token.set_defaults(func=_users_token)

    db = sub.add_parser("db", help="database schema (Alembic migrations)")
    db_sub = db.add_subparsers(dest="db_command", required=True)
    up = db_sub.add_parser("upgrade", help="apply migrations (also done when the server starts)")
    up.add_argument("--revision", default="head")
    up.set_defaults(func=_db_upgrade)
    cur = db_sub.add_parser("current", help="print the database's migration revision")
    cur.set_defaults(func=_db_current)

    storage = sub.add_parser("storage", help="the data dir's blob store")
    storage_sub = storage.add_subparsers(dest="storage_command", required=True)
    gc = storage_sub.add_parser(
        "gc",
        help="delete blobs no row refers to any more (deleted scans, finished trainings' "
        "validation probabilities)",
    )
    gc.add_argument(
        "--min-age-h",
        type=float,
        default=24.0,
        help="keep younger blobs: a running ingest or job may not have recorded them yet",
    )
    gc.add_argument(
        "--temp-min-age-h",
        type=float,
        default=None,
        help="also delete temp files and folders (data_dir/tmp) that killed uploads and jobs left, "
        "untouched this long and held by no live process (default: SPHERELABEL_TEMP_MAX_AGE_H, 6)",
    )
    gc.add_argument("--dry-run", action="store_true", help="count what would go, delete nothing")
    gc.add_argument(
        "--allow-empty",
        action="store_true",
        help="go on when the database refers to no blob at all (else refused: wrong URL?)",
    )
    gc.set_defaults(func=_storage_gc)

    vf = sub.add_parser(
        "viewer-folders",
        help="write a project's scans, current masks and predictions as the 3D viewer's folders",
        description="Links each ready scan's stored artefacts and source file (no second "
        "projection) into OUT/data, writes OUT/masks and OUT/predictions (the active model "
        "version); then run `spherelabel viewer --data OUT/data --masks OUT/masks "
        "--predictions OUT/predictions`. A snapshot: run it again to refresh.",
    )
    vf.add_argument("--project", required=True, help="project name or id")
    vf.add_argument("--out", required=True, type=Path, help="folder to write")
    vf.add_argument(
        "--wait-s",
        type=float,
        default=0.0,
        help="wait up to this long for the database and the project to exist (compose starts "
        "the viewer before anyone made the project); 0 = fail at once",
    )
    vf.set_defaults(func=_viewer_folders)


def register_bench(bench_sub: argparse._SubParsersAction[Any]) -> None:
    api = bench_sub.add_parser(
        "api", help="concurrent simulated annotators against a real uvicorn (SQLite, PostgreSQL)"
    )
    api.add_argument("--json", dest="json_path", default=None, help="write results here")
    api.add_argument("--seconds", type=float, default=60.0, help="load duration per database")
    api.add_argument("--users", type=int, default=20, help="concurrent simulated annotators")
    api.add_argument("--scans", type=int, default=5, help="scans they share (conflicts happen)")
    api.add_argument("--server-workers", type=int, default=2, help="uvicorn worker processes")
    api.add_argument(
        "--think-ms", type=float, default=500.0, help="mean pause between actions (±50 %%)"
    )
    api.add_argument(
        "--databases", default="sqlite,postgresql", help="comma list of sqlite, postgresql"
    )
    api.add_argument(
        "--pg-url",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/test",
        help="PostgreSQL server; a scratch database is created on it and dropped",
    )
    api.set_defaults(func=_bench_api)
    collab = bench_sub.add_parser(
        "collab", help="annotators painting disjoint blocks of one scan at once (merged saves)"
    )
    collab.add_argument("--json", dest="json_path", default=None, help="write results here")
    collab.add_argument("--seconds", type=float, default=60.0, help="load duration per database")
    collab.add_argument("--users", type=int, default=20, help="annotators on the one scan")
    collab.add_argument("--server-workers", type=int, default=2, help="uvicorn worker processes")
    collab.add_argument(
        "--think-ms", type=float, default=1000.0, help="mean pause between strokes (±50 %%)"
    )
    collab.add_argument(
        "--refresh-every", type=int, default=5, help="reload the whole mask every N strokes"
    )
    collab.add_argument(
        "--databases", default="sqlite,postgresql", help="comma list of sqlite, postgresql"
    )
    collab.add_argument(
        "--pg-url",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/test",
        help="PostgreSQL server; a scratch database is created on it and dropped",
    )
    collab.set_defaults(func=_bench_collab)


@contextmanager
def _database() -> Iterator[Any]:
    from server.db.migrate import upgrade
    from server.db.session import Database
    from server.settings import get_settings

    db = Database.from_settings(get_settings())
    try:
        upgrade(db.engine)
        yield db
    finally:
        db.dispose()


def _api_errors(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Service errors (409 name taken, 404 …) become one-line CLI errors (exit 2)."""

    def run(args: argparse.Namespace) -> int:
        from server.errors import ApiError

        try:
            return fn(args)
        except ApiError as exc:
            raise SphereLabelError(exc.detail) from None

    return run


def _viewer_folders(args: argparse.Namespace) -> int:
    from server.settings import get_settings
    from server.viewer_folders import ProjectMissing, write_viewer_folders

    deadline, told = time.monotonic() + args.wait_s, False
    while True:
        try:
            names = write_viewer_folders(get_settings(), args.project, args.out)
            break
        except ProjectMissing as exc:
            if time.monotonic() + VIEWER_FOLDERS_POLL_S > deadline:
                raise
            if not told:  # once, not every poll: compose may wait for hours
                print(f"waiting up to {args.wait_s:g} s: {exc}", file=sys.stderr, flush=True)
                told = True
            time.sleep(VIEWER_FOLDERS_POLL_S)
    print(f"{len(names)} scan(s) under {args.out}: {', '.join(names) or 'none ready yet'}")
    return 0


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    uvicorn.run(
        "server.app:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        log_level=args.log_level,
    )
    return 0


def _password(given: str | None) -> tuple[str, bool]:
    """(password, generated?)."""
    if given is not None:
        return given, False
    if sys.stdin.isatty():
        first = getpass.getpass("password: ")
        if first != getpass.getpass("again: "):
            raise ConfigError("the passwords differ")
        return first, False
    return secrets.token_urlsafe(15), True


@_api_errors
def _users_add(args: argparse.Namespace) -> int:
    from pydantic import TypeAdapter, ValidationError

    from server.db import Role
    from server.schemas.users import Password, UserName
    from server.services import users as service

    password, generated = _password(args.password)
    try:
        TypeAdapter(UserName).validate_python(args.name)
        TypeAdapter(Password).validate_python(password)
    except ValidationError as exc:
        raise ConfigError(
            exc.errors()[0]["msg"], hint="names: [A-Za-z0-9_.@-]; passwords: 8+"
        ) from None
    with _database() as db, db.session_factory() as session:
        user = service.create_user(session, name=args.name, role=Role(args.role), password=password)
    print(f"created {user.role.value} {user.name!r} (id {user.id})")
    if generated:
        print(f"password: {password}")
    return 0


def _users_list(args: argparse.Namespace) -> int:
    from server.services import users as service

    with _database() as db, db.session_factory() as session:
        for u in service.list_users(session):
            state = "" if u.active else " (deactivated)"
            print(f"{u.id}\t{u.name}\t{u.role.value}{state}")
    return 0


@_api_errors
def _users_token(args: argparse.Namespace) -> int:
    import sqlalchemy as sa

    from server.db import User
    from server.services import users as service
    from server.settings import get_settings

    settings = get_settings()
    with _database() as db, db.session_factory() as session:
        user = session.scalar(sa.select(User).where(User.name == args.name))
        if user is None:
            raise ConfigError(f"no user named {args.name!r}", hint="spherelabel users list")
        token, _ = service.create_api_token(
            session, settings, user=user, name=args.label, expires_days=args.days
        )
    print(token)
    return 0


def _db_upgrade(args: argparse.Namespace) -> int:
    from server.db.migrate import current_revision, upgrade
    from server.db.session import Database
    from server.settings import get_settings

    db = Database.from_settings(get_settings())
    try:
        upgrade(db.engine, args.revision)
        print(f"database at revision {current_revision(db.engine)}")
    finally:
        db.dispose()
    return 0


def _storage_gc(args: argparse.Namespace) -> int:
    from server.db.session import Database
    from server.services.blob_refs import collect_garbage
    from server.settings import get_settings
    from server.storage import Storage

    if args.min_age_h < 0 or (args.temp_min_age_h is not None and args.temp_min_age_h < 0):
        raise ConfigError("--min-age-h and --temp-min-age-h must be >= 0")
    settings = get_settings()
    temp_age_h = settings.temp_max_age_h if args.temp_min_age_h is None else args.temp_min_age_h
    if settings.database_missing:
        raise ConfigError("no SphereLabel database in the data dir", path=settings.data_dir)
    db = Database.from_settings(settings)
    storage = Storage(settings.data_dir)
    try:
        with db.session_factory() as session:
            done = collect_garbage(
                session,
                storage,
                min_age_s=args.min_age_h * 3600,
                dry_run=args.dry_run,
                allow_empty=args.allow_empty,
            )
    finally:
        db.dispose()
    swept = storage.sweep_temp(min_age_s=temp_age_h * 3600, dry_run=args.dry_run)
    verb = "would delete" if args.dry_run else "deleted"
    print(
        f"{done.blobs} blobs ({done.blob_bytes / 2**20:.1f} MiB): {verb} {done.deleted} "
        f"unreferenced ({done.deleted_bytes / 2**20:.1f} MiB); kept {done.young} unreferenced "
        f"younger than {args.min_age_h:g} h"
    )
    print(
        f"temp: {verb} {swept.deleted} left-over entries ({swept.deleted_bytes / 2**20:.1f} MiB); "
        f"kept {swept.live} in use and {swept.young} younger than {temp_age_h:g} h"
    )
    return 0


def _db_current(args: argparse.Namespace) -> int:
    from server.db.migrate import current_revision
    from server.db.session import Database
    from server.settings import get_settings

    db = Database.from_settings(get_settings())
    try:
        print(current_revision(db.engine) or "empty (run `spherelabel db upgrade`)")
    finally:
        db.dispose()
    return 0


def _bench_collab(args: argparse.Namespace) -> int:
    from server.bench_collab import run_collab_benchmark

    return run_collab_benchmark(
        seconds=args.seconds,
        users=args.users,
        think_ms=args.think_ms,
        refresh_every=max(1, args.refresh_every),
        databases=[d.strip() for d in args.databases.split(",") if d.strip()],
        pg_url=args.pg_url,
        json_path=args.json_path,
        server_workers=args.server_workers,
    )


def _bench_api(args: argparse.Namespace) -> int:
    from server.bench import run_api_benchmark

    return run_api_benchmark(
        seconds=args.seconds,
        users=args.users,
        scans=args.scans,
        think_ms=args.think_ms,
        databases=[d.strip() for d in args.databases.split(",") if d.strip()],
        pg_url=args.pg_url,
        json_path=args.json_path,
        server_workers=args.server_workers,
    )
