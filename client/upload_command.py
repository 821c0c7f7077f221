"""``spherelabel remote upload``: a campaign folder or a few files into a project, with one
progress bar over all bytes, a line on stderr per refused or failed file, and a summary table.

Exit status: 0 when every file was uploaded or skipped (the project holds its content: a second
run of the same command sends nothing), 2 when the server refused a file (bad input: not a scan,
a name taken, too large), 1 when a file failed otherwise (no answer after the retries, 5xx).
A bad token, an unknown project or no server at all stop the batch: one line, exit 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from spherelabel.errors import ConfigError
from spherelabel.progress import ProgressFn, cli_bar

from .uploads import FATAL, Uploaded, scan_files, upload_batch

if TYPE_CHECKING:
    from .api import Client

STATUSES = ("uploaded", "skipped", "refused", "failed")


def _suffixes() -> set[str]:
    from spherelabel.io import FORMATS

    return {s for f in FORMATS.values() for s in f.suffixes}


def run_upload(api: Client, args: argparse.Namespace, *, bar: bool) -> int:
    from .cli import follow_and_report

    missing = [p for p in args.paths if not p.exists()]
    if missing:
        raise ConfigError(f"{missing[0]}: no such file or folder")
    files = scan_files(args.paths, _suffixes())
    if not files:
        raise ConfigError("no scan files in " + ", ".join(str(p) for p in args.paths))
    project = api.project(args.project)
    sizes = [p.stat().st_size for p in files]
    total = max(sum(sizes), 1)
    t0 = time.perf_counter()
    with cli_bar(f"upload {len(files)} file(s) to {project.name}", enabled=bar) as progress:

        def on_file(index: int, path: Path) -> ProgressFn:
            before = sum(sizes[:index])

            def report(fraction: float, message: str) -> None:
                progress((before + fraction * sizes[index]) / total, f"{path.name}: {message}")

            return report

        results: list[Uploaded] = []

        def on_done(done: Uploaded) -> None:
            results.append(done)
            if done.error:
                print(f"spherelabel remote upload: {done.path}: {done.error}", file=sys.stderr)

        try:
            upload_batch(
                api, project.id, files, import_labels=not args.no_labels,
                skip_existing=not args.force, on_file=on_file, on_done=on_done,
            )  # fmt: skip
        except FATAL:
            if results:  # what was done before the batch had to stop (a rerun skips it)
                print(_summary(results, time.perf_counter() - t0))
            raise
    print(_summary(results, time.perf_counter() - t0))
    counts = {k: sum(r.status == k for r in results) for k in STATUSES}
    code = 2 if counts["refused"] else 1 if counts["failed"] else 0
    if args.wait:
        for job_id in [s.ingest_job_id for r in results for s in r.scans if s.ingest_job_id]:
            code = max(code, follow_and_report(api, job_id, f"ingest (job {job_id})"))
    return code


def _summary(results: list[Uploaded], elapsed: float) -> str:
    from .cli import table

    rows = [
        [str(r.path), r.bytes, r.status, ",".join(str(s.id) for s in r.scans) or "-",
         r.error[:60] if r.error else ", ".join(s.name for s in r.scans)[:60]]
        for r in results
    ]  # fmt: skip
    counts = {k: sum(r.status == k for r in results) for k in STATUSES}
    sent = sum(r.bytes for r in results if r.status == "uploaded")
    done = ", ".join(f"{v} {k}" for k, v in counts.items())
    return (
        table(["file", "bytes", "status", "scan ids", "scans / reason"], rows)
        + f"\n{done}; {sent:,} bytes sent in {elapsed:.1f} s"
    )
