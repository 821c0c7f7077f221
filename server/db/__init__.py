"""The database layer: SQLAlchemy 2 models (one module per table group) and sessions.

Importing this package registers every table on ``Base.metadata`` (what Alembic compares against).
"""

from .base import Base, utcnow
from .ensembles import ModelStatus, ModelVersion, Prediction
from .jobs import Job, JobStatus, JobType
from .labels import AnnotationEvent, LabelSource, LabelVersion
from .members import MemberRole, ProjectMember
from .projects import Artefact, Project, Scan, ScanStatus
from .review import Resolution, ReviewItem, ReviewStatus
from .users import ApiToken, Role, TokenKind, User

__all__ = [
    "AnnotationEvent",
    "ApiToken",
    "Artefact",
    "Base",
    "Job",
    "JobStatus",
    "JobType",
    "LabelSource",
    "LabelVersion",
    "MemberRole",
    "ModelStatus",
    "ModelVersion",
    "Prediction",
    "Project",
    "ProjectMember",
    "Resolution",
    "ReviewItem",
    "ReviewStatus",
    "Role",
    "Scan",
    "ScanStatus",
    "TokenKind",
    "User",
    "utcnow",
]
