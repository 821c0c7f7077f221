"""Scans: storing an upload or an import-folder file byte-identical, checking it as a scan,
registering one row per scan it holds with a queued ingest job; listing with progress; deleting;
giving a scan its scanner position (which ingests it again).

The door's check is bounded (``spherelabel.io.probe``: headers only, memory independent of the
file's size) and runs before any row or blob is written, so a refused file leaves nothing behind.
Its errors name the file as the user sent it, in the words ``spherelabel info`` uses; no server
path appears in any message. The full read happens in the ingest job, whose failures (e.g. a bad
value deep inside a text file) end as a ``failed`` scan with the reader's message.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from contracts.jobs import IngestPayload
from spherelabel.errors import SphereLabelError
from spherelabel.io import FORMATS, ScanHead, detect_format, probe
from spherelabel.scan import Scan as CloudScan
from spherelabel.scanner_pose import resolve_scanner_pose

from ..db import Job, JobType, LabelVersion, Project, Scan, ScanStatus, User
from ..db.session import begin_write
from ..errors import Conflict, Invalid, NotFound, TooLarge
from ..schemas.scans import ImportFile, ScanDetail, ScanRead
from ..settings import Settings
from ..storage import BlobRef, BlobWriter, Storage
from . import jobs as jobs_service
from . import projects as projects_service

GIVEN_POSITION = "given_position"
"""Key of ``Scan.stats`` holding the scanner position a user gave ([x, y, z], file coordinates)."""
SCANNER_POSITION_HINT = (
    'PATCH /api/v1/scans/{id} with {"scanner_position": [x, y, z]} (file coordinates), or upload '
    "with ?scanner_position=x,y,z"
)
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_SUFFIXES = {s for f in FORMATS.values() for s in f.suffixes}


def safe_filename(name: str) -> str:
    """The base name of ``name`` with only [A-Za-z0-9._-]; never a path, never hidden."""
    base = re.split(r"[/\\]", name.strip())[-1]
    safe = _UNSAFE.sub("_", base).lstrip("._")[:128]
    if not safe:
        raise Invalid(
            f"file name {name!r} has no usable base name",
            hint="pass ?filename=plot3.laz (the suffix tells the format)",
        )
    return safe


def check_upload_size(declared: int | None, settings: Settings) -> None:
    if declared is not None and declared > settings.max_upload_bytes:
        raise TooLarge(
            f"the upload has {declared:,} bytes, over the limit of {settings.max_upload_bytes:,}",
            limit=settings.max_upload_bytes,
        )


def public_error(exc: SphereLabelError, *, shown: str, hidden: Path) -> SphereLabelError:
    """``exc`` naming the file ``shown`` (as the user sent it) instead of the server's copy under
    ``hidden``; any mention of ``hidden`` (a library quoting its path) is replaced too."""

    def clean(text: str) -> str:
        for secret in (str(hidden / shown), str(hidden), str(hidden.resolve())):
            text = text.replace(secret, shown)
        return text

    out = type(exc)(clean(exc.problem), path=shown, hint=clean(exc.hint))
    out.__cause__ = None
    return out


def parse_position(text: str | None) -> tuple[float, float, float] | None:
    """``"x,y,z"`` (a query parameter) -> three finite numbers; Invalid otherwise."""
    if text is None or not text.strip():
        return None
    parts = text.replace(" ", "").split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise Invalid(
            f"scanner_position must be three numbers x,y,z in the file's coordinates, got {text!r}"
        )
    return values[0], values[1], values[2]


def _probe(path: Path, shown: str, settings: Settings) -> tuple[str, list[ScanHead]]:
    """Format and per-scan headers of a complete file, in bounded memory; SphereLabelError naming
    ``shown`` if the headers say it is not a scan."""
    try:
        return probe(path, max_bytes=settings.max_upload_bytes)
    except SphereLabelError as exc:
        raise public_error(exc, shown=shown, hidden=path.parent) from None


def _check_position(
    heads: list[ScanHead], position: Sequence[float] | None, shown: str
) -> list[float] | None:
    """The given position as stored; refused for a multi-scan file, and when the header's
    bounds show it far from the points (the core's rule, applied to the bounding box)."""
    if position is None:
        return None
    if len(heads) != 1:
        raise Invalid(
            f"{shown}: scanner_position applies to a file of one scan, this one holds "
            f"{len(heads)} (each has its pose in the file)"
        )
    if heads[0].bounds is not None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in heads[0].bounds)
        corners = np.array([[(lo, hi)[k >> i & 1][i] for i in range(3)] for k in range(8)])
        box = CloudScan(xyz=(corners - lo).astype(np.float32), offset=lo)
        try:
            resolve_scanner_pose(box, given=position)
        except SphereLabelError as exc:
            raise type(exc)(exc.problem, path=shown, hint=exc.hint) from None
    return [float(v) for v in position]


