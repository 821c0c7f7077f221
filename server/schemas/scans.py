"""Scans: upload/registration requests and what a scan looks like in lists and details."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ..db import JobStatus, ScanStatus
from .ids import Flag

ScanName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9 _./()-]{0,199}$")]
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-1e9, le=1e9)]
Position = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
POSITION_HELP = (
    "scanner position [x, y, z] in the file's coordinates (metres); wins over the file's pose "
    "and the estimate; for files of one scan"
)
PoseProvenance = Literal["file", "given", "estimated"]


class ScanImport(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"path": "campaign-2024/plot3.laz", "name": "plot3"}]},
    )
    path: Annotated[str, Field(min_length=1, max_length=1024)] = Field(
        description="file path relative to the server's import folder"
    )
    name: ScanName | None = Field(None, description="scan name; default: the reader's (file stem)")
    import_labels: Flag = Field(
        True,
        description="the file's labels become label version 1; false keeps them only as the "
        "ground-truth layer",
    )
    scanner_position: Position | None = Field(None, description=POSITION_HELP)


class ScanUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"scanner_position": [512301.5, 5403020.25, 311.8]}]},
    )
    scanner_position: Position | None = Field(
        description=POSITION_HELP + "; null: the file's pose or the estimate again"
    )


class ImportFile(BaseModel):
    path: str
    bytes: int
    format: str | None


class ScanRead(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 7,
                    "project_id": 1,
                    "name": "plot3",
                    "status": "ready",
                    "labelled_pct": 42.5,
                    "verified_pct": 10.0,
                    "mean_uncertainty": 0.08,
                    "head_version": 3,
                }
            ]
        }
    )
    id: int
    project_id: int
    name: str
    source_name: str
    source_format: str
    source_sha256: str
    source_bytes: int
    source_index: int
    status: ScanStatus
    error: str | None
    height: int | None
    width: int | None
    head_version: int = Field(description="newest label version (0 = none yet)")
    labelled_pct: float = Field(description="% of pixels with a point that carry a class")
    verified_pct: float = Field(description="% of pixels with a point a person verified")
    mean_uncertainty: float | None = Field(description="mean mutual information, latest prediction")
    ingest_job_id: int | None
    ingest_status: JobStatus | None
    ingest_progress: float | None
    created_at: datetime


class ScanDetail(ScanRead):
    stats: dict[str, Any] = Field(description="what the upload's check and the ingest recorded")
    scanner_position: list[float] | None = Field(
        description="the scanner position the scan was projected from (world coordinates)"
    )
    pose_provenance: PoseProvenance | None = Field(
        description="where the pose came from: file (E57/PTX/SphereLabel header), given (by a "
        "user), estimated (from the points)"
    )
    pose_score: float | None = Field(
        description="the estimate's score (estimated poses only; see the guide)"
    )
    given_position: list[float] | None = Field(
        description="the position a user gave (file coordinates), used from the next ingest on"
    )
    off_grid_points: int | None = Field(
        description="points whose direction falls outside the project's zenith range (no mask "
        "pixel labels them; stats.ingest.off_grid also counts those without a direction)"
    )
    off_grid_fraction: float | None = Field(description="off_grid_points / points")
