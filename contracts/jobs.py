"""Job types, the job status protocol, and one payload model per job type.

A job is a row (``server.db.Job``) whose ``payload`` is one of these models dumped as JSON; the
API validates it at ``POST /jobs`` and the worker reads it back with the same model. A row moves
``queued -> running -> succeeded | failed | cancelled`` (``JobStatus``), only by conditional
UPDATEs, so two workers never run one job.
"""

from __future__ import annotations

import enum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .members import MemberName

MAX_ID = 2**31 - 1
"""Row ids fit a 32-bit INTEGER column on every backend: an absurd id is a 422, not an overflow."""
Id = Annotated[int, Field(ge=1, le=MAX_ID)]
Ids = Annotated[list[Id], Field(max_length=10_000)]
Flag = Annotated[bool, Field(strict=True)]
"""A JSON boolean in a request body: ``true``/``false`` only (not 1, 0 or "true" as a string)."""


class JobType(enum.StrEnum):
    ingest = "ingest"
    features = "features"
    train = "train"
    predict = "predict"
    refine = "refine"
    export = "export"
    evaluate = "evaluate"


class JobStatus(enum.StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def finished(self) -> bool:
        return self in {JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled}


DEFAULT_STACK = "IRZ_N3_CAP"
"""The feature stack a first training uses when the job names none."""


class _Payload(BaseModel):
    model_config = ConfigDict(extra="forbid")


class IngestPayload(_Payload):
    scan_id: int
    import_labels: Flag = Field(
        True,
        description="labels in the source file become label version 1 (source import); false "
        "keeps them only as the ground-truth layer (labelling from scratch, evaluation)",
    )


class FeaturesPayload(_Payload):
    scan_id: Id
    features: dict[str, Any] = Field(default_factory=dict, description="FeatureParams overrides")


class TrainOptions(BaseModel):
    """``options`` of a train job (all optional); checked at ``POST /jobs``, used by the worker."""

    model_config = ConfigDict(extra="forbid")

    member_names: list[MemberName] | None = Field(
        default=None, min_length=1, max_length=32, description="registry names; sets the count"
    )
    stack: str | None = Field(
        default=None, description=f"default: the base version's, {DEFAULT_STACK}"
    )
    val_fraction: float = Field(default=0.2, ge=0, lt=1)
    patience: int = Field(default=5, ge=1)
    time_budget_s: float | None = Field(
        default=None, gt=0, le=7 * 86400,
        description="per member: no new epoch starts after this many seconds (early stopping "
        "still applies); bounds a CPU worker's retrain",
    )  # fmt: skip
    lr: float = Field(default=1e-3, gt=0)
    batch_size: int = Field(default=5, ge=2)
    n_tiles: int = Field(default=5, ge=1)
    buffer: int = Field(default=32, ge=0)
    fusion: Literal["multi", "early"] = "multi"
    seed: int = 0
    warm_start: Flag = Field(default=True, description="from the base or the active version")
    pseudo_labels: Flag = Field(
        default=False, description="fill unlabelled pixels with the base version's pseudo-labels"
    )
    pseudo_threshold: float = Field(default=0.9, ge=0, le=1)
    pseudo_weight: float = Field(default=0.3, ge=0, le=1)
    promote: Literal["if_not_worse", "always", "never"] = "if_not_worse"
    tolerance: float = Field(
        default=0.0, ge=0, le=1, description="promote if val mIoU >= active's - tolerance"
    )
    refresh: Flag = Field(default=True, description="after a promotion, predict again")


class TrainPayload(_Payload):
    project_id: Id
    scan_ids: Ids = Field(default_factory=list, description="training scans; empty = all labelled")
    members: Annotated[int, Field(ge=1, le=32)] = Field(
        3,
        description="ensemble size; without options.member_names the three default members "
        "(U-Net, DeepLabV3+, SegFormer) are cycled",
    )
    epochs: Annotated[int, Field(ge=1, le=10_000)] = 50
    base_model_version_id: Id | None = Field(
        None, description="fine-tune from this version instead of training from scratch"
    )
    options: TrainOptions = Field(default_factory=TrainOptions)


class MemberPayload(_Payload):
    """The payload of a member's child train job; the plan itself lives in the parent's result."""

    project_id: int
    parent_job_id: int
    member_index: int
    member: str


class PredictPayload(_Payload):
    project_id: Id
    scan_ids: Ids = Field(default_factory=list, description="empty = every ready scan")
    model_version_id: Id | None = Field(None, description="None = active")


class RefinePayload(_Payload):
    scan_id: Id
    method: Literal["knn", "rf"] = "knn"
    label_version: Id | None = Field(None, description="None = current")
    options: dict[str, Any] = Field(default_factory=dict)


class ExportPayload(_Payload):
    scan_ids: Annotated[list[Id], Field(min_length=1, max_length=10_000)]
    format: Literal["ply", "las", "laz"] = "laz"
    label_version: Id | None = Field(None, description="None = current")


class EvaluatePayload(_Payload):
    project_id: Id
    model_version_id: Id | None = None
    scan_ids: Ids = Field(default_factory=list)