def _scan_names(heads: list[ScanHead], name: str | None) -> list[str]:
    if not name:
        return [h.name[:255] for h in heads]
    return [name] if len(heads) == 1 else [f"{name}/scan{i}"[:255] for i in range(len(heads))]


def _check_names_free(session: Session, project: Project, names: list[str]) -> None:
    taken = list(
        session.scalars(
            sa.select(Scan.name).where(Scan.project_id == project.id, Scan.name.in_(names))
        )
    )
    if taken:
        shown = ", ".join(repr(n) for n in taken)
        raise Conflict(f"project {project.name!r} has a scan named {shown} already")


def register_file(
    session: Session,
    storage: Storage,
    settings: Settings,
    *,
    project_id: int,
    writer: BlobWriter,
    filename: str,
    name: str | None,
    user: User,
    import_labels: bool = True,
    scanner_position: Sequence[float] | None = None,
) -> list[Scan]:
    """Check the complete temp file of ``writer`` (headers), store it, add scans + ingest jobs.

    The writer is committed only once the file passed and its scan names are free; rows are
    added in one transaction. ``import_labels``: the file's labels become label version 1 (else
    only the ground truth). ``scanner_position``: [x, y, z] in the file's coordinates, for a
    file of one scan (the ingest job uses it instead of the file's pose or an estimate).
    """
    project = projects_service.get_project(session, project_id=project_id)
    session.commit()  # no transaction stays open while the file is checked
    safe = safe_filename(filename)
    writer.flush()
    with storage.temp_dir() as work:
        named = Path(work) / safe
        os.link(writer.temp_path, named)  # the readers look at the suffix
        fmt, heads = _probe(named, safe, settings)  # points and labels are read at ingest
    given = _check_position(heads, scanner_position, safe)
    names = _scan_names(heads, name)
    _check_names_free(session, project, names)
    session.commit()
    blob = writer.commit()
    return _add_scans(
        session, settings, project, blob, safe, fmt, heads, names, user, import_labels, given
    )


def _add_scans(
    session: Session,
    settings: Settings,
    project: Project,
    blob: BlobRef,
    source_name: str,
    fmt: str,
    heads: list[ScanHead],
    names: list[str],
    user: User,
    import_labels: bool,
    given: list[float] | None,
) -> list[Scan]:
    begin_write(session)  # the check took a while: start a fresh transaction as a writer
    rows = []
    for index, (head, scan_name) in enumerate(zip(heads, names, strict=True)):
        stats: dict[str, object] = {
            "source": {"name": head.name, "points": head.points, "has_pose": head.has_pose}
        }
        if given is not None:
            stats[GIVEN_POSITION] = given
        rows.append(
            Scan(
                project_id=project.id,
                name=scan_name,
                source_name=source_name,
                source_format=fmt,
                source_sha256=blob.sha256,
                source_bytes=blob.size,
                source_index=index,
                status=ScanStatus.queued,
                stats=stats,
                created_by_id=user.id,
            )
        )
    session.add_all(rows)
    try:
        session.flush()
        jobs = [
            jobs_service.new_job(
                type=JobType.ingest,
                payload=IngestPayload(scan_id=scan.id, import_labels=import_labels),
                user=user,
                project_id=project.id,
                scan_id=scan.id,
            )
            for scan in rows
        ]
        session.add_all(jobs)
        session.commit()
    except IntegrityError:  # a concurrent upload took a name since the check (its blob: gc)
        session.rollback()
        taken = ", ".join(repr(s.name) for s in rows)
        raise Conflict(f"project {project.name!r} has a scan named {taken} already") from None
    jobs_service.enqueue(settings, [j.id for j in jobs])
    return rows


