"""Append-only label versions of a scan's mask and the annotation events that produced them."""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, str_enum, utcnow


class LabelSource(enum.StrEnum):
    seed = "seed"  # sparse seed strokes to start a scan
    manual = "manual"  # painted / corrected by a person
    pseudo = "pseudo"  # accepted ensemble pseudo-label
    refined = "refined"  # 3D refinement (kNN vote, Random Forest) reprojected
    imported = "import"  # ground truth that came with the scan file


class LabelVersion(Base):
    """One saved mask. Rows are never updated; a revert is a new version with the old content."""

    __tablename__ = "label_versions"
    __table_args__ = (sa.UniqueConstraint("scan_id", "version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    scan_id: Mapped[int] = mapped_column(sa.ForeignKey("scans.id", ondelete="CASCADE"))
    version: Mapped[int]  # 1, 2, ... per scan
    parent_version: Mapped[int | None]
    author_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"))
    source: Mapped[LabelSource] = mapped_column(str_enum(LabelSource, "label_source"))
    mask_sha256: Mapped[str] = mapped_column(sa.String(64))  # PNG, uint8 class ids, 255 unlabelled
    verified_sha256: Mapped[str | None] = mapped_column(sa.String(64))  # PNG, 1 = verified
    class_counts: Mapped[dict[str, Any]]  # {"class id": pixels}
    labelled_pixels: Mapped[int]
    verified_pixels: Mapped[int]
    reverted_from: Mapped[int | None]
    model_version_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("model_versions.id", ondelete="SET NULL")
    )
    message: Mapped[str] = mapped_column(sa.Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AnnotationEvent(Base):
    """Effort accounting: who changed how many pixels of which scan, with which tool, how long."""

    __tablename__ = "annotation_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("users.id", ondelete="SET NULL"), index=True
    )
    scan_id: Mapped[int] = mapped_column(sa.ForeignKey("scans.id", ondelete="CASCADE"), index=True)
    label_version: Mapped[int | None]
    tool: Mapped[str] = mapped_column(sa.String(32))
    pixels_changed: Mapped[int]
    active_seconds: Mapped[float]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
