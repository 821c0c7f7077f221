"""Jobs: what can be queued (one payload model per type) and how a job is reported."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ..db import JobStatus, JobType
from .ids import MAX_ID, Flag

Ids = Annotated[list[Annotated[int, Field(ge=1, le=MAX_ID)]], Field(max_length=10_000)]

MemberName = Literal[
    "unetpp_r34",
    "deeplabv3p_effb3",
    "segformer_mitb1",
    "unet_r18",
    "deeplabv3p_mnv2",
    "segformer_mitb0",
    "unet_tiny",
]
"""The ensemble members a train job may name: ``models.registry``'s names (the server imports no
``models``; a test in tests/server/test_jobs.py keeps the two equal)."""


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
    scan_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    features: dict[str, Any] = Field(default_factory=dict, description="FeatureParams overrides")


class TrainOptions(BaseModel):
    """``options`` of a train job (all optional); checked at ``POST /jobs``, used by the worker."""

    model_config = ConfigDict(extra="forbid")

    member_names: list[MemberName] | None = Field(
        default=None, min_length=1, max_length=32, description="registry names; sets the count"
    )
    stack: str | None = Field(default=None, description="default: the base version's, IRZ_N3_CAP")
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
    project_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    scan_ids: Ids = Field(default_factory=list, description="training scans; empty = all labelled")
    members: Annotated[int, Field(ge=1, le=32)] = Field(
        3,
        description="ensemble size; without options.member_names the three default members "
        "(U-Net, DeepLabV3+, SegFormer) are cycled",
    )
    epochs: Annotated[int, Field(ge=1, le=10_000)] = 50
    base_model_version_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(
        None, description="fine-tune from this version instead of training from scratch"
    )
    options: TrainOptions = Field(default_factory=TrainOptions)


class PredictPayload(_Payload):
    project_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    scan_ids: Ids = Field(default_factory=list, description="empty = every ready scan")
    model_version_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(
        None, description="None = active"
    )


class RefinePayload(_Payload):
    scan_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    method: Literal["knn", "rf"] = "knn"
    label_version: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(
        None, description="None = current"
    )
    options: dict[str, Any] = Field(default_factory=dict)


class ExportPayload(_Payload):
    scan_ids: Annotated[
        list[Annotated[int, Field(ge=1, le=MAX_ID)]], Field(min_length=1, max_length=10_000)
    ]
    format: Literal["ply", "las", "laz"] = "laz"
    label_version: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(
        None, description="None = current"
    )


class EvaluatePayload(_Payload):
    project_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    model_version_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None = None
    scan_ids: Ids = Field(default_factory=list)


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
