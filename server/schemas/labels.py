"""Label versions: what a version looks like, revert and accept-pseudo-label requests, the
pixel-list save body."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..db import LabelSource
from .ids import MAX_ID, Flag

MAX_PIXELS = 200_000
"""The most pixels one pixel-list save may name (a larger edit is a patch or a whole mask)."""


class Region(BaseModel):
    """Half-open pixel box [row0, row1) × [col0, col1); col1 may pass W (the azimuth wraps)."""

    model_config = ConfigDict(extra="forbid")
    row0: Annotated[int, Field(ge=0, le=100_000)]
    col0: Annotated[int, Field(ge=0, le=100_000)]
    row1: Annotated[int, Field(ge=1, le=100_000)]
    col1: Annotated[int, Field(ge=1, le=200_000)]

    @model_validator(mode="after")
    def _ordered(self) -> Region:
        if self.row1 <= self.row0 or self.col1 <= self.col0:
            raise ValueError("a region needs row0 < row1 and col0 < col1")
        return self


class LabelVersionRead(BaseModel):
    model_config = ConfigDict(
        from_attributes=True,
        json_schema_extra={
            "examples": [
                {
                    "scan_id": 7,
                    "version": 3,
                    "parent_version": 2,
                    "source": "manual",
                    "class_counts": {"1": 120000, "2": 5300, "255": 600000},
                    "labelled_pixels": 125300,
                    "verified_pixels": 4000,
                }
            ]
        },
    )
    scan_id: int
    version: int
    parent_version: int | None
    author_id: int | None
    source: LabelSource
    mask_sha256: str
    verified_sha256: str | None
    class_counts: dict[str, int] = Field(description="class id -> pixels (255 = unlabelled)")
    labelled_pixels: int
    verified_pixels: int
    reverted_from: int | None
    model_version_id: int | None
    message: str
    created_at: datetime
    based_on: int | None = Field(
        None, description="a save's answer: the base version it named (If-Match)"
    )
    author: str | None = Field(None, description="history: the author's name")
    tool: str | None = Field(None, description="history: the tool of the edit (brush, fill, …)")
    pixels_changed: int | None = Field(
        None, description="history: pixels the edit changed against its base version"
    )
    merged: bool = Field(
        False, description="a save's answer: merged onto a head (parent_version) past its base"
    )


class RevertRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"to_version": 2}]})
    to_version: Annotated[int, Field(ge=1, le=MAX_ID)]
    message: Annotated[str, Field(max_length=2000)] = ""


class AcceptRequest(BaseModel):
    """Copy the ensemble's pseudo-label into the mask inside ``region`` and/or where the
    confidence is at least ``min_confidence``; accepted pixels become verified."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"region": {"row0": 0, "col0": 100, "row1": 64, "col1": 228}},
                {"min_confidence": 0.9, "only_unlabelled": True},
            ]
        },
    )
    model_version_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None = Field(
        None, description="whose prediction; default: the active model's, else the newest"
    )
    region: Region | None = None
    min_confidence: Annotated[float, Field(ge=0.0, le=1.0)] | None = None
    only_unlabelled: Flag = Field(False, description="leave pixels that carry a class alone")
    message: Annotated[str, Field(max_length=2000)] = ""

    @model_validator(mode="after")
    def _something(self) -> AcceptRequest:
        if self.region is None and self.min_confidence is None:
            raise ValueError("give a region, a min_confidence or both")
        return self


GridIndex = Annotated[int, Field(ge=0, le=100_000, strict=True)]
ClassId = Annotated[int, Field(ge=0, le=255, strict=True)]
PixelList = Annotated[list[GridIndex], Field(min_length=1, max_length=MAX_PIXELS)]


class PixelSave(BaseModel):
    """A compact save of scattered pixels: pixel ``i`` is (``rows[i]``, ``cols[i]``) and gets
    ``classes[i]``, or ``class_id`` for all of them (255 = unlabelled). The grid and the schema
    are checked against the scan (``labels.with_pixels``)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"rows": [200, 200, 201], "cols": [10, 11, 10], "class_id": 2, "tool": "lasso"},
                {"rows": [5, 6], "cols": [7, 7], "classes": [1, 255], "verified": True},
            ]
        },
    )
    rows: PixelList
    cols: PixelList
    classes: Annotated[list[ClassId], Field(min_length=1, max_length=MAX_PIXELS)] | None = None
    class_id: ClassId | None = Field(None, description="one class for every pixel listed")
    verified: Flag | None = Field(
        None, description="true: the listed pixels become verified, false: not; null: unchanged"
    )
    source: LabelSource = LabelSource.manual
    tool: Annotated[str, Field(max_length=32)] | None = None
    active_seconds: Annotated[float, Field(ge=0, le=86_400)] | None = None
    message: Annotated[str, Field(max_length=2000)] = ""
    merge: Flag = Field(
        True,
        description="on a stale base, merge the changes onto the head (default); false: 409"
        " stale_version whenever someone saved since the base",
    )

    @model_validator(mode="after")
    def _one_class_each(self) -> PixelSave:
        if (self.classes is None) == (self.class_id is None):
            raise ValueError("give exactly one of classes (one per pixel) and class_id (for all)")
        lengths = {"rows": len(self.rows), "cols": len(self.cols)}
        if self.classes is not None:
            lengths["classes"] = len(self.classes)
        if len(set(lengths.values())) != 1:
            raise ValueError(
                f"{', '.join(lengths)} need one entry per pixel each; got "
                + ", ".join(f"{n} {name}" for name, n in lengths.items())
            )
        return self