def import_path(settings: Settings, relative: str) -> Path:
    """A file inside the import folder; anything else (absolute, .., symlink out) is refused."""
    if settings.import_dir is None:
        raise Invalid("the server has no import folder", hint="set SPHERELABEL_IMPORT_DIR")
    root = settings.import_dir.resolve()
    if Path(relative).is_absolute() or "\x00" in relative:
        raise Invalid(f"{relative!r}: give a path relative to the import folder")
    path = (root / relative).resolve()
    if not path.is_relative_to(root):
        raise Invalid(f"{relative!r} is outside the import folder")
    if not path.is_file():
        raise NotFound(f"{relative!r} is not a file in the import folder")
    return path


def register_import(
    session: Session,
    storage: Storage,
    settings: Settings,
    *,
    project_id: int,
    relative: str,
    name: str | None,
    user: User,
    import_labels: bool = True,
    scanner_position: Sequence[float] | None = None,
) -> list[Scan]:
    path = import_path(settings, relative)
    projects_service.get_project(session, project_id=project_id)
    check_upload_size(path.stat().st_size, settings)
    writer = storage.writer(limit=settings.max_upload_bytes)
    try:
        with path.open("rb") as fh:
            while chunk := fh.read(1 << 20):
                writer.write(chunk)
        return register_file(
            session,
            storage,
            settings,
            project_id=project_id,
            writer=writer,
            filename=path.name,
            name=name,
            user=user,
            import_labels=import_labels,
            scanner_position=scanner_position,
        )
    finally:
        writer.discard()


def list_import_files(settings: Settings, *, limit: int = 1000) -> list[ImportFile]:
    if settings.import_dir is None:
        raise Invalid("the server has no import folder", hint="set SPHERELABEL_IMPORT_DIR")
    root = settings.import_dir.resolve()
    out: list[ImportFile] = []
    for path in sorted(root.rglob("*")):
        if len(out) >= limit:
            break
        if path.suffix.lower() not in _SUFFIXES or not path.is_file():
            continue
        if not path.resolve().is_relative_to(root):
            continue
        try:
            fmt: str | None = detect_format(path)
        except SphereLabelError:
            fmt = None
        out.append(
            ImportFile(path=str(path.relative_to(root)), bytes=path.stat().st_size, format=fmt)
        )
    return out


def get_scan(session: Session, *, scan_id: int) -> Scan:
    scan = session.get(Scan, scan_id)
    if scan is None:
        raise NotFound(f"scan {scan_id} does not exist")
    return scan


def list_scans(
    session: Session,
    *,
    project_id: int,
    status: ScanStatus | None = None,
    source_sha256: str | None = None,
    limit: int = 500,
    offset: int = 0,
) -> list[Scan]:
    """``source_sha256``: only the scans stored from a file of that content (the column is
    indexed), so a client can skip a file the project holds already."""
    projects_service.get_project(session, project_id=project_id)
    q = sa.select(Scan).where(Scan.project_id == project_id).order_by(Scan.id)
    if status is not None:
        q = q.where(Scan.status == status)
    if source_sha256 is not None:
        q = q.where(Scan.source_sha256 == source_sha256)
    return list(session.scalars(q.limit(limit).offset(offset)))


def delete_scan(session: Session, *, scan_id: int) -> None:
    """Delete the scan's rows (labels, artefacts cascade); blobs stay (may be shared). Its jobs
    stay in the history without the scan; unfinished ones fail with "the scan was deleted"."""
    begin_write(session)
    scan = get_scan(session, scan_id=scan_id)
    jobs_service.fail_unfinished_for_scan(session, scan_id=scan_id)
    session.delete(scan)
    session.commit()


