"""``Client``: the SphereLabel REST API for scripts, typed with the server's own pydantic schemas.

The request and answer models are imported from ``server.schemas`` (defined once; a change of
the API is a change of the client, caught by mypy and the tests). That package imports the
enums of ``server.db`` and so SQLAlchemy, but never FastAPI, Starlette or torch: the client needs
the distribution's dependencies, nothing of the running server. A generated client from
``/openapi.json`` would duplicate every model and drift between releases.

Uploads (content check, streaming, batches) are in ``uploads``; job following in ``sse``.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import httpx
import numpy as np
from pydantic import BaseModel, TypeAdapter

from contracts.jobs import TrainOptions, TrainPayload
from server.schemas.jobs import JobCreate, JobDetail, JobRead
from server.schemas.labels import LabelVersionRead
from server.schemas.models import ModelVersionRead
from server.schemas.projects import ProjectCreate, ProjectRead
from server.schemas.review import ReviewItemRead
from server.schemas.scans import ScanDetail, ScanRead
from server.schemas.users import ApiTokenCreated, LoginToken, UserRead
from spherelabel.progress import ProgressFn, no_progress

from .errors import NotFound
from .settings import ClientSettings, api_base
from .transport import RetryPolicy, send

T = TypeVar("T", bound=BaseModel)
PAGE = 500
CHUNK = 1 << 20  # bytes per read of a streamed file (memory stays this size whatever the file)


@dataclass(frozen=True)
class LabelMask:
    """A scan's current mask: ``mask`` (H, W) uint8 class ids, 255 = unlabelled; ``version``
    (0 before the first save) and ``etag`` name it for the next save's If-Match."""

    mask: np.ndarray
    version: int
    etag: str


@dataclass(frozen=True)
class SavedLabels:
    """A save's answer: the new version; ``merged`` when the server merged the save with
    versions saved since its base (instead of answering 409)."""

    version: LabelVersionRead
    etag: str
    merged: bool


