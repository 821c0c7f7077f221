"""The plan a train job writes once and its member jobs read: scans, members, parameters.

The parent train job stores ``TrainPlan.model_dump(mode="json")`` in its ``result["plan"]``; each
member job reads it back with ``TrainPlan.model_validate`` and trains with ``plan.params`` (turned
into ``models.train.TrainParams`` by the worker, which adds the device and the member's seed).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .jobs import TrainOptions, TrainPayload


class _Plan(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TileSpec(_Plan):
    n_tiles: int = Field(ge=1)
    buffer: int = Field(ge=0)


class TrainParams(_Plan):
    """Per-member training parameters shared by every member of a plan."""

    epochs: int = Field(ge=1)
    patience: int = Field(ge=1)
    lr: float = Field(gt=0)
    batch_size: int = Field(ge=1)
    tiles: TileSpec
    fusion: Literal["multi", "early"]
    pseudo_threshold: float = Field(ge=0, le=1)
    pseudo_weight: float = Field(ge=0, le=1)
    time_budget_s: float | None = None  # absent in plans written before the option

    @classmethod
    def from_job(cls, payload: TrainPayload, opts: TrainOptions) -> TrainParams:
        return cls(
            epochs=payload.epochs,
            patience=opts.patience,
            lr=opts.lr,
            batch_size=opts.batch_size,
            tiles=TileSpec(n_tiles=opts.n_tiles, buffer=opts.buffer),
            fusion=opts.fusion,
            pseudo_threshold=opts.pseudo_threshold,
            pseudo_weight=opts.pseudo_weight,
            time_budget_s=opts.time_budget_s,
        )


class MemberPlan(_Plan):
    """One ensemble member: registry name, seed, and the weights it starts from (a blob)."""

    name: str
    seed: int
    init_sha256: str | None = None


class ScanRef(_Plan):
    """A scan with the label version pinned when the plan was made."""

    scan_id: int
    label_version: int


class TrainPlan(_Plan):
    stack: str
    members: list[MemberPlan]
    train: list[ScanRef]
    val: list[ScanRef]
    base_model_version_id: int | None = None
    pseudo_model_version_id: int | None = None
    params: TrainParams
    options: dict[str, Any] = Field(description="the job's TrainOptions as given")
