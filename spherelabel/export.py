"""Export of labelled clouds: Stage 3 on projected scans, then PLY/LAS/LAZ and the refined masks.

For each projected-scan folder (``spherelabel project`` output) the points are read back from the
scan file its manifest names, re-projected on the manifest's grid (checked against pixel.npy),
the current mask is back-projected and refined (``refine.stage3``), and written to ``OUT``:

    <scan>.<ply|las|laz>        the cloud with its refined labels: PLY keeps x/y/z, intensity, the
                                class id (``label``) and the class colour (red/green/blue);
                                LAS/LAZ the classification (``spherelabel.io.write_scan``)
    <scan>_refined.png          (H, W) uint8 refined mask (each pixel its winner's class id)
    <scan>_refined_color.png    the same through the class palette
    <scan>_diff.png             pixels refinement changed (white)
    <scan>_stage3.json          parameters, label sources, class histograms before/after, timings
    <scan>_sphere.ply           with ``sphere_step``: the refined mask on a virtual sphere (class
                                colours), its point count and size ratio in the JSON

The current mask is ``MASKS/<scan>.png`` or ``MASKS/<scan>/labels.png`` when a masks folder is
given (the annotators' masks), else the folder's own ``labels.png``; a scan without one is skipped
with a note. The server's export job calls ``export_projected`` with its own folders.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .backproject import BackprojectParams
from .errors import ConfigError, LabelError, ScanReadError
from .io.atomic import atomic_output
from .progress import ProgressFn, no_progress, scaled
from .projected import (
    MANIFEST,
    ProjectedScan,
    load_point_features,
    load_projected,
    projected_folders,
)
from .projection import GridParams, Projection, project
from .refine import RefineParams, Stage3, class_histogram, stage3
from .scan import Scan
from .schemas import ClassSchema, load_schema, schema_from_manifest

if TYPE_CHECKING:
    from .features import PointFeatures

ExportFormat = Literal["ply", "las", "laz"]
EXPORT_FORMATS: tuple[str, ...] = ("ply", "las", "laz")


@dataclass
class ProjectedCloud:
    """A projected scan with its points: what Stage 3, the export and the viewer work on."""

    name: str
    folder: Path
    scan: Scan
    projection: Projection
    projected: ProjectedScan
    schema: ClassSchema
    notes: list[str] = field(default_factory=list)
    _stage1: PointFeatures | None = field(default=None, repr=False)

    @property
    def grid(self) -> GridParams:
        return self.projection.grid

    def stage1_features(self) -> PointFeatures:
        """Stage 1's per-point features: point_features.npy when the folder has it, else
        recomputed once with the manifest's feature parameters (older folders)."""
        if self._stage1 is None:
            self._stage1 = load_point_features(self.folder)
        if self._stage1 is None:
            from .features import FeatureParams, compute_features

            params = FeatureParams.model_validate(self.projected.manifest.get("features") or {})
            self._stage1 = compute_features(self.scan.scanner_xyz(), params)
            self.notes.append("no point_features.npy: Stage 1 features recomputed")
        return self._stage1


def _source_file(folder: Path, source: dict[str, Any]) -> Path:
    text = str(source.get("file") or "")
    if not text:
        raise ScanReadError("the manifest names no source scan file", path=folder / MANIFEST)
    path = Path(text)
    for candidate in (path, folder / path, folder.parent / path):
        if candidate.is_file():
            return candidate
    raise ScanReadError(
        f"source scan {text} not found",
        path=folder / MANIFEST,
        hint="run from the folder `spherelabel project` ran in, or re-project the scan",
    )


