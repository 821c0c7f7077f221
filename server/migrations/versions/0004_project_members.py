"""Project membership (``project_members``): per-project roles, annotator or curator.

Nothing breaks on upgrade: every existing user becomes a member of every existing project with
their global role (admins, who need no membership, as curators).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-19 20:30:00
"""

from collections.abc import Sequence
from datetime import UTC, datetime

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    members = op.create_table(
        "project_members",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column(
            "role",
            sa.Enum(
                "annotator",
                "curator",
                name="member_role",
                native_enum=False,
                create_constraint=True,
                length=16,
            ),
            nullable=False,
        ),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["project_id"],
            ["projects.id"],
            name=op.f("fk_project_members_project_id_projects"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["user_id"],
            ["users.id"],
            name=op.f("fk_project_members_user_id_users"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_project_members")),
        sa.UniqueConstraint(
            "project_id", "user_id", name=op.f("uq_project_members_project_id_user_id")
        ),
    )
    with op.batch_alter_table("project_members", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_project_members_user_id"), ["user_id"], unique=False)

    users = sa.table("users", sa.column("id", sa.Integer()), sa.column("role", sa.String()))
    projects = sa.table("projects", sa.column("id", sa.Integer()))
    now = sa.literal(datetime.now(UTC), sa.DateTime(timezone=True))
    role = sa.case((users.c.role == "annotator", "annotator"), else_="curator")
    everyone = sa.select(projects.c.id, users.c.id, role, now).select_from(
        projects.join(users, sa.true())
    )
    op.execute(
        members.insert().from_select(["project_id", "user_id", "role", "created_at"], everyone)
    )


def downgrade() -> None:
    with op.batch_alter_table("project_members", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_project_members_user_id"))
    op.drop_table("project_members")
