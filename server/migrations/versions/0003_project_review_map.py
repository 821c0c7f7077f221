"""The uncertainty map a project's review queue is cut from (``projects.review_map``).

``mutual_info`` (the paper's epistemic uncertainty, and what every queue so far used) or
``entropy`` (predictive entropy). Existing projects get ``mutual_info``.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14 07:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column(
                "review_map", sa.String(length=16), server_default="mutual_info", nullable=False
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.drop_column("review_map")
