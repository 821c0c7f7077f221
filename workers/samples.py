"""Scans as the models package wants them, read from the database and the blob storage.

A scan's feature cube, manifest and winner map are the artefacts its ingest stored; its labels
are a label version's mask. Training uses the newest human version of each scan
(``server.services.human_labels``); all its labelled pixels are a person's (verified) labels and
get full weight. Optionally the pixels nobody labelled are filled with a model version's
pseudo-labels, which the loss weighs down by their confidence.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from models.dataset import ScanSample
from server.db import Prediction, Scan, ScanStatus
from server.services import artefacts as artefacts_service
from server.services import labels as labels_service
from server.services import predictions as predictions_service
from server.storage import Storage
from spherelabel.projected import CUBE, MANIFEST, WINNER
from spherelabel.scan import UNLABELLED

from .jobrun import JobFailed


def load_sample(session: Session, storage: Storage, scan: Scan) -> ScanSample:
    """The scan's cube (memory-mapped), channel names, grid and Void map; no labels yet."""
    if scan.status is not ScanStatus.ready:
        raise JobFailed(f"scan {scan.id} ({scan.name}) is {scan.status.value}, not ready")
    arts = artefacts_service.scan_artefacts(session, scan_id=scan.id)
    missing = [n for n in (CUBE, MANIFEST, WINNER) if n not in arts]
    if missing:
        raise JobFailed(f"scan {scan.id} lacks its {', '.join(missing)}: ingest it again")
    manifest: dict[str, Any] = json.loads(storage.read_bytes(arts[MANIFEST].sha256))
    cube = storage.load_array(arts[CUBE].sha256)
    winner = storage.load_array(arts[WINNER].sha256)
    return ScanSample(
        name=scan.name,
        cube=cube,
        channels=list(manifest["channels"]),
        void=np.asarray(winner) < 0,
        grid=dict(manifest.get("grid", {})),
        manifest=manifest,
    )


def labelled_sample(
    session: Session,
    storage: Storage,
    scan: Scan,
    *,
    label_version: int,
    pseudo_model_id: int | None = None,
) -> ScanSample:
    """``load_sample`` with the mask of ``label_version`` as labels (255 = not labelled).

    With ``pseudo_model_id``, unlabelled pixels take that model version's pseudo-label and its
    confidence (``verified`` marks the human pixels), if it has a prediction for the scan.
    """
    sample = load_sample(session, storage, scan)
    row = labels_service.get_version(session, scan_id=scan.id, version=label_version)
    mask = labels_service.load_mask(storage, row)
    if mask.shape != sample.shape:
        raise JobFailed(f"scan {scan.id}: label version {label_version} does not fit the grid")
    sample.labels = mask
    if pseudo_model_id is None:
        return sample
    pred = session.scalar(
        sa.select(Prediction).where(
            Prediction.scan_id == scan.id, Prediction.model_version_id == pseudo_model_id
        )
    )
    if pred is None:
        return sample
    pseudo = predictions_service.prediction_map(
        session, storage, prediction=pred, name="pseudo_label"
    )
    confidence = predictions_service.prediction_map(
        session, storage, prediction=pred, name="confidence"
    )
    human = mask != UNLABELLED
    sample.labels = np.where(human, mask, np.asarray(pseudo)).astype(np.uint8)
    sample.verified = human
    sample.confidence = np.where(human, 1.0, np.asarray(confidence)).astype(np.float32)
    return sample


def project_scans(
    session: Session, project_id: int, scan_ids: list[int] | None = None
) -> tuple[list[Scan], list[int]]:
    """(ready scans of the project, requested ids that no longer exist or are not ready)."""
    q = sa.select(Scan).where(Scan.project_id == project_id).order_by(Scan.id)
    if scan_ids:
        q = q.where(Scan.id.in_(scan_ids))
    scans = list(session.scalars(q))
    ready = [s for s in scans if s.status is ScanStatus.ready]
    missing = sorted(set(scan_ids or []) - {s.id for s in ready})
    return ready, missing
