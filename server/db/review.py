"""The uncertainty review queue: regions of scans where the ensemble disagrees."""

from __future__ import annotations

import enum
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, str_enum, utcnow


class ReviewStatus(enum.StrEnum):
    open = "open"  # waiting (possibly assigned to someone)
    claimed = "claimed"  # someone is working on it
    resolved = "resolved"


class Resolution(enum.StrEnum):
    accepted = "accepted"  # the pseudo-label is right
    corrected = "corrected"  # fixed by painting
    skipped = "skipped"


class ReviewItem(Base):
    __tablename__ = "review_items"
    __table_args__ = (sa.Index("ix_review_items_queue", "project_id", "status", "score"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(sa.ForeignKey("projects.id", ondelete="CASCADE"))
    scan_id: Mapped[int] = mapped_column(sa.ForeignKey("scans.id", ondelete="CASCADE"), index=True)
    model_version_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("model_versions.id", ondelete="SET NULL")
    )
    # region: half-open pixel box [row0, row1) x [col0, col1); col1 may exceed W (azimuth wraps)
    row0: Mapped[int]
    col0: Mapped[int]
    row1: Mapped[int]
    col1: Mapped[int]
    score: Mapped[float]
    majority_class: Mapped[int | None]  # most frequent pseudo-label class inside the region
    status: Mapped[ReviewStatus] = mapped_column(str_enum(ReviewStatus, "review_status"))
    resolution: Mapped[Resolution | None] = mapped_column(str_enum(Resolution, "resolution"))
    assignee_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"))
    claimed_at: Mapped[datetime | None]
    resolved_at: Mapped[datetime | None]
    resolved_by_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("users.id", ondelete="SET NULL")
    )
    label_version: Mapped[int | None]  # the version the resolution produced or refers to
    note: Mapped[str] = mapped_column(sa.Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
