"""The 2D <-> 3D focus channel: what the annotate canvas and the 3D viewer show each other."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

FocusKind = Literal["region", "pixel"]
FocusSource = Literal["canvas", "review", "viewer"]
GridIndex = Annotated[int, Field(ge=0, le=1_000_000)]


class FocusCreate(BaseModel):
    """A region (canvas selection, review item) for the viewer, or a pixel (a point picked in the
    viewer) for the canvas. ``bbox`` = [row0, col0, row1, col1], half-open; col0 > col1 wraps
    around the azimuth."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"kind": "region", "bbox": [40, 100, 60, 140], "source": "canvas"},
                {"kind": "pixel", "row": 52, "col": 118, "source": "viewer"},
            ]
        },
    )
    kind: FocusKind
    bbox: Annotated[list[GridIndex], Field(min_length=4, max_length=4)] | None = None
    row: GridIndex | None = None
    col: GridIndex | None = None
    source: FocusSource = "canvas"

    @model_validator(mode="after")
    def _shape(self) -> FocusCreate:
        if self.kind == "region":
            if self.bbox is None or self.row is not None or self.col is not None:
                raise ValueError("a region focus has a bbox [row0, col0, row1, col1] only")
            if self.bbox[0] >= self.bbox[2] or self.bbox[1] == self.bbox[3]:
                raise ValueError("bbox needs row0 < row1 and col0 != col1")
        elif self.row is None or self.col is None or self.bbox is not None:
            raise ValueError("a pixel focus has row and col only")
        return self


class FocusRead(FocusCreate):
    seq: int = Field(description="increases with every focus posted on the scan")
    scan_id: int
    user: str
    created_at: datetime
