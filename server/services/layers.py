"""Layers of a scan: stacks, channels, maps, ground truth and prediction maps, as PNG or .npy.

Ingest stores a PNG preview of every stack and channel, served as they are. Everything else is
rendered (or sliced, for .npy) on first request into the storage cache under its ETag: the ETag
derives from the source blob's hash and the renderer version, so a cached file is never stale.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from sqlalchemy.orm import Session

from spherelabel.errors import ConfigError
from spherelabel.maps import FeatureCube
from spherelabel.projected import (
    CUBE,
    DENSITY,
    LABELS,
    MANIFEST,
    RANGE,
    WINNER,
    preview_image,
    preview_names,
)
from spherelabel.render import encode_png, render_labels, render_map, render_uncertainty
from spherelabel.stacks import resolve

from ..db import Scan
from ..errors import NotFound
from ..schemas.layers import LayerRead
from ..storage import Storage
from . import artefacts as artefacts_service
from . import labels as labels_service
from . import predictions as predictions_service
from . import projects as projects_service

RENDER_VERSION = "1"
MAPS = {"density": DENSITY, "range_m": RANGE, "winner": WINNER}
"""Map layer -> artefact: points per pixel, range of the winner (m), winner index (-1 none)."""


@dataclass(frozen=True)
class Served:
    path: Path
    etag: str
    media_type: str


@lru_cache(maxsize=256)
def _manifest(path: str) -> dict[str, Any]:
    manifest: dict[str, Any] = json.loads(Path(path).read_text())
    return manifest


def manifest(storage: Storage, blobs: dict[str, str]) -> dict[str, Any]:
    """The scan's manifest.json; ``blobs``: artefact name -> SHA-256 (``scan_blobs``)."""
    sha = blobs.get(MANIFEST)
    if sha is None:
        raise NotFound("the scan has no feature cube yet")
    return _manifest(str(storage.path(sha)))  # blobs never change: safe to cache


def _etag(*parts: str) -> str:
    return hashlib.sha256(":".join((*parts, RENDER_VERSION)).encode()).hexdigest()[:32]


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def _cached(storage: Storage, key: str, media_type: str, make: Callable[[], bytes]) -> Served:
    suffix = ".png" if media_type == "image/png" else ".npy"
    path = storage.cache_path(key + suffix)
    if not path.is_file():
        path = storage.put_cache(key + suffix, make())
    return Served(path, f'"{key}"', media_type)


def list_layers(session: Session, storage: Storage, *, scan: Scan) -> list[LayerRead]:
    labels_service.require_ready(scan)
    arts = artefacts_service.scan_blobs(session, scan_id=scan.id)
    man = manifest(storage, arts)
    base = f"/api/v1/scans/{scan.id}/layers"
    out = []

    def add(name: str, kind: str, channels: list[str], png: bool = True, npy: bool = True) -> None:
        out.append(
            LayerRead(
                name=name,
                kind=kind,
                channels=channels,
                png=f"{base}/{name}.png" if png else None,
                npy=f"{base}/{name}.npy" if npy else None,
            )
        )

    for name in man["stacks"]:
        add(name, "stack", resolve(name).channels)
    for name in man["channels"]:
        add(name, "channel", [name])
    for name, art in MAPS.items():
        if art in arts:
            add(name, "map", [name], png=name != "winner")
    if LABELS in arts:
        add("ground_truth", "ground_truth", ["class id"])
    try:
        pred = predictions_service.find_prediction(session, scan=scan)
    except NotFound:
        return out
    for name in artefacts_service.prediction_artefacts(session, prediction_id=pred.id):
        add(name, "prediction", [name])
    return out


def _channel_index(man: dict[str, Any], names: list[str]) -> list[int]:
    return [man["channels"].index(c) for c in names]


def _cube_slice(man: dict[str, Any], name: str) -> list[int] | None:
    """The cube's channel indices of a stack or channel name; None if it is neither."""
    if name in man["channels"]:
        return _channel_index(man, [name])
    try:
        stack = resolve(name)
    except ConfigError:
        return None
    if stack.name not in man["stacks"] and not all(c in man["channels"] for c in stack.channels):
        return None
    return _channel_index(man, stack.channels)


def layer(
    session: Session,
    storage: Storage,
    *,
    scan: Scan,
    name: str,
    fmt: str,
    model_version_id: int | None = None,
) -> Served:
    """The file serving layer ``name`` as ``fmt`` ("png" or "npy"); NotFound if no such layer.

    One query for the scan's blobs (two for a prediction layer); rendering happens only on a
    cache miss."""
    labels_service.require_ready(scan)
    media = "image/png" if fmt == "png" else "application/octet-stream"
    if name in predictions_service.PREDICTION_LAYERS:
        return _prediction_layer(session, storage, scan, name, fmt, model_version_id)
    blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
    man = manifest(storage, blobs)
    if fmt == "png":
        canonical = name
        if name not in man["channels"]:
            try:
                canonical = resolve(name).name
            except ConfigError:
                canonical = name
        preview = blobs.get(f"previews/{canonical}.png")
        if preview is None and name == "ground_truth":
            preview = blobs.get(f"previews/{LABELS}")
        if preview is not None:  # written by the ingest of an earlier version
            return Served(storage.path(preview), f'"{preview[:32]}"', media)
        if name == "range_m" and RANGE in blobs:
            return _render_map(storage, blobs[RANGE], blobs.get(WINNER), "viridis")
        if name == "ground_truth" and LABELS in blobs:
            return _ground_truth_png(storage, scan, blobs[LABELS])
        if canonical in preview_names(man) and CUBE in blobs:
            return _preview(storage, blobs, man, canonical)
        raise NotFound(f"scan {scan.id} has no PNG layer {name!r}", hint="GET …/layers lists them")
    if name in MAPS and MAPS[name] in blobs:
        sha = blobs[MAPS[name]]
        return Served(storage.path(sha), f'"{sha[:32]}"', media)
    if name == "ground_truth" and LABELS in blobs:
        gt = blobs[LABELS]
        return _cached(storage, _etag(gt, "gt-npy"), media, lambda: _npy(_read_png(storage, gt)))
    index = _cube_slice(man, name)
    if index is None or CUBE not in blobs:
        raise NotFound(f"scan {scan.id} has no layer {name!r}", hint="GET …/layers lists them")
    cube = blobs[CUBE]
    key = _etag(cube, "slice", ",".join(map(str, index)))

    def make() -> bytes:
        data = storage.load_array(cube)
        return _npy(data[index[0]] if len(index) == 1 else data[index])

    return _cached(storage, key, media, make)


