"""Users and authentication: request and response bodies."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from ..db import Role, TokenKind
from .ids import Flag

USER_NAME_PATTERN = r"^[A-Za-z0-9_.@-]{1,64}$"
UserName = Annotated[str, Field(pattern=USER_NAME_PATTERN, examples=["ana"])]
Password = Annotated[str, Field(min_length=8, max_length=256, examples=["correct horse battery"])]


class UserRead(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    role: Role
    active: bool
    created_at: datetime


class UserBrief(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    role: Role


class UserCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"name": "ana", "role": "annotator", "password": "correct horse battery"}]
        },
    )
    name: UserName
    role: Role = Role.annotator
    password: Password


class UserUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"role": "curator"}]})
    role: Role | None = None
    active: Flag | None = None
    password: Password | None = None


class LoginToken(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "access_token": "slt_Jm3…",
                    "token_type": "bearer",
                    "expires_at": "2025-01-01T12:00:00Z",
                }
            ]
        }
    )
    access_token: str
    token_type: str = "bearer"
    expires_at: datetime | None


class ApiTokenCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"name": "batch-ingest", "expires_days": 365}]},
    )
    name: Annotated[str, Field(min_length=1, max_length=64)]
    expires_days: Annotated[int | None, Field(ge=1, le=3650)] = None


class ApiTokenRead(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    kind: TokenKind
    prefix: str
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None
    last_used_at: datetime | None


class ApiTokenCreated(ApiTokenRead):
    token: str = Field(description="the secret; shown once, store it now")
