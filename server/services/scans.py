"""Scans: storing an upload or an import-folder file byte-identical, validating it as a scan,
registering one row per scan it holds with a queued ingest job; listing with progress; deleting.

A file is parsed completely (``spherelabel.io.read_scans``) before any row is written, so a corrupt
or unsupported file is refused with a 4xx and leaves no half-stored scan.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from spherelabel.errors import SphereLabelError
from spherelabel.io import FORMATS, detect_format, read_scans

from ..db import Job, JobType, Project, Scan, ScanStatus, User
from ..db.session import begin_write
from ..errors import Conflict, Invalid, NotFound, TooLarge
from ..schemas.jobs import IngestPayload
from ..schemas.scans import ImportFile, ScanDetail, ScanRead
from ..settings import Settings
from ..storage import BlobRef, BlobWriter, Storage
from . import jobs as jobs_service
from . import projects as projects_service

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


def _parse(path: Path, settings: Settings) -> tuple[str, list[dict[str, object]]]:
    """Format and per-scan summaries of a complete file; SphereLabelError if it is not a scan."""
    fmt = detect_format(path)
    scans = read_scans(path, fmt=fmt, max_bytes=settings.max_upload_bytes)
    if not scans:
        raise Invalid(f"{path.name}: the file holds no scan", code="corrupt_file")
    summaries = []
    for s in scans:
        summaries.append(
            {
                "name": s.name,
                "points": len(s),
                "has_labels": s.labels is not None,
                "has_rgb": s.rgb is not None,
                "has_intensity": s.intensity is not None,
                "crs": s.crs,
                "schema": s.schema,
                "dropped_non_finite": s.report.dropped_non_finite,
                "notes": list(s.report.notes),
            }
        )
    return fmt, summaries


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
) -> list[Scan]:
    """Validate the complete temp file of ``writer``, store it, add scans + ingest jobs.

    The writer is committed only once the file parsed; rows are added in one transaction.
    ``import_labels``: the file's labels become label version 1 (else only the ground truth).
    """
    project = projects_service.get_project(session, project_id=project_id)
    session.commit()  # no transaction stays open while the file is parsed
    safe = safe_filename(filename)
    with storage.temp_dir() as work:
        named = Path(work) / safe
        os.link(writer.temp_path, named)  # the readers look at the suffix
        fmt, summaries = _parse(named, settings)  # labels are mapped at ingest
    _refuse_taken(session, project, _scan_names(summaries, name))  # before the blob is stored
    blob = writer.commit()
    return _add_scans(
        session, settings, project, blob, safe, fmt, summaries, name, user, import_labels
    )


def _scan_names(summaries: list[dict[str, object]], name: str | None) -> list[str]:
    """The names the file's scans get: their own, or ``name`` (``name/scanI`` for several)."""
    names = []
    for index, summary in enumerate(summaries):
        scan_name = str(summary["name"])
        if name:
            scan_name = name if len(summaries) == 1 else f"{name}/scan{index}"
        names.append(scan_name[:255])
    return names


def _refuse_taken(session: Session, project: Project, names: list[str]) -> None:
    """Conflict (409) if the project has a scan of one of ``names`` (the unique constraint
    stays the final guard against a concurrent upload)."""
    taken = session.scalars(
        sa.select(Scan.name).where(Scan.project_id == project.id, Scan.name.in_(names))
    ).all()
    session.commit()
    if taken:
        listed = ", ".join(repr(n) for n in taken)
        raise Conflict(f"project {project.name!r} has a scan named {listed} already")


def _add_scans(
    session: Session,
    settings: Settings,
    project: Project,
    blob: BlobRef,
    source_name: str,
    fmt: str,
    summaries: list[dict[str, object]],
    name: str | None,
    user: User,
    import_labels: bool,
) -> list[Scan]:
    begin_write(session)  # the parse took a while: start a fresh transaction as a writer
    rows = []
    names = _scan_names(summaries, name)
    for index, (summary, scan_name) in enumerate(zip(summaries, names, strict=True)):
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
                stats={"source": summary},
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
    except IntegrityError:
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
    limit: int = 500,
    offset: int = 0,
) -> list[Scan]:
    projects_service.get_project(session, project_id=project_id)
    q = sa.select(Scan).where(Scan.project_id == project_id).order_by(Scan.id)
    if status is not None:
        q = q.where(Scan.status == status)
    return list(session.scalars(q.limit(limit).offset(offset)))


def delete_scan(session: Session, *, scan_id: int) -> None:
    """Delete the scan's rows (labels, artefacts cascade); blobs stay (may be shared). Its jobs
    stay in the history without the scan; unfinished ones fail with "the scan was deleted"."""
    begin_write(session)
    scan = get_scan(session, scan_id=scan_id)
    jobs_service.fail_unfinished_for_scan(session, scan_id=scan_id)
    session.delete(scan)
    session.commit()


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
        **({"stats": scan.stats} if model is ScanDetail else {}),
    )
