"""Predictions: one model version's pseudo-label and uncertainty maps for one scan.

Workers call ``record_prediction``; the server finds the prediction a layer or an accept request
means (the active model's unless a version is named, else the newest).
"""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from spherelabel.projected import WINNER

from ..db import Artefact, ModelStatus, ModelVersion, Prediction, Scan
from ..db.session import begin_write
from ..errors import NotFound
from ..storage import Storage
from . import artefacts as artefacts_service

PREDICTION_LAYERS = ("pseudo_label", "confidence", "entropy", "expected_entropy", "mutual_info")
"""Names of a prediction's maps: (H, W) uint8 pseudo-label, the rest (H, W) float32."""


def record_prediction(
    session: Session,
    storage: Storage,
    *,
    scan_id: int,
    model_version_id: int,
    maps: dict[str, np.ndarray],
    stats: dict[str, object] | None = None,
) -> Prediction:
    """Store ``maps`` (names from PREDICTION_LAYERS; pseudo_label and mutual_info required) as the
    prediction of ``model_version_id`` on ``scan_id``, replacing an earlier one of that pair."""
    missing = {"pseudo_label", "mutual_info"} - set(maps)
    unknown = set(maps) - set(PREDICTION_LAYERS)
    if missing or unknown:
        raise ValueError(f"prediction maps: missing {sorted(missing)}, unknown {sorted(unknown)}")
    scan = session.get(Scan, scan_id)
    if scan is None:
        raise NotFound(f"scan {scan_id} does not exist")
    arts = artefacts_service.scan_artefacts(session, scan_id=scan_id)
    shape = maps["pseudo_label"].shape
    valid = artefacts_service.valid_mask(storage, arts.get(WINNER), (shape[0], shape[1]))
    mi = np.asarray(maps["mutual_info"], dtype=np.float64)
    mean_mi = float(np.nanmean(mi[valid])) if valid.any() else 0.0
    blobs = {name: storage.put_array(np.asarray(a)) for name, a in maps.items()}
    begin_write(session)
    session.execute(
        sa.delete(Prediction).where(
            Prediction.scan_id == scan_id, Prediction.model_version_id == model_version_id
        )
    )
    pred = Prediction(
        scan_id=scan_id,
        model_version_id=model_version_id,
        mean_uncertainty=mean_mi,
        stats=stats or {},
    )
    session.add(pred)
    session.flush()
    for name, blob in blobs.items():
        arr = maps[name]
        session.add(
            Artefact(
                scan_id=scan_id,
                prediction_id=pred.id,
                name=name,
                kind="npy",
                sha256=blob.sha256,
                size=blob.size,
                dtype=str(arr.dtype),
                shape=list(arr.shape),
                meta={},
            )
        )
    session.execute(sa.update(Scan).where(Scan.id == scan_id).values(mean_uncertainty=mean_mi))
    session.commit()
    return pred


def find_prediction(
    session: Session, *, scan: Scan, model_version_id: int | None = None
) -> Prediction:
    """The named model version's prediction, else the active model's, else the newest one."""
    q = sa.select(Prediction).where(Prediction.scan_id == scan.id)
    if model_version_id is not None:
        pred = session.scalar(q.where(Prediction.model_version_id == model_version_id))
        if pred is None:
            raise NotFound(f"model version {model_version_id} has no prediction for scan {scan.id}")
        return pred
    active = session.scalar(
        q.join(ModelVersion, ModelVersion.id == Prediction.model_version_id).where(
            ModelVersion.status == ModelStatus.active
        )
    )
    if active is not None:
        return active
    newest = session.scalar(q.order_by(Prediction.id.desc()).limit(1))
    if newest is None:
        raise NotFound(f"scan {scan.id} has no prediction yet (run a predict job)")
    return newest


def prediction_map(
    session: Session, storage: Storage, *, prediction: Prediction, name: str
) -> np.ndarray:
    art = artefacts_service.prediction_artefacts(session, prediction_id=prediction.id).get(name)
    if art is None:
        raise NotFound(f"prediction {prediction.id} has no {name} map")
    return storage.load_array(art.sha256)