def set_scanner_position(
    session: Session,
    settings: Settings | None,
    *,
    scan_id: int,
    position: Sequence[float] | None,
    user: User,
) -> Scan:
    """Store the scanner position a user gave ([x, y, z] file coordinates; None: use the file's
    pose or an estimate again) and ingest the scan again (a new ingest job; the scan is queued).

    Refused (409) while the scan is being ingested, and for a scan with label versions: its masks
    are on the current projection (delete it and upload it again with the position)."""
    begin_write(session)
    scan = get_scan(session, scan_id=scan_id)
    if scan.status in (ScanStatus.queued, ScanStatus.processing):
        raise Conflict(f"scan {scan_id} is being ingested: give its position once that ended")
    versions = session.scalar(
        sa.select(sa.func.count(LabelVersion.id)).where(LabelVersion.scan_id == scan_id)
    )
    if versions:
        raise Conflict(
            f"scan {scan_id} has {versions} label version(s) on its current projection: delete "
            "it and upload the file again with ?scanner_position=x,y,z"
        )
    stats = {k: v for k, v in scan.stats.items() if k != GIVEN_POSITION}
    if position is not None:
        stats[GIVEN_POSITION] = [float(v) for v in position]
    previous = _ingest_jobs(session, [scan_id]).get(scan_id)
    import_labels = True if previous is None else bool(previous.payload.get("import_labels", True))
    scan.stats = stats
    scan.status, scan.error = ScanStatus.queued, None
    job = jobs_service.new_job(
        type=JobType.ingest,
        payload=IngestPayload(scan_id=scan_id, import_labels=import_labels),
        user=user,
        project_id=scan.project_id,
        scan_id=scan_id,
    )
    session.add(job)
    session.commit()
    jobs_service.enqueue(settings, [job.id])
    return scan


def _ingest_jobs(session: Session, scan_ids: list[int]) -> dict[int, Job]:
    if not scan_ids:
        return {}
    newest = (
        sa.select(sa.func.max(Job.id))
        .where(Job.type == JobType.ingest, Job.scan_id.in_(scan_ids))
        .group_by(Job.scan_id)
    )
    return {
        j.scan_id: j for j in session.scalars(sa.select(Job).where(Job.id.in_(newest))) if j.scan_id
    }


def to_reads(session: Session, scans: list[Scan]) -> list[ScanRead]:
    jobs = _ingest_jobs(session, [s.id for s in scans])
    return [_read(s, jobs.get(s.id), ScanRead) for s in scans]


def to_detail(session: Session, scan: Scan) -> ScanDetail:
    detail = _read(scan, _ingest_jobs(session, [scan.id]).get(scan.id), ScanDetail)
    assert isinstance(detail, ScanDetail)
    return detail


def _read(scan: Scan, job: Job | None, model: type[ScanRead]) -> ScanRead:
    return model(
        id=scan.id,
        project_id=scan.project_id,
        name=scan.name,
        source_name=scan.source_name,
        source_format=scan.source_format,
        source_sha256=scan.source_sha256,
        source_bytes=scan.source_bytes,
        source_index=scan.source_index,
        status=scan.status,
        error=scan.error,
        height=scan.height,
        width=scan.width,
        head_version=scan.head_version,
        labelled_pct=round(100 * scan.labelled_fraction, 3),
        verified_pct=round(100 * scan.verified_fraction, 3),
        mean_uncertainty=scan.mean_uncertainty,
        ingest_job_id=None if job is None else job.id,
        ingest_status=None if job is None else job.status,
        ingest_progress=None if job is None else job.progress,
        created_at=scan.created_at,
        **(_detail_fields(scan) if model is ScanDetail else {}),
    )


def _detail_fields(scan: Scan) -> dict[str, object]:
    """The pose and the off-grid count the ingest recorded (None before it ran)."""
    pose = scan.stats.get("pose") or {}
    off = (scan.stats.get("ingest") or {}).get("off_grid") or {}
    return {
        "stats": scan.stats,
        "scanner_position": pose.get("position"),
        "pose_provenance": pose.get("provenance"),
        "pose_score": pose.get("score"),
        "given_position": scan.stats.get(GIVEN_POSITION),
        "off_grid_points": off.get("off_grid"),
        "off_grid_fraction": off.get("fraction"),
    }
