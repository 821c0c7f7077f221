"""The review queue: regions of high ensemble disagreement, claimed and resolved by people."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from ..db import Resolution, ReviewStatus
from .ids import MAX_ID, Flag
from .labels import Region


class ReviewItemRead(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 12,
                    "project_id": 1,
                    "scan_id": 7,
                    "region": {"row0": 100, "col0": 300, "row1": 164, "col1": 364},
                    "score": 0.41,
                    "status": "open",
                }
            ]
        }
    )
    id: int
    project_id: int
    scan_id: int
    model_version_id: int | None
    region: Region
    score: float
    majority_class: int | None = Field(
        description="most frequent pseudo-label class in the region (of the item's prediction)"
    )
    status: ReviewStatus
    resolution: Resolution | None
    assignee_id: int | None
    claimed_at: datetime | None
    resolved_at: datetime | None
    resolved_by_id: int | None
    label_version: int | None
    note: str
    created_at: datetime


class NewItem(BaseModel):
    model_config = ConfigDict(extra="forbid")
    region: Region
    score: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]


class ReviewItemsCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "scan_id": 7,
                    "items": [
                        {"region": {"row0": 0, "col0": 0, "row1": 64, "col1": 64}, "score": 0.3}
                    ],
                }
            ]
        },
    )
    scan_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    model_version_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None = None
    items: Annotated[list[NewItem], Field(min_length=1, max_length=10_000)]


class ResolveRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"resolution": "corrected", "label_version": 4},
                {"resolution": "accepted", "accept_pseudo": True},
            ]
        },
    )
    resolution: Resolution
    label_version: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(
        None, description="the version that holds the correction (corrected)"
    )
    accept_pseudo: Flag = Field(
        False, description="accepted: also copy the pseudo-label into the mask inside the region"
    )
    note: Annotated[str, Field(max_length=2000)] = ""


class AssignRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"user_id": 3}]})
    user_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(description="None = unassign")


ReviewSort = Literal["-score", "score", "-created", "created"]
