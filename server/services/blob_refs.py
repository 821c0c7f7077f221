"""Which blobs the database refers to, and removing the others (``spherelabel storage gc``).

A blob is referenced when a 64-hex-digit string naming it appears in a ``*sha256`` column or
anywhere inside a JSON column of any table (artefacts, scan sources, label masks, model members'
weights, job payloads and results such as export files). One exception: the validation
probabilities an ensemble member stores (``val_probs_sha256`` in its job's result) are read only
by the join of its train job, so they count only while that train job is unfinished.
"""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session, aliased

from spherelabel.errors import ConfigError

from ..db import Base, Job, JobStatus
from ..db.migrate import current_revision
from ..storage import BLOB_NAME, Collected, Storage

JOIN_ONLY_KEYS = frozenset({"val_probs_sha256"})
"""JSON keys whose blob is needed only until the train job that owns the member is finished."""


def _walk(value: Any, out: set[str], *, skip: frozenset[str]) -> None:
    if isinstance(value, str):
        if BLOB_NAME.match(value):
            out.add(value)
    elif isinstance(value, dict):
        for key, item in value.items():
            if key not in skip:
                _walk(item, out, skip=skip)
    elif isinstance(value, list | tuple):
        for item in value:
            _walk(item, out, skip=skip)


def referenced_blobs(session: Session) -> set[str]:
    """Every blob name the database refers to (module docstring)."""
    out: set[str] = set()
    for table in Base.metadata.sorted_tables:
        cols = [
            c
            for c in table.columns
            if isinstance(c.type, sa.JSON)
            or (isinstance(c.type, sa.String) and c.name.endswith("sha256"))
        ]
        if not cols:
            continue
        for row in session.execute(sa.select(*cols)).yield_per(500):
            for value in row:
                _walk(value, out, skip=JOIN_ONLY_KEYS)
    parent = aliased(Job)
    pending = (
        sa.select(Job.result)
        .join(parent, Job.parent_id == parent.id)
        .where(parent.status.in_([JobStatus.queued, JobStatus.running]))
    )
    for (result,) in session.execute(pending):
        for key in JOIN_ONLY_KEYS:
            _walk((result or {}).get(key), out, skip=frozenset())
    return out


def collect_garbage(
    session: Session,
    storage: Storage,
    *,
    min_age_s: float,
    dry_run: bool = False,
    allow_empty: bool = False,
) -> Collected:
    """Delete the blobs nothing refers to that are older than ``min_age_s`` (the age protects
    files a running ingest or job has stored but not yet recorded).

    ConfigError, before anything is deleted, when the database has no SphereLabel schema, or
    refers to no blob at all while blobs exist (``allow_empty`` to go on): both are what a wrong
    database URL for this data dir looks like, and would delete every blob."""
    if current_revision(session.get_bind()) is None:  # type: ignore[arg-type]
        raise ConfigError("the database has no SphereLabel schema", hint="is the URL right?")
    referenced = referenced_blobs(session)
    session.commit()  # end the read before the (possibly long) sweep
    if not referenced and not allow_empty and any(storage.blob_dir.glob("??/*")):
        raise ConfigError(
            "the database refers to no blob, yet the data dir holds some",
            path=storage.root,
            hint="is this data dir's database URL set? --allow-empty deletes them all",
        )
    return storage.remove_unreferenced(referenced, min_age_s=min_age_s, dry_run=dry_run)
