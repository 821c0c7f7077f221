"""Project members: request and response bodies."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict

from ..db import MemberRole
from .users import UserName


class MemberCreate(BaseModel):
    """Add a user to the project, or change the role of a member."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"user": "ana", "role": "annotator"}]}
    )
    user: UserName
    role: MemberRole = MemberRole.annotator


class MemberRead(BaseModel):
    user_id: int
    user: str
    role: MemberRole
    global_role: str
    active: bool
    created_at: datetime