def open_cloud(folder: str | Path) -> ProjectedCloud:
    """Load a projected folder and its points (read from the scan file its manifest names)."""
    from .io import read_scans

    folder = Path(folder)
    projected = load_projected(folder, mmap=True)
    source = projected.manifest.get("source", {})
    path = _source_file(folder, source)
    schema = schema_from_manifest(projected.manifest)
    reading = source.get("reading") or {}
    label_map = reading.get("label_map")
    scans = read_scans(
        path,
        schema=schema,
        label_map=None if label_map is None else {int(k): int(v) for k, v in label_map.items()},
        labels=reading.get("labels"),
    )
    wanted = source.get("name")
    matching = [s for s in scans if s.name == wanted] or (scans if len(scans) == 1 else [])
    if not matching:
        raise ScanReadError(f"no scan named {wanted!r} in the file", path=path)
    scan = matching[0]
    if source.get("pose") is not None:  # the pose it was projected from: given or estimated too
        scan = scan.with_pose(np.asarray(source["pose"]), source.get("pose_provenance"))
    grid = GridParams.parse(projected.manifest["grid"], source=str(folder / MANIFEST))
    projection = project(scan.scanner_xyz(), grid)
    if projection.pixel.shape != projected.pixel.shape or not np.array_equal(
        projection.pixel, projected.pixel
    ):
        raise ScanReadError(
            "the scan's points no longer match the projected folder (pixel.npy differs)",
            path=folder,
            hint="the scan file changed since projection: re-project it",
        )
    schema = schema or load_schema(scan.schema or "mangrove3d")
    return ProjectedCloud(folder.name, folder, scan, projection, projected, schema)


def current_mask(cloud: ProjectedCloud, masks_dir: str | Path | None = None) -> np.ndarray | None:
    """(H, W) uint8 mask to back-project (see the module docstring), or None when there is none."""
    from .render import read_png

    if masks_dir is not None:
        candidates = [
            Path(masks_dir) / f"{cloud.name}.png",
            Path(masks_dir) / cloud.name / "labels.png",
        ]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None:
            return None
        mask = read_png(path)
        if mask.shape != cloud.grid.shape:
            raise LabelError(f"mask is {mask.shape}, the grid is {cloud.grid.shape}", path=path)
        return mask.astype(np.uint8)
    return cloud.projected.labels


def labelled_scan(scan: Scan, labels: np.ndarray, schema: ClassSchema) -> Scan:
    """A copy of ``scan`` carrying ``labels`` (N,) uint8; colours become the class colours."""
    schema.check_labels(labels, path=scan.source)
    return replace(scan, labels=np.asarray(labels, dtype=np.uint8), rgb=None, schema=schema.name)


def write_cloud(
    scan: Scan, labels: np.ndarray, path: str | Path, schema: ClassSchema, fmt: ExportFormat
) -> Path:
    """Write ``scan`` with ``labels`` as PLY (label + class colour + intensity) or LAS/LAZ."""
    from .io import write_scan

    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"unknown export format {fmt!r}", hint=", ".join(EXPORT_FORMATS))
    return write_scan(labelled_scan(scan, labels, schema), path, fmt=fmt, schema=schema)


def write_masks(out_dir: Path, name: str, result: Stage3, schema: ClassSchema) -> list[Path]:
    """The refined mask (ids and colours) and the diff mask as PNG named after the scan."""
    from .render import render_labels, write_png

    diff = np.where(result.diff, 255, 0).astype(np.uint8)
    return [
        write_png(out_dir / f"{name}_refined.png", result.refined_mask),
        write_png(
            out_dir / f"{name}_refined_color.png",
            render_labels(result.refined_mask, schema.palette(), void=schema.void),
        ),
        write_png(out_dir / f"{name}_diff.png", diff),
    ]


def stage3_report(result: Stage3, schema: ClassSchema, params: dict[str, Any]) -> dict[str, Any]:
    """JSON-ready summary of one scan's Stage 3 (written next to the exported cloud)."""
    ref = result.refinement
    return {
        "params": params,
        "points": len(ref.labels),
        "outside_grid": result.outside,
        "label_sources": result.backprojection.counts(),
        "changed": ref.changed(),
        "changed_pixels": int(np.count_nonzero(result.diff)),
        "histogram_before": class_histogram(ref.before, schema.names),
        "histogram_after": class_histogram(ref.labels, schema.names),
        "timings_s": ref.timings,
        "notes": ref.notes,
    }