def thumbnail(session: Session, storage: Storage, *, scan: Scan, width: int) -> Served:
    """The scan's first stack preview, downscaled to ``width`` pixels wide (aspect kept)."""
    labels_service.require_ready(scan)
    arts = artefacts_service.scan_blobs(session, scan_id=scan.id)
    man = manifest(storage, arts)
    names = [*man["stacks"], *man["channels"]]
    stored = next((arts[f"previews/{n}.png"] for n in names if f"previews/{n}.png" in arts), None)
    if stored is not None:
        source = Served(storage.path(stored), f'"{stored}"', "image/png")
    elif names and CUBE in arts:
        source = _preview(storage, arts, man, names[0])
    else:
        raise NotFound(f"scan {scan.id} has no preview to make a thumbnail of")

    def make() -> bytes:
        with Image.open(source.path) as img:
            rgb = img.convert("RGB")
        height = max(1, round(rgb.height * width / rgb.width))
        return encode_png(np.asarray(rgb.resize((width, height), Image.Resampling.BOX)))

    return _cached(storage, _etag(source.etag, "thumb", str(width)), "image/png", make)


def _cube_view(storage: Storage, blobs: dict[str, str], man: dict[str, Any]) -> FeatureCube:
    """The scan's feature cube, memory-mapped (a preview reads only its channels' pages)."""
    data = storage.load_array(blobs[CUBE])
    valid = artefacts_service.valid_mask(storage, blobs.get(WINNER), data.shape[1:])
    return FeatureCube(data=data, channels=list(man["channels"]), valid=valid, manifest=man)


def _preview(storage: Storage, blobs: dict[str, str], man: dict[str, Any], name: str) -> Served:
    """A stack or channel preview (``spherelabel.projected.preview_image``), rendered from the
    cube on the first request and kept in the cache: ingest writes no previews."""

    def make() -> bytes:
        counts = storage.load_array(blobs[DENSITY]) if name == "density" else None
        image, palette = preview_image(_cube_view(storage, blobs, man), name, counts)
        return encode_png(image, palette=palette)

    return _cached(storage, _etag(blobs[CUBE], "preview", name), "image/png", make)


def _ground_truth_png(storage: Storage, scan: Scan, labels_sha: str) -> Served:
    """The ground-truth mask in the project's class colours, rendered on the first request."""

    def make() -> bytes:
        schema = projects_service.class_schema(scan.project)
        return encode_png(render_labels(_read_png(storage, labels_sha), schema.palette()))

    return _cached(storage, _etag(labels_sha, "ground_truth"), "image/png", make)


def _read_png(storage: Storage, sha256: str) -> np.ndarray:
    with Image.open(storage.path(sha256)) as img:
        return np.asarray(img)


def _render_map(storage: Storage, sha256: str, winner: str | None, cmap: str) -> Served:
    def make() -> bytes:
        values = np.asarray(storage.load_array(sha256))
        valid = artefacts_service.valid_mask(storage, winner, values.shape)
        return encode_png(render_map(values, valid, cmap=cmap))

    return _cached(storage, _etag(sha256, cmap), "image/png", make)


def _prediction_layer(
    session: Session,
    storage: Storage,
    scan: Scan,
    name: str,
    fmt: str,
    model_version_id: int | None,
) -> Served:
    pred = predictions_service.find_prediction(
        session, scan=scan, model_version_id=model_version_id
    )
    sha = artefacts_service.prediction_blob(session, prediction_id=pred.id, name=name)
    if sha is None:
        raise NotFound(f"the prediction of model version {pred.model_version_id} has no {name}")
    if fmt == "npy":
        return Served(storage.path(sha), f'"{sha[:32]}"', "application/octet-stream")

    def make() -> bytes:  # only on a cache miss: the schema and the winner map are needed here
        schema = projects_service.class_schema(scan.project)
        winner = artefacts_service.scan_blobs(session, scan_id=scan.id).get(WINNER)
        values = np.asarray(storage.load_array(sha))
        valid = artefacts_service.valid_mask(storage, winner, values.shape[-2:])
        if name == "pseudo_label":
            return encode_png(
                render_labels(values.astype(np.uint8), schema.palette(), void=schema.void)
            )
        if name == "confidence":
            return encode_png(render_map(values, valid, cmap="viridis", vmin=0.0, vmax=1.0))
        return encode_png(render_uncertainty(values, valid, vmax=math.log(schema.num_classes)))

    return _cached(storage, _etag(sha, name), "image/png", make)
