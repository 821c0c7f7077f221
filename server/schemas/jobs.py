"""Jobs over HTTP: what ``POST /jobs`` accepts (a type and its payload from ``contracts.jobs``)
and how a job is reported."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from contracts.jobs import (
    EvaluatePayload,
    ExportPayload,
    FeaturesPayload,
    JobStatus,
    JobType,
    PredictPayload,
    RefinePayload,
    TrainPayload,
)


class _Create(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FeaturesJob(_Create):
    type: Literal["features"]
    payload: FeaturesPayload


class TrainJob(_Create):
    type: Literal["train"]
    payload: TrainPayload


class PredictJob(_Create):
    type: Literal["predict"]
    payload: PredictPayload


class RefineJob(_Create):
    type: Literal["refine"]
    payload: RefinePayload


class ExportJob(_Create):
    type: Literal["export"]
    payload: ExportPayload


class EvaluateJob(_Create):
    type: Literal["evaluate"]
    payload: EvaluatePayload


JobCreate = Annotated[
    FeaturesJob | TrainJob | PredictJob | RefineJob | ExportJob | EvaluateJob,
    Field(
        discriminator="type",
        examples=[{"type": "train", "payload": {"project_id": 1, "members": 3, "epochs": 50}}],
    ),
]


class JobRead(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    type: JobType
    status: JobStatus
    payload: dict[str, Any]
    progress: float
    message: str
    result: dict[str, Any]
    error: str | None
    project_id: int | None
    scan_id: int | None
    parent_id: int | None = Field(description="an ensemble member's train job")
    created_by_id: int | None
    cancel_requested: bool
    attempts: int
    worker: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None


class JobDetail(JobRead):
    log: str
