"""Job parent, scan deletion keeps jobs, one model version per train job, project guideline.

- ``jobs.parent_id``: the train job an ensemble member's job belongs to (FK, SET NULL, index).
- ``jobs.scan_id``: ON DELETE SET NULL instead of CASCADE (the job history survives the scan).
- ``uq_model_versions_job_id``: partial unique index on ``model_versions(job_id)``.
- ``projects.guideline`` (Markdown) and ``projects.guideline_updated_at``.

SQLite alters through batch mode (a table copy); PostgreSQL alters in place.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14 03:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_JOB_ID_SET = sa.text("job_id IS NOT NULL")


def upgrade() -> None:
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("parent_id", sa.Integer(), nullable=True))
        batch_op.create_index(batch_op.f("ix_jobs_parent_id"), ["parent_id"], unique=False)
        batch_op.create_foreign_key(
            batch_op.f("fk_jobs_parent_id_jobs"), "jobs", ["parent_id"], ["id"], ondelete="SET NULL"
        )
        batch_op.drop_constraint(batch_op.f("fk_jobs_scan_id_scans"), type_="foreignkey")
        batch_op.create_foreign_key(
            batch_op.f("fk_jobs_scan_id_scans"), "scans", ["scan_id"], ["id"], ondelete="SET NULL"
        )
    with op.batch_alter_table("model_versions", schema=None) as batch_op:
        batch_op.create_index(
            "uq_model_versions_job_id",
            ["job_id"],
            unique=True,
            sqlite_where=_JOB_ID_SET,
            postgresql_where=_JOB_ID_SET,
        )
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.add_column(sa.Column("guideline", sa.Text(), nullable=True))
        batch_op.add_column(
            sa.Column("guideline_updated_at", sa.DateTime(timezone=True), nullable=True)
        )


def downgrade() -> None:
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.drop_column("guideline_updated_at")
        batch_op.drop_column("guideline")
    with op.batch_alter_table("model_versions", schema=None) as batch_op:
        batch_op.drop_index("uq_model_versions_job_id")
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("fk_jobs_scan_id_scans"), type_="foreignkey")
        batch_op.create_foreign_key(
            batch_op.f("fk_jobs_scan_id_scans"), "scans", ["scan_id"], ["id"], ondelete="CASCADE"
        )
        batch_op.drop_constraint(batch_op.f("fk_jobs_parent_id_jobs"), type_="foreignkey")
        batch_op.drop_index(batch_op.f("ix_jobs_parent_id"))
        batch_op.drop_column("parent_id")
