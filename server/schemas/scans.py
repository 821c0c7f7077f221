"""Scans: upload/registration requests and what a scan looks like in lists and details."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from ..db import JobStatus, ScanStatus
from .ids import Flag

ScanName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9 _./()-]{0,199}$")]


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
    stats: dict[str, Any]
