"""Project membership: who may see a project and what they may do in it.

Global admins see and manage every project without a membership. Everyone else works only in
the projects they are members of, with their per-project role (annotator or curator). A project
a user is not a member of answers exactly as one that does not exist (404), so ids reveal
nothing; a member whose project role is too low gets 403.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import sqlalchemy as sa
from sqlalchemy import ColumnExpressionArgument
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..db import (
    Job,
    MemberRole,
    ModelVersion,
    Project,
    ProjectMember,
    ReviewItem,
    ReviewStatus,
    Role,
    Scan,
    User,
)
from ..db.session import begin_write
from ..errors import ApiError, Conflict, Forbidden, Invalid, NotFound
from ..schemas.members import MemberRead

Scope = Literal["project", "scan", "job", "item", "model"]
"""What a path id names; each names its project (a scan's, a job's, a review item's, ...)."""

_OWNED: dict[str, tuple[type[Scan | Job | ReviewItem | ModelVersion], str]] = {
    "scan": (Scan, "scan"),
    "job": (Job, "job"),
    "item": (ReviewItem, "review item"),
    "model": (ModelVersion, "model version"),
}


def _member_role(
    project_id: ColumnExpressionArgument[int | None], user: User
) -> sa.ScalarSelect[MemberRole]:
    return (
        sa.select(ProjectMember.role)
        .where(ProjectMember.project_id == project_id, ProjectMember.user_id == user.id)
        .scalar_subquery()
    )


def _check(user: User, project_id: int | None, role: MemberRole | None, needed: Role) -> Role:
    """The user's effective role in the project; Forbidden when below ``needed``."""
    have = Role.admin if user.role is Role.admin else role.role if role is not None else None
    if have is None or project_id is None:  # the caller turns this into its NotFound
        raise LookupError
    if not have.allows(needed):
        raise Forbidden(
            f"this needs the {needed.value} role in project {project_id}; "
            f"{user.name!r} is {have.value} there",
            required_role=needed.value,
        )
    return have


def require(session: Session, *, user: User, project_id: int, role: Role = Role.annotator) -> Role:
    """The user's effective role in ``project_id``: NotFound for a non-member (as for a project
    that does not exist), Forbidden for a member below ``role``."""
    return require_for(session, user=user, scope="project", ident=project_id, role=role)[1]


def require_for(
    session: Session, *, user: User, scope: Scope, ident: int, role: Role = Role.annotator
) -> tuple[int, Role]:
    """(project id, effective role) of the project that ``ident`` (a ``scope`` id) belongs to, in
    one query; NotFound for an unknown id or a non-member, Forbidden for a member below
    ``role``. A scan's row is loaded whole and kept in ``session.info["guarded_scan"]``: the
    route reads it next, from the identity map instead of a second query."""
    what = "project" if scope == "project" else _OWNED[scope][1]
    project_id: int | None
    if scope == "scan":
        found = session.execute(
            sa.select(Scan, _member_role(Scan.project_id, user)).where(Scan.id == ident)
        ).one_or_none()
        scan, member = (None, None) if found is None else found
        session.info["guarded_scan"] = scan
        project_id = None if scan is None else scan.project_id
    else:
        project_col: ColumnExpressionArgument[int | None]
        if scope == "project":
            project_col, id_col = Project.id, Project.id
        else:
            model = _OWNED[scope][0]
            project_col, id_col = model.project_id, model.id
        query = sa.select(project_col, _member_role(project_col, user)).where(id_col == ident)
        row = session.execute(query).one_or_none()
        project_id, member = (None, None) if row is None else row
    try:
        have = _check(user, project_id, member, role)
    except LookupError:
        raise NotFound(f"{what} {ident} does not exist") from None
    assert project_id is not None  # _check refuses a missing project
    return project_id, have


def require_scans(
    session: Session, *, user: User, scan_ids: Sequence[int], role: Role = Role.annotator
) -> None:
    """``require`` for the projects of several scans (one query): scans of projects the user
    is not a member of are reported as not existing; unknown ids are left to the caller."""
    if not scan_ids:
        return
    rows = session.execute(
        sa.select(Scan.id, Scan.project_id, _member_role(Scan.project_id, user)).where(
            Scan.id.in_(set(scan_ids))
        )
    )
    hidden = []
    for scan_id, project_id, member in rows:
        try:
            _check(user, project_id, member, role)
        except LookupError:
            hidden.append(scan_id)
    if hidden:
        raise NotFound(f"scan(s) {sorted(hidden)[:20]} do not exist")


def effective_role(session: Session, *, user: User, project_id: int) -> Role | None:
    """The user's role in the project (admin for global admins); None for a non-member."""
    if user.role is Role.admin:
        return Role.admin
    role = session.scalar(
        sa.select(ProjectMember.role).where(
            ProjectMember.project_id == project_id, ProjectMember.user_id == user.id
        )
    )
    return None if role is None else role.role


def visible_project_ids(
    session: Session, *, user: User, role: Role = Role.annotator
) -> list[int] | None:
    """The projects the user is a member of with at least ``role``; None (all) for admins."""
    if user.role is Role.admin:
        return None
    allowed = [r for r in MemberRole if r.role.allows(role)]
    return list(
        session.scalars(
            sa.select(ProjectMember.project_id).where(
                ProjectMember.user_id == user.id, ProjectMember.role.in_(allowed)
            )
        )
    )


def is_member(session: Session, *, user_id: int, project_id: int) -> bool:
    return (
        session.scalar(
            sa.select(ProjectMember.id).where(
                ProjectMember.project_id == project_id, ProjectMember.user_id == user_id
            )
        )
        is not None
    )


def assignable_users(session: Session, *, user: User, project_id: int | None) -> list[User]:
    """Active members of ``project_id`` (the caller must curate it), or without it of every
    project the caller curates; admins without a project: every active annotator and curator."""
    q = sa.select(User).where(User.active.is_(True)).order_by(User.name)
    if project_id is not None:
        require(session, user=user, project_id=project_id, role=Role.curator)
        projects: list[int] | None = [project_id]
    else:
        projects = visible_project_ids(session, user=user, role=Role.curator)
    if projects is None:
        return list(session.scalars(q.where(User.role.in_([Role.annotator, Role.curator]))))
    members = sa.select(ProjectMember.user_id).where(ProjectMember.project_id.in_(projects))
    return list(session.scalars(q.where(User.id.in_(members))))


def new_membership(*, project: Project, user: User, role: MemberRole) -> ProjectMember:
    """A membership row for a project being created (flushed with it)."""
    return ProjectMember(project_id=project.id, user_id=user.id, role=role)


def _read(member: ProjectMember, user: User) -> MemberRead:
    return MemberRead(
        user_id=user.id,
        user=user.name,
        role=member.role,
        global_role=user.role.value,
        active=user.active,
        created_at=member.created_at,
    )


def list_members(session: Session, *, project_id: int) -> list[MemberRead]:
    rows = session.execute(
        sa.select(ProjectMember, User)
        .join(User, User.id == ProjectMember.user_id)
        .where(ProjectMember.project_id == project_id)
        .order_by(User.name)
    )
    return [_read(m, u) for m, u in rows]


def _user_named(session: Session, name: str, missing: type[ApiError]) -> User:
    user = session.scalar(sa.select(User).where(User.name == name))
    if user is None:
        session.rollback()
        raise missing(f"no user is named {name!r}")
    return user


def _curators(session: Session, project_id: int) -> int:
    return int(
        session.scalar(
            sa.select(sa.func.count()).where(
                ProjectMember.project_id == project_id, ProjectMember.role == MemberRole.curator
            )
        )
        or 0
    )


def _lock_members(session: Session, project_id: int) -> None:
    """Serialise membership changes of one project (two curators demoting each other at once
    must leave one): BEGIN IMMEDIATE on SQLite, the project row locked on PostgreSQL."""
    begin_write(session)
    session.execute(sa.select(Project.id).where(Project.id == project_id).with_for_update())


def add_member(
    session: Session, *, project_id: int, user_name: str, role: MemberRole
) -> MemberRead:
    """Add ``user_name`` with ``role``, or change the role of a member (409 when that would
    leave the project without a curator)."""
    _lock_members(session, project_id)
    user = _user_named(session, user_name, Invalid)
    member = session.scalar(
        sa.select(ProjectMember).where(
            ProjectMember.project_id == project_id, ProjectMember.user_id == user.id
        )
    )
    if member is None:
        member = ProjectMember(project_id=project_id, user_id=user.id, role=role)
        session.add(member)
    elif member.role != role:
        if member.role is MemberRole.curator and _curators(session, project_id) <= 1:
            session.rollback()
            raise Conflict(f"{user_name!r} is the project's last curator: add another first")
        member.role = role
    try:
        session.commit()
    except IntegrityError:  # added by someone else meanwhile
        session.rollback()
        raise Conflict(f"{user_name!r} was added to the project meanwhile: try again") from None
    return _read(member, user)


def remove_member(session: Session, *, project_id: int, user_name: str) -> None:
    """Remove a member; 409 for the project's last curator, 404 for a non-member."""
    _lock_members(session, project_id)
    user = _user_named(session, user_name, NotFound)
    member = session.scalar(
        sa.select(ProjectMember).where(
            ProjectMember.project_id == project_id, ProjectMember.user_id == user.id
        )
    )
    if member is None:
        session.rollback()
        raise NotFound(f"{user_name!r} is not a member of project {project_id}")
    if member.role is MemberRole.curator and _curators(session, project_id) <= 1:
        session.rollback()
        raise Conflict(f"{user_name!r} is the project's last curator: add another first")
    session.delete(member)
    # review items waiting for them go back to the queue: only members are assigned work
    session.execute(
        sa.update(ReviewItem)
        .where(
            ReviewItem.project_id == project_id,
            ReviewItem.assignee_id == user.id,
            ReviewItem.status != ReviewStatus.resolved,
        )
        .values(assignee_id=None, status=ReviewStatus.open, claimed_at=None)
    )
    session.commit()
