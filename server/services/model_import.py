"""Importing a model version: member checkpoints trained elsewhere, checked against the project.

Each uploaded file is read without torch (``contracts.member_file``: the metadata and the tensor
table; no pickled code runs) and checked against the project: its classes are the project's (ids
and names), its grid is the project's, its stack is one the project's scans have the maps of (and
its channels are that stack's), its tiling fits the grid. The first mismatch is a 422 naming the
file and what differs. The files are then stored as blobs, as a training stores its members, and
registered as a candidate version whose member rows, recipe and metrics come from the
checkpoints' metadata. Promoting it (``models.promote_and_refresh``) queues the predictions and
the review-queue refresh a training's promotion does. The full load (weights into the network)
happens on the workers, which run torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO

from pydantic import ValidationError
from sqlalchemy.orm import Session

from contracts.member_file import MemberFile, MemberMeta, read_member_file
from spherelabel.errors import ConfigError
from spherelabel.projection import GridParams
from spherelabel.schemas import ClassSchema
from spherelabel.stacks import resolve

from ..db import ModelVersion, Project
from ..errors import Invalid
from ..storage import Storage
from . import jobs as jobs_service
from . import models as models_service
from . import projects as projects_service

MAX_MEMBERS = 32
"""As many members as a train job may have."""


@dataclass(frozen=True)
class Upload:
    """One uploaded member checkpoint: its file name (for messages) and a seekable binary file."""

    filename: str
    file: BinaryIO


def import_model_version(
    session: Session,
    storage: Storage,
    *,
    project_id: int,
    uploads: Sequence[Upload],
    name: str = "",
) -> ModelVersion:
    """Check every upload against the project, store them, register a candidate version (the
    module docstring); Invalid (422) naming the first file that does not fit and why."""
    project = projects_service.get_project(session, project_id=project_id)
    if not uploads:
        raise Invalid("send one member checkpoint (.pt) per member as the multipart field 'files'")
    if len(uploads) > MAX_MEMBERS:
        raise Invalid(f"{len(uploads)} member checkpoints: at most {MAX_MEMBERS} per version")
    read: list[MemberFile] = []
    for upload in uploads:
        try:
            member = read_member_file(upload.file, name=upload.filename)
        except ConfigError as exc:
            raise Invalid(str(exc), code="not_a_checkpoint") from None
        problem = mismatch(project, member.meta)
        if problem:
            raise Invalid(
                f"{upload.filename} does not fit project {project.name!r}: {problem}",
                code="checkpoint_mismatch",
            )
        read.append(member)
    rows = []
    for upload, member in zip(uploads, read, strict=True):
        upload.file.seek(0)
        blob = storage.put_stream(upload.file)
        rows.append(_member_row(member.meta, blob.sha256, upload.filename))
    return models_service.register_model_version(
        session,
        project_id=project.id,
        members=rows,
        metrics=_metrics(read),
        recipe=_recipe(read, [u.filename for u in uploads]),
        name=(name or f"imported: {', '.join(r['name'] for r in rows)}")[:128],
    )


def mismatch(project: Project, meta: MemberMeta) -> str | None:
    """What keeps a member with ``meta`` from the project's scans (the first thing), or None."""
    schema = projects_service.class_schema(project)
    try:
        theirs = ClassSchema.model_validate(meta.class_schema)
    except ValidationError as exc:
        return f"its class schema is invalid: {exc.errors()[0]['msg']}"
    ours = {c.id: c.name for c in schema.classes}
    held = {c.id: c.name for c in theirs.classes}
    for cid in sorted(ours.keys() | held.keys()):
        if ours.get(cid) != held.get(cid):
            return (
                f"class {cid} is {_named(held.get(cid))} in the checkpoint ({theirs.name}) and "
                f"{_named(ours.get(cid))} in the project ({schema.name})"
            )
    if theirs.void != schema.void:
        return f"the Void class is {theirs.void} in the checkpoint, {schema.void} in the project"
    if meta.member.num_classes != schema.num_classes:
        return f"its network has {meta.member.num_classes} outputs for {schema.num_classes} classes"
    try:
        grid = GridParams.model_validate(meta.grid)
    except ValidationError as exc:
        return f"its grid is invalid: {exc.errors()[0]['msg']}"
    ours_grid = projects_service.grid_of(project).model_dump()
    for key, value in grid.model_dump().items():
        if value != ours_grid[key]:
            return f"grid {key} is {value} in the checkpoint, {ours_grid[key]} in the project"
    problem = _stack_problem(project, meta)
    if problem:
        return problem
    width = projects_service.grid_of(project).shape[1]
    tiles = meta.tiles
    if tiles.n_tiles > width or 2 * tiles.buffer >= width:
        return (
            f"its tiling ({tiles.n_tiles} tiles, buffer {tiles.buffer}) does not fit the grid's "
            f"{width} columns"
        )
    return None


def _named(name: str | None) -> str:
    return "missing" if name is None else repr(name)


def _stack_problem(project: Project, meta: MemberMeta) -> str | None:
    try:
        jobs_service.check_stack(project, meta.inputs.stack)
    except Invalid as exc:
        return f"stack {meta.inputs.stack}: {exc.detail}"
    channels = resolve(meta.inputs.stack).channels
    if meta.inputs.channels != channels:
        return (
            f"its input channels {meta.inputs.channels} are not those of stack "
            f"{meta.inputs.stack} ({channels})"
        )
    if meta.member.in_channels != len(channels):
        return f"its network takes {meta.member.in_channels} channels, stack has {len(channels)}"
    return None


def _member_row(meta: MemberMeta, sha256: str, filename: str) -> dict[str, Any]:
    """A member row like a training's (``workers.training.member_body``), from the metadata."""
    metrics = meta.metrics
    return {
        "name": meta.member.name,
        "stack": meta.inputs.stack,
        "fusion": meta.member.fusion,
        "in_channels": meta.member.in_channels,
        "seed": meta.train.get("seed"),
        "weights_sha256": sha256,
        "warm_start": meta.encoder_init.startswith("warm start"),
        "best_epoch": metrics.get("best_epoch"),
        "epochs_run": metrics.get("epochs_run"),
        "val_miou_no_void": (metrics.get("val") or {}).get("miou_no_void"),
        "train_loss": metrics.get("train_loss"),
        "imported_from": filename,
    }


def _metrics(read: list[MemberFile]) -> dict[str, Any]:
    """Version metrics: the ensemble's validation score when the checkpoints carry one
    (``metrics["ensemble"]["val"]``, as ``spherelabel demo-checkpoint`` writes), each member's."""
    ensemble: Any = next(
        (m.meta.metrics["ensemble"] for m in read if "ensemble" in m.meta.metrics), {}
    )
    val = ensemble.get("val") if isinstance(ensemble, dict) else None
    return {
        "imported": True,
        "val": val,
        "val_miou": val.get("miou_no_void") if isinstance(val, dict) else None,
        "members": {
            m.meta.member.name: (m.meta.metrics.get("val") or {}).get("miou_no_void") for m in read
        },
        "promote": False,
        "decision": "imported as a candidate: promote it to make it active",
    }


def _recipe(read: list[MemberFile], filenames: list[str]) -> dict[str, Any]:
    first = read[0].meta
    ensemble = first.metrics.get("ensemble")
    return {
        "imported": filenames,
        "stack": first.inputs.stack,
        "params": first.train,
        "tiles": first.tiles.model_dump(),
        **({"ensemble": ensemble.get("recipe")} if isinstance(ensemble, dict) else {}),
    }
