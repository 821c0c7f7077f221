"""Artefacts: the stored arrays and images of a scan (or of one prediction), by name."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db import Artefact
from ..storage import Storage

KIND_BY_SUFFIX = {".npy": "npy", ".png": "png", ".json": "json"}


def scan_artefacts(session: Session, *, scan_id: int) -> dict[str, Artefact]:
    """Scan-level artefacts (not those of predictions) by name."""
    rows = session.scalars(
        sa.select(Artefact).where(Artefact.scan_id == scan_id, Artefact.prediction_id.is_(None))
    )
    return {a.name: a for a in rows}


def scan_blobs(session: Session, *, scan_id: int) -> dict[str, str]:
    """Scan-level artefact name -> blob SHA-256: two columns, no row objects (the hot paths of
    layers and labels need nothing else)."""
    q = sa.select(Artefact.name, Artefact.sha256).where(
        Artefact.scan_id == scan_id, Artefact.prediction_id.is_(None)
    )
    return {name: sha for name, sha in session.execute(q)}


def prediction_blob(session: Session, *, prediction_id: int, name: str) -> str | None:
    """The blob SHA-256 of one map of a prediction, None if it has no such map."""
    return session.scalar(
        sa.select(Artefact.sha256).where(
            Artefact.prediction_id == prediction_id, Artefact.name == name
        )
    )


def prediction_artefacts(session: Session, *, prediction_id: int) -> dict[str, Artefact]:
    rows = session.scalars(sa.select(Artefact).where(Artefact.prediction_id == prediction_id))
    return {a.name: a for a in rows}


def store_file(
    storage: Storage,
    path: Path,
    *,
    scan_id: int,
    name: str,
    prediction_id: int | None = None,
    meta: dict[str, Any] | None = None,
) -> Artefact:
    """Store ``path`` as a blob and return an (unsaved) Artefact row for it."""
    blob = storage.put_file(path)
    kind = KIND_BY_SUFFIX.get(path.suffix.lower(), "bin")
    dtype = shape = None
    if kind == "npy":
        arr = np.load(storage.path(blob.sha256), mmap_mode="r", allow_pickle=False)
        dtype, shape = str(arr.dtype), list(arr.shape)
    return Artefact(
        scan_id=scan_id,
        prediction_id=prediction_id,
        name=name,
        kind=kind,
        sha256=blob.sha256,
        size=blob.size,
        dtype=dtype,
        shape=shape,
        meta=meta or {},
    )


def store_array(
    storage: Storage,
    array: np.ndarray,
    *,
    scan_id: int,
    name: str,
    prediction_id: int | None = None,
    meta: dict[str, Any] | None = None,
) -> Artefact:
    blob = storage.put_array(array)
    return Artefact(
        scan_id=scan_id,
        prediction_id=prediction_id,
        name=name,
        kind="npy",
        sha256=blob.sha256,
        size=blob.size,
        dtype=str(array.dtype),
        shape=list(array.shape),
        meta=meta or {},
    )


@lru_cache(maxsize=64)
def _valid(winner_path: str) -> np.ndarray:
    valid = np.asarray(np.load(winner_path, mmap_mode="r", allow_pickle=False) >= 0)
    valid.setflags(write=False)
    return valid


def valid_mask(
    storage: Storage, winner: Artefact | str | None, shape: tuple[int, int]
) -> np.ndarray:
    """(H, W) bool, True where a pixel has a point; all True without a winner map.

    ``winner``: the winner.npy artefact or its blob SHA-256."""
    if winner is None:
        return np.ones(shape, dtype=bool)
    sha = winner if isinstance(winner, str) else winner.sha256
    return _valid(str(storage.path(sha)))  # blobs never change: safe to cache
