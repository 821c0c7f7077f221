"""Annotation events: effort accounting per user, scan and tool."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from .ids import MAX_ID


class EventCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "tool": "brush",
                    "pixels_changed": 1234,
                    "active_seconds": 12.5,
                    "label_version": 7,
                }
            ]
        },
    )
    tool: Annotated[str, Field(min_length=1, max_length=32)]
    pixels_changed: Annotated[int, Field(ge=0, le=MAX_ID)] = 0
    active_seconds: Annotated[float, Field(ge=0, le=86_400, allow_inf_nan=False)] = 0.0
    label_version: Annotated[int, Field(ge=1, le=MAX_ID)] | None = None


class EventRead(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    user_id: int | None
    scan_id: int
    label_version: int | None
    tool: str
    pixels_changed: int
    active_seconds: float
    created_at: datetime
