"""Projects (class schema + science parameters), their scans and the arrays derived from them."""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column, relationship

from .base import Base, str_enum, utcnow


class ScanStatus(enum.StrEnum):
    queued = "queued"  # stored, ingest job waiting
    processing = "processing"
    ready = "ready"  # layers available
    failed = "failed"


class Project(Base):
    __tablename__ = "projects"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(128), unique=True)
    description: Mapped[str] = mapped_column(sa.Text, default="")
    class_schema: Mapped[dict[str, Any]]  # the full ClassSchema, copied so it never drifts
    grid: Mapped[dict[str, Any]]  # GridParams
    features: Mapped[dict[str, Any]]  # FeatureParams
    maps: Mapped[dict[str, Any]]  # MapParams / stack names
    guideline: Mapped[str | None] = mapped_column(sa.Text)  # annotation guideline (Markdown)
    guideline_updated_at: Mapped[datetime | None]
    # spherelabel.review.ReviewMap: the uncertainty map the review queue is cut from
    review_map: Mapped[str] = mapped_column(
        sa.String(16), default="mutual_info", server_default="mutual_info"
    )
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("users.id", ondelete="SET NULL")
    )


class Scan(Base):
    __tablename__ = "scans"
    __table_args__ = (sa.UniqueConstraint("project_id", "name"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(sa.ForeignKey("projects.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(sa.String(255))
    source_name: Mapped[str] = mapped_column(sa.String(255))  # sanitised original file name
    source_format: Mapped[str] = mapped_column(sa.String(32))
    source_sha256: Mapped[str] = mapped_column(sa.String(64), index=True)
    source_bytes: Mapped[int] = mapped_column(sa.BigInteger)
    source_index: Mapped[int] = mapped_column(default=0)  # position in a multi-scan file
    status: Mapped[ScanStatus] = mapped_column(str_enum(ScanStatus, "scan_status"))
    error: Mapped[str | None] = mapped_column(sa.Text)
    stats: Mapped[dict[str, Any]] = mapped_column(default=dict)
    height: Mapped[int | None]
    width: Mapped[int | None]
    # Version number of the newest label version (0 = none). Saves advance it with a conditional
    # UPDATE ... WHERE head_version = <base>, which is what rules out lost updates.
    head_version: Mapped[int] = mapped_column(default=0)
    labelled_fraction: Mapped[float] = mapped_column(default=0.0)
    verified_fraction: Mapped[float] = mapped_column(default=0.0)
    mean_uncertainty: Mapped[float | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("users.id", ondelete="SET NULL")
    )

    project: Mapped[Project] = relationship(lazy="joined")


class Artefact(Base):
    """A stored array or image of a scan (cube, index maps, previews) or of a prediction."""

    __tablename__ = "artefacts"
    __table_args__ = (
        sa.UniqueConstraint("prediction_id", "name"),
        # NULLs are distinct in a UNIQUE constraint, so scan-level names need a partial index
        sa.Index(
            "uq_artefacts_scan_level_name",
            "scan_id",
            "name",
            unique=True,
            sqlite_where=sa.text("prediction_id IS NULL"),
            postgresql_where=sa.text("prediction_id IS NULL"),
        ),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    scan_id: Mapped[int] = mapped_column(sa.ForeignKey("scans.id", ondelete="CASCADE"), index=True)
    prediction_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("predictions.id", ondelete="CASCADE"), index=True
    )
    name: Mapped[str] = mapped_column(sa.String(64))  # cube, winner, density, preview/IRZ, ...
    kind: Mapped[str] = mapped_column(sa.String(16))  # npy | png | json
    sha256: Mapped[str] = mapped_column(sa.String(64), index=True)
    size: Mapped[int] = mapped_column(sa.BigInteger)
    dtype: Mapped[str | None] = mapped_column(sa.String(16))
    shape: Mapped[list[Any] | None]
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
