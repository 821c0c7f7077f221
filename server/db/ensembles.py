"""Trained ensemble versions of a project and their per-scan predictions."""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, str_enum, utcnow


class ModelStatus(enum.StrEnum):
    candidate = "candidate"
    active = "active"
    retired = "retired"


class ModelVersion(Base):
    __tablename__ = "model_versions"
    __table_args__ = (
        sa.UniqueConstraint("project_id", "version"),
        # at most one active model per project, guarded by the database itself
        sa.Index(
            "uq_model_versions_one_active",
            "project_id",
            unique=True,
            sqlite_where=sa.text("status = 'active'"),
            postgresql_where=sa.text("status = 'active'"),
        ),
        # one version per train job: registering twice (a retried join) finds the first
        sa.Index(
            "uq_model_versions_job_id",
            "job_id",
            unique=True,
            sqlite_where=sa.text("job_id IS NOT NULL"),
            postgresql_where=sa.text("job_id IS NOT NULL"),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(sa.ForeignKey("projects.id", ondelete="CASCADE"))
    version: Mapped[int]
    name: Mapped[str] = mapped_column(sa.String(128), default="")
    status: Mapped[ModelStatus] = mapped_column(str_enum(ModelStatus, "model_status"))
    members: Mapped[list[Any]]  # [{name, architecture, encoder, stack, weights_sha256, ...}]
    metrics: Mapped[dict[str, Any]] = mapped_column(default=dict)
    recipe: Mapped[dict[str, Any]] = mapped_column(default=dict)  # training parameters
    job_id: Mapped[int | None] = mapped_column(sa.ForeignKey("jobs.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    promoted_at: Mapped[datetime | None]
    retired_at: Mapped[datetime | None]


class Prediction(Base):
    """One model version's output on one scan; its maps are artefacts with this prediction_id."""

    __tablename__ = "predictions"
    __table_args__ = (sa.UniqueConstraint("scan_id", "model_version_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    scan_id: Mapped[int] = mapped_column(sa.ForeignKey("scans.id", ondelete="CASCADE"), index=True)
    model_version_id: Mapped[int] = mapped_column(
        sa.ForeignKey("model_versions.id", ondelete="CASCADE")
    )
    mean_uncertainty: Mapped[float]  # mean mutual information over pixels with a point
    stats: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
