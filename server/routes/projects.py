"""Projects: class schema and processing parameters shared by their scans."""

from __future__ import annotations

from fastapi import APIRouter, status

from ..deps import AdminUser, AnnotatorUser, CuratorUser, ProjectCurator, ProjectMember, SessionDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.projects import (
    GuidelineRead,
    GuidelineUpdate,
    ProjectCreate,
    ProjectRead,
    ProjectUpdate,
)
from ..services import projects as service
from .params import PathId

router = APIRouter(prefix="/projects", tags=["projects"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown project"}}


@router.get("", response_model=list[ProjectRead])
def list_projects(user: AnnotatorUser, session: SessionDep) -> list[ProjectRead]:
    """The projects the user is a member of (admins: every project)."""
    projects = service.list_projects(session, user=user)
    counts = service.scan_counts(session, [p.id for p in projects])
    return [service.to_read(p, counts.get(p.id, 0)) for p in projects]


@router.post(
    "",
    response_model=ProjectRead,
    status_code=status.HTTP_201_CREATED,
    responses={
        409: {"model": Problem, "description": "name taken"},
        422: {"model": Problem, "description": "invalid schema, grid, features or stacks"},
    },
)
def create_project(body: ProjectCreate, user: CuratorUser, session: SessionDep) -> ProjectRead:
    """Create a project; the class schema and parameters are copied into it (never drift).
    The creator becomes its curator member."""
    return service.to_read(service.create_project(session, body=body, user=user), 0)


@router.get("/{project_id}", response_model=ProjectRead, responses=NOT_FOUND)
def get_project(project_id: PathId, user: ProjectMember, session: SessionDep) -> ProjectRead:
    project = service.get_project(session, project_id=project_id)
    return service.to_read(project, service.scan_counts(session, [project_id]).get(project_id, 0))


@router.patch(
    "/{project_id}",
    response_model=ProjectRead,
    responses={**NOT_FOUND, 409: {"model": Problem, "description": "a new grid, but scans exist"}},
)
def update_project(
    project_id: PathId, body: ProjectUpdate, user: ProjectCurator, session: SessionDep
) -> ProjectRead:
    """Change the description, the review map or (while it has no scan) the grid (curators)."""
    project = service.update_project(
        session,
        project_id=project_id,
        description=body.description,
        review_map=body.review_map,
        grid=body.grid,
    )
    return service.to_read(project, service.scan_counts(session, [project_id]).get(project_id, 0))


@router.delete("/{project_id}", status_code=status.HTTP_204_NO_CONTENT, responses=NOT_FOUND)
def delete_project(project_id: PathId, user: AdminUser, session: SessionDep) -> None:
    """Delete a project with its scans, labels, models and jobs (stored blobs are kept)."""
    service.delete_project(session, project_id=project_id)


@router.get("/{project_id}/guideline", response_model=GuidelineRead, responses=NOT_FOUND)
def get_guideline(project_id: PathId, user: ProjectMember, session: SessionDep) -> GuidelineRead:
    """The project's annotation guideline as Markdown ("" while none was written)."""
    return service.guideline(service.get_project(session, project_id=project_id))


@router.put(
    "/{project_id}/guideline",
    response_model=GuidelineRead,
    responses={
        **NOT_FOUND,
        413: {"model": Problem, "description": "request body too large"},
        422: {"model": Problem, "description": "markdown longer than 100,000 characters"},
    },
)
def put_guideline(
    project_id: PathId, body: GuidelineUpdate, user: ProjectCurator, session: SessionDep
) -> GuidelineRead:
    """Replace the annotation guideline (Markdown, up to 100,000 characters)."""
    return service.set_guideline(session, project_id=project_id, markdown=body.markdown)
