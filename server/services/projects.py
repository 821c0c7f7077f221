"""Projects: create with validated parameters, list, read, delete."""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from spherelabel.errors import ConfigError
from spherelabel.projection import GridParams
from spherelabel.schemas import ClassSchema, load_schema
from spherelabel.stacks import resolve_all

from ..db import MemberRole, Project, Scan, User, utcnow
from ..db.session import begin_write
from ..errors import Conflict, Invalid, NotFound
from ..schemas.projects import ClassInfo, GuidelineRead, ProjectCreate, ProjectRead
from . import members as members_service


def feature_params(overrides: dict[str, Any]) -> Any:
    """``spherelabel.features.FeatureParams`` from overrides; bad values raise ConfigError."""
    from pydantic import ValidationError

    from spherelabel.features import FeatureParams

    try:
        return FeatureParams.model_validate(overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "features"
        raise ConfigError(f"features {where}: {first['msg']}") from None


def class_schema(project: Project) -> ClassSchema:
    return ClassSchema.model_validate(project.class_schema)


def grid_of(project: Project) -> GridParams:
    return GridParams.model_validate(project.grid)


def create_project(session: Session, *, body: ProjectCreate, user: User) -> Project:
    if body.class_schema is not None:
        try:
            schema = ClassSchema.model_validate(body.class_schema)
        except ValueError as exc:
            raise Invalid(f"invalid class schema: {exc}".splitlines()[0]) from None
    else:
        schema = load_schema(body.schema_name)
    stacks = [s.name for s in resolve_all(body.stacks)]
    features = feature_params(body.features)
    project = Project(
        name=body.name,
        description=body.description,
        class_schema=schema.model_dump(mode="json"),
        grid=body.grid.model_dump(mode="json"),
        features=features.model_dump(mode="json"),
        maps={"params": body.maps.model_dump(mode="json"), "stacks": stacks},
        review_map=body.review_map,
        created_by_id=user.id,
    )
    begin_write(session)
    session.add(project)
    try:
        session.flush()
        session.add(
            members_service.new_membership(project=project, user=user, role=MemberRole.curator)
        )
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"a project named {body.name!r} exists already") from None
    return project


def get_project(session: Session, *, project_id: int) -> Project:
    project = session.get(Project, project_id)
    if project is None:
        raise NotFound(f"project {project_id} does not exist")
    return project


def list_projects(session: Session, *, user: User) -> list[Project]:
    """The projects ``user`` is a member of (admins: all)."""
    q = sa.select(Project).order_by(Project.id)
    visible = members_service.visible_project_ids(session, user=user)
    if visible is not None:
        q = q.where(Project.id.in_(visible))
    return list(session.scalars(q))


def update_project(
    session: Session,
    *,
    project_id: int,
    description: str | None = None,
    review_map: str | None = None,
    grid: GridParams | None = None,
) -> Project:
    """Change what is given; the grid only while the project has no scan (Conflict)."""
    begin_write(session)
    project = get_project(session, project_id=project_id)
    if grid is not None:
        scans = scan_counts(session, [project_id]).get(project_id, 0)
        if scans:
            raise Conflict(
                f"project {project.name!r} has {scans} scan(s) whose label masks are on its grid: "
                "create a new project for another grid"
            )
        project.grid = grid.model_dump(mode="json")
    if description is not None:
        project.description = description
    if review_map is not None:
        project.review_map = review_map
    session.commit()
    return project


def delete_project(session: Session, *, project_id: int) -> None:
    begin_write(session)
    project = get_project(session, project_id=project_id)
    session.delete(project)
    session.commit()


def guideline(project: Project) -> GuidelineRead:
    return GuidelineRead(markdown=project.guideline or "", updated_at=project.guideline_updated_at)


def set_guideline(session: Session, *, project_id: int, markdown: str) -> GuidelineRead:
    """Replace the project's annotation guideline (Markdown, stored as sent)."""
    begin_write(session)
    project = get_project(session, project_id=project_id)
    project.guideline, project.guideline_updated_at = markdown, utcnow()
    session.commit()
    return guideline(project)


def scan_counts(session: Session, project_ids: list[int]) -> dict[int, int]:
    rows = session.execute(
        sa.select(Scan.project_id, sa.func.count())
        .where(Scan.project_id.in_(project_ids))
        .group_by(Scan.project_id)
    )
    return {pid: int(n) for pid, n in rows}


def to_read(project: Project, scan_count: int) -> ProjectRead:
    schema = class_schema(project)
    return ProjectRead(
        id=project.id,
        name=project.name,
        description=project.description,
        schema_name=schema.name,
        classes=[ClassInfo(id=c.id, name=c.name, color=c.color) for c in schema.classes],
        void=schema.void,
        grid=project.grid,
        shape=grid_of(project).shape,
        features=project.features,
        maps=project.maps["params"],
        stacks=project.maps["stacks"],
        review_map=project.review_map,  # a ReviewMap: checked on write, validated here
        scan_count=scan_count,
        created_at=project.created_at,
    )