def png_bytes(array: np.ndarray) -> bytes:
    """A (H, W) uint8 array as a greyscale PNG."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(array, dtype=np.uint8), mode="L").save(out, "PNG")
    return out.getvalue()


class Client:
    """The API of one server as one user. ``server``: the server's URL (``…/api/v1`` may be
    included); ``token``: a login or API token. Both default to ``SPHERELABEL_SERVER`` /
    ``SPHERELABEL_TOKEN``, then the file ``spherelabel remote login`` wrote."""

    def __init__(
        self,
        server: str | None = None,
        token: str | None = None,
        *,
        policy: RetryPolicy | None = None,
        timeout: float = 60.0,
        settings: ClientSettings | None = None,
    ) -> None:
        found = (settings or ClientSettings()).resolved(server=server, token=token)
        self.server = found.server
        self.policy = policy or RetryPolicy()
        self.http = httpx.Client(base_url=api_base(found.server), timeout=timeout)
        if found.token:
            self.use_token(found.token)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def use_token(self, token: str) -> None:
        self.http.headers["Authorization"] = f"Bearer {token}"

    @property
    def token(self) -> str | None:
        value = self.http.headers.get("Authorization")
        return value.removeprefix("Bearer ") if value else None

    # -- plumbing -------------------------------------------------------------------------------
    def request(self, method: str, path: str, *, what: str = "", **kwargs: Any) -> httpx.Response:
        """Any API request (``path`` under /api/v1), with retries and typed errors."""
        return send(self.http, method, path, what=what or f"{method} {path}", policy=self.policy,
                    **kwargs)  # fmt: skip

    def get_json(self, path: str, **params: Any) -> Any:
        return self.request("GET", path, params=params).json()

    def post_json(self, path: str, body: Any, **kwargs: Any) -> Any:
        return self.request("POST", path, json=body, **kwargs).json()

    def _model(self, cls: type[T], method: str, path: str, **kwargs: Any) -> T:
        return cls.model_validate(self.request(method, path, **kwargs).json())

    def _models(self, cls: type[T], path: str, **params: Any) -> list[T]:
        """Every row of a paged list (limit/offset)."""
        rows: list[T] = []
        while True:
            page = self.get_json(path, **params, limit=PAGE, offset=len(rows))
            rows += [cls.model_validate(r) for r in page]
            if len(page) < PAGE:
                return rows

    # -- auth -----------------------------------------------------------------------------------
    def login(self, user: str, password: str) -> LoginToken:
        """Log in (a session token, used from now on)."""
        got = self._model(LoginToken, "POST", "/auth/login", what="log in",
                          data={"username": user, "password": password})  # fmt: skip
        self.use_token(got.access_token)
        return got

    def create_api_token(self, name: str, *, expires_days: int | None = None) -> ApiTokenCreated:
        """A long-lived API token of the current user (its secret is only in this answer)."""
        body = {"name": name, "expires_days": expires_days}
        return self._model(ApiTokenCreated, "POST", "/auth/tokens", json=body)

    def me(self) -> UserRead:
        return self._model(UserRead, "GET", "/auth/me", what="check the token")

    def health(self) -> dict[str, Any]:
        return dict(self.get_json("/health"))

    # -- projects and scans ---------------------------------------------------------------------
    def projects(self) -> list[ProjectRead]:
        return [ProjectRead.model_validate(p) for p in self.get_json("/projects")]

    def project(self, name_or_id: str | int) -> ProjectRead:
        """A project by name (or id); NotFound lists the names the user can see."""
        projects = self.projects()
        for p in projects:
            if p.name == str(name_or_id) or str(p.id) == str(name_or_id):
                return p
        names = ", ".join(sorted(p.name for p in projects)) or "none"
        raise NotFound(f"no project {name_or_id!r} on {self.server} (yours: {names})", status=404)

    def create_project(self, body: ProjectCreate | Mapping[str, Any]) -> ProjectRead:
        data = ProjectCreate.model_validate(body).model_dump(mode="json", exclude_unset=True)
        return self._model(ProjectRead, "POST", "/projects", json=data)

    def scans(
        self, project_id: int, *, status: str | None = None, source_sha256: str | None = None
    ) -> list[ScanRead]:
        params = {k: v for k, v in (("status", status), ("source_sha256", source_sha256)) if v}
        return self._models(ScanRead, f"/projects/{project_id}/scans", **params)

    def scan(self, scan_id: int) -> ScanDetail:
        return self._model(ScanDetail, "GET", f"/scans/{scan_id}")

    # -- labels ---------------------------------------------------------------------------------
    def labels(self, scan_id: int) -> LabelMask:
        from PIL import Image

        reply = self.request("GET", f"/scans/{scan_id}/labels")
        mask = np.array(Image.open(io.BytesIO(reply.content)), dtype=np.uint8)
        version = int(reply.headers.get("x-label-version", "0"))
        return LabelMask(mask=mask, version=version, etag=reply.headers.get("etag", f'"{version}"'))

    def save_labels(
        self,
        scan_id: int,
        mask: np.ndarray,
        *,
        base: LabelMask | int | str,
        verified: np.ndarray | None = None,
        source: str = "manual",
        message: str = "",
        tool: str | None = None,
        active_seconds: float | None = None,
        merge: bool = True,
    ) -> SavedLabels:
        """Save ``mask`` ((H, W) uint8, 255 = unlabelled) as a new version based on ``base`` (the
        mask it was edited from, its version number or ETag). On a stale base the server merges
        the pixels this mask changed onto the head (``merged``; GET the labels before building
        on it); pixels changed differently on both sides, or any stale base with ``merge=False``,
        raise VersionConflict (``current_version``)."""
        files: dict[str, tuple[str, bytes, str]] = {"mask": ("mask.png", png_bytes(mask),
                                                             "image/png")}  # fmt: skip
        if verified is not None:
            files["verified"] = ("verified.png", png_bytes(verified != 0), "image/png")
        return self._save("PUT", scan_id, base, files, source, message, tool, active_seconds,
                          merge, {})  # fmt: skip

    def save_patch(
        self,
        scan_id: int,
        patch: np.ndarray,
        *,
        row0: int,
        col0: int,
        base: LabelMask | int | str,
        verified: np.ndarray | None = None,
        source: str = "manual",
        message: str = "",
        tool: str | None = None,
        active_seconds: float | None = None,
        merge: bool = True,
    ) -> SavedLabels:
        """Save only a changed region: ``patch`` ((h, w) uint8 class ids) written at
        (``row0``, ``col0``) over ``base`` (columns wrap around the azimuth); merged and
        conflicting as ``save_labels``. A stroke uploads its box, not the whole mask."""
        files: dict[str, tuple[str, bytes, str]] = {"patch": ("patch.png", png_bytes(patch),
                                                              "image/png")}  # fmt: skip
        if verified is not None:
            files["verified"] = ("verified.png", png_bytes(verified != 0), "image/png")
        where = {"row0": str(row0), "col0": str(col0)}
        return self._save("PATCH", scan_id, base, files, source, message, tool, active_seconds,
                          merge, where)  # fmt: skip

    def save_pixels(
        self,
        scan_id: int,
        rows: Sequence[int] | np.ndarray,
        cols: Sequence[int] | np.ndarray,
        classes: Sequence[int] | np.ndarray | int,
        *,
        base: LabelMask | int | str,
        verified: bool | None = None,
        source: str = "manual",
        message: str = "",
        tool: str | None = None,
        active_seconds: float | None = None,
        merge: bool = True,
    ) -> SavedLabels:
        """Save scattered pixels: (``rows[i]``, ``cols[i]``) gets ``classes[i]``, or ``classes``
        itself for all of them when it is one int (255 = unlabelled), over ``base``; merged and
        conflicting as ``save_labels``. ``rows``/``cols``/``classes``: (n,) integers, n at most
        200,000 (``np.nonzero`` of a mask gives the first two); ``verified``: true or false sets
        those pixels' verified flag, None leaves it."""
        body: dict[str, Any] = {
            "rows": _int_list(rows, "rows"),
            "cols": _int_list(cols, "cols"),
            "verified": verified,
            "source": source,
            "message": message,
            "tool": tool,
            "active_seconds": active_seconds,
            "merge": merge,
        }
        if isinstance(classes, int | np.integer):
            body["class_id"] = int(classes)
        else:
            body["classes"] = _int_list(classes, "classes")
        reply = self.request("PATCH", f"/scans/{scan_id}/labels/pixels",
                             what=f"save labels ({scan_id})", headers={"If-Match": _tag(base)},
                             json=body)  # fmt: skip
        return _saved(reply)

    def _save(
        self,
        method: str,
        scan_id: int,
        base: LabelMask | int | str,
        files: dict[str, tuple[str, bytes, str]],
        source: str,
        message: str,
        tool: str | None,
        active_seconds: float | None,
        merge: bool,
        extra: dict[str, str],
    ) -> SavedLabels:
        data: dict[str, str] = {"source": source, "message": message, **extra}
        if tool is not None:
            data["tool"] = tool
        if active_seconds is not None:
            data["active_seconds"] = str(active_seconds)
        if not merge:
            data["merge"] = "false"
        reply = self.request(method, f"/scans/{scan_id}/labels", what=f"save labels ({scan_id})",
                             headers={"If-Match": _tag(base)}, files=files, data=data)  # fmt: skip
        return _saved(reply)

    def label_versions(self, scan_id: int) -> list[LabelVersionRead]:
        return self._models(LabelVersionRead, f"/scans/{scan_id}/labels/versions")

    def layer(self, scan_id: int, name: str) -> bytes:
        """A layer file as stored or rendered (``IRZ.png``, ``range.npy``, …): its bytes."""
        return self.request("GET", f"/scans/{scan_id}/layers/{name}").content

    def layer_array(self, scan_id: int, name: str) -> np.ndarray:
        """A layer as an array (``name`` without suffix; the server's ``.npy``)."""
        return np.load(io.BytesIO(self.layer(scan_id, f"{name}.npy")), allow_pickle=False)

    def review(
        self, project_id: int, *, status: str = "open", limit: int = 50
    ) -> list[ReviewItemRead]:
        rows = self.get_json("/review", project_id=project_id, status=status, limit=limit)
        return [ReviewItemRead.model_validate(r) for r in rows]

    # -- jobs and models ------------------------------------------------------------------------
    def submit(self, job: BaseModel | Mapping[str, Any]) -> JobRead:
        """Queue a job (``server.schemas.jobs``' TrainJob, ExportJob, … or the same as a dict)."""
        data = _JOB.validate_python(job if isinstance(job, Mapping) else job.model_dump())
        return self._model(JobRead, "POST", "/jobs", json=data.model_dump(mode="json"),
                           what=f"queue a {data.type} job")  # fmt: skip

    def train(
        self,
        project_id: int,
        *,
        members: int = 3,
        epochs: int = 50,
        scan_ids: Sequence[int] = (),
        base_model_version_id: int | None = None,
        options: TrainOptions | Mapping[str, Any] | None = None,
    ) -> JobRead:
        payload = TrainPayload(
            project_id=project_id, members=members, epochs=epochs, scan_ids=list(scan_ids),
            base_model_version_id=base_model_version_id,
            options=TrainOptions.model_validate(options or {}),
        )  # fmt: skip
        return self.submit({"type": "train", "payload": payload.model_dump()})

    def job(self, job_id: int) -> JobDetail:
        return self._model(JobDetail, "GET", f"/jobs/{job_id}", what=f"read job {job_id}")

    def jobs(self, **filters: Any) -> list[JobRead]:
        return [JobRead.model_validate(j) for j in self.get_json("/jobs", limit=1000, **filters)]

    def cancel(self, job_id: int) -> JobRead:
        return self._model(JobRead, "POST", f"/jobs/{job_id}/cancel")

    def follow(
        self, job_id: int, progress: ProgressFn = no_progress, *, check: bool = True
    ) -> JobRead:
        """Wait for a job through its server-sent events, reporting progress; its last state
        (JobFailed when it did not succeed, unless ``check`` is false)."""
        from .sse import follow_job

        return follow_job(self, job_id, progress, check=check)

    def models(self, project_id: int) -> list[ModelVersionRead]:
        rows = self.get_json(f"/projects/{project_id}/models")
        return [ModelVersionRead.model_validate(m) for m in rows]

    def import_model(
        self, project_id: int, files: Sequence[Path], name: str = ""
    ) -> ModelVersionRead:
        """Import member checkpoints (one ``.pt`` per member, in order) as a candidate version;
        a file that is none or does not fit the project is refused (Refused, 422, naming it).
        The files are read into memory so that a retried request sends them again."""
        parts = [("files", (Path(f).name, Path(f).read_bytes(), "application/octet-stream"))
                 for f in files]  # fmt: skip
        return self._model(ModelVersionRead, "POST", f"/projects/{project_id}/models",
                           files=parts, data={"name": name},
                           what=f"import a model into project {project_id}")  # fmt: skip

    def promote(self, model_id: int, *, refresh: bool = True) -> ModelVersionRead:
        """Make the version active; with ``refresh`` (the default) the server queues predict jobs
        of the scans not fully labelled (``jobs(type="predict")``)."""
        return self._model(ModelVersionRead, "POST", f"/models/{model_id}/promote",
                           params={"refresh": str(refresh).lower()},
                           what=f"promote model version {model_id}")  # fmt: skip

    # -- downloads ------------------------------------------------------------------------------
    def download(self, path: str, out_dir: Path, *, name: str | None = None) -> Path:
        """Stream a GET into ``out_dir`` (as ``<name>.part``, renamed when complete); the file
        is named ``name``, else as the server's Content-Disposition says, else the URL's end."""
        out_dir.mkdir(parents=True, exist_ok=True)
        reply = self.request("GET", path, what=f"download {path}", stream=True)
        try:
            target = out_dir / (name or attachment_name(reply) or path.rsplit("/", 1)[-1])
            part = target.with_name(target.name + ".part")
            with part.open("wb") as fh:
                for chunk in reply.iter_bytes(CHUNK):
                    fh.write(chunk)
        finally:
            reply.close()
        part.replace(target)
        return target

    def download_dataset(self, project_id: int, out_dir: Path) -> Path:
        """The project's dataset archive (every scan's current and verified mask, project.json,
        scans.json) as ``out_dir/<project>.zip``."""
        return self.download(f"/projects/{project_id}/export/dataset.zip", out_dir)

    def export_clouds(
        self,
        scan_ids: Iterable[int],
        out_dir: Path,
        *,
        fmt: str = "laz",
        label_version: int | None = None,
        progress: ProgressFn = no_progress,
    ) -> list[Path]:
        """Labelled point clouds: an export job for ``scan_ids``, followed, its files downloaded
        to ``out_dir``."""
        payload: dict[str, Any] = {"scan_ids": list(scan_ids), "format": fmt}
        if label_version is not None:
            payload["label_version"] = label_version
        job = self.submit({"type": "export", "payload": payload})
        done = self.follow(job.id, progress)
        return [
            self.download(f"/jobs/{done.id}/files/{f['name']}", out_dir, name=Path(f["name"]).name)
            for f in done.result.get("files", [])
        ]


