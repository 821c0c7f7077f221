"""Model versions of a project's ensemble."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict

from ..db import ModelStatus


class ModelVersionRead(BaseModel):
    model_config = ConfigDict(
        from_attributes=True,
        json_schema_extra={
            "examples": [
                {
                    "id": 3,
                    "project_id": 1,
                    "version": 2,
                    "status": "active",
                    "members": [{"architecture": "unet", "encoder": "resnet34", "stack": "IRZ"}],
                    "metrics": {"miou": 0.76, "oacc": 0.93},
                }
            ]
        },
    )
    id: int
    project_id: int
    version: int
    name: str
    status: ModelStatus
    members: list[Any]
    metrics: dict[str, Any]
    recipe: dict[str, Any]
    job_id: int | None
    created_at: datetime
    promoted_at: datetime | None
    retired_at: datetime | None