def write_label_sphere(
    out_dir: Path, cloud: ProjectedCloud, result: Stage3, step_deg: float
) -> tuple[Path, dict[str, Any]]:
    """The refined mask on a virtual sphere of ``step_deg`` as ``<scan>_sphere.ply`` + summary."""
    from .render import render_labels
    from .spheres import SphereParams, virtual_sphere, write_sphere_ply

    grid = cloud.grid
    try:
        params = SphereParams(
            step_deg=step_deg,
            zenith_min_deg=grid.zenith_min_deg,
            zenith_max_deg=grid.zenith_max_deg,
        )
    except ValueError as exc:
        raise ConfigError(f"virtual sphere step {step_deg}: {exc}") from None
    rgb = render_labels(result.refined_mask, cloud.schema.palette(), void=cloud.schema.void)
    sphere = virtual_sphere(rgb, cloud.projected.valid, grid, params)
    path = write_sphere_ply(sphere, out_dir / f"{cloud.name}_sphere.ply")
    return path, sphere.summary(len(cloud.scan))


@dataclass
class ExportRecord:
    """What ``export_projected`` did with one scan."""

    name: str
    files: list[Path] = field(default_factory=list)
    skipped: str = ""


def export_cloud(
    cloud: ProjectedCloud,
    mask: np.ndarray,
    out_dir: str | Path,
    *,
    fmt: ExportFormat = "ply",
    backproject_params: BackprojectParams | None = None,
    refine_params: RefineParams | None = None,
    sphere_step: float | None = None,
    progress: ProgressFn = no_progress,
) -> ExportRecord:
    """Stage 3 on one cloud with ``mask`` (H, W) uint8, then every export file (see the module)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bp_params = backproject_params or BackprojectParams()
    rf_params = refine_params or RefineParams(void_id=cloud.schema.void)
    stage1 = cloud.stage1_features() if rf_params.rf else None
    result = stage3(
        mask,
        cloud.projection,
        cloud.scan.scanner_xyz(),
        intensity=cloud.scan.intensity,
        stage1=stage1,
        backproject_params=bp_params,
        refine_params=rf_params,
        progress=scaled(progress, 0.0, 0.9),
    )
    record = ExportRecord(cloud.name)
    path = out / f"{cloud.name}.{fmt}"
    record.files.append(write_cloud(cloud.scan, result.labels, path, cloud.schema, fmt))
    record.files += write_masks(out, cloud.name, result, cloud.schema)
    params = {"backproject": bp_params.model_dump(), "refine": rf_params.model_dump()}
    report = stage3_report(result, cloud.schema, params)
    report["notes"] = [*cloud.notes, *report["notes"]]
    if sphere_step is not None:
        path, report["virtual_sphere"] = write_label_sphere(out, cloud, result, sphere_step)
        record.files.append(path)
    report_path = out / f"{cloud.name}_stage3.json"
    with atomic_output(report_path) as fh:
        fh.write(json.dumps(report, indent=2).encode("utf-8"))
    record.files.append(report_path)
    progress(1.0, f"exported {cloud.name}")
    return record


def export_projected(
    data_dir: str | Path,
    out_dir: str | Path,
    *,
    fmt: ExportFormat = "ply",
    masks_dir: str | Path | None = None,
    backproject_params: BackprojectParams | None = None,
    refine_params: RefineParams | None = None,
    sphere_step: float | None = None,
    progress: ProgressFn = no_progress,
) -> list[ExportRecord]:
    """Export every projected scan under ``data_dir`` into ``out_dir`` (one record per scan)."""
    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"unknown export format {fmt!r}", hint=", ".join(EXPORT_FORMATS))
    folders = projected_folders(data_dir)
    records = []
    for i, folder in enumerate(folders):
        part = scaled(progress, i / len(folders), (i + 1) / len(folders))
        cloud = open_cloud(folder)
        mask = current_mask(cloud, masks_dir)
        if mask is None:
            records.append(ExportRecord(cloud.name, skipped="no label mask"))
            continue
        records.append(
            export_cloud(
                cloud,
                mask,
                out_dir,
                fmt=fmt,
                backproject_params=backproject_params,
                refine_params=refine_params,
                sphere_step=sphere_step,
                progress=part,
            )
        )
    progress(1.0, "export done")
    return records