def _tag(base: LabelMask | int | str) -> str:
    """The If-Match of a save based on ``base`` (a mask read, a version number or an ETag)."""
    return base.etag if isinstance(base, LabelMask) else str(base)


def _saved(reply: httpx.Response) -> SavedLabels:
    body = reply.json()
    return SavedLabels(
        version=LabelVersionRead.model_validate(body),
        etag=reply.headers.get("etag", f'"{body["version"]}"'),
        merged=bool(body.get("merged")),
    )


def _int_list(values: Sequence[int] | np.ndarray, what: str) -> list[int]:
    """(n,) integers (a list or any integer numpy array) as a JSON list."""
    arr = np.asarray(values)
    if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu"):
        raise TypeError(
            f"{what} must be a 1-D list or array of integers, got {arr.dtype}{arr.shape}"
        )
    return [int(v) for v in arr.tolist()]


def attachment_name(reply: httpx.Response) -> str | None:
    """The base name a Content-Disposition header gives (plain or RFC 5987), if any."""
    from urllib.parse import unquote

    header = reply.headers.get("content-disposition", "")
    for part in header.split(";"):
        key, _, value = part.strip().partition("=")
        if key == "filename*" and "''" in value:
            return Path(unquote(value.split("''", 1)[1])).name or None
        if key == "filename":
            return Path(value.strip('"')).name or None
    return None


_JOB: TypeAdapter[Any] = TypeAdapter(JobCreate)
