"""Benchmark output: a JSON file and a markdown table appended to docs/benchmarks.md.

Every benchmark measures its anchor library in the same run; tables report medians and ratios,
because these machines are noisy.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from spherelabel.report.tables import markdown_table as markdown_table

BENCH_DOC = Path("docs/benchmarks.md")


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    mem_gib = None
    try:
        with open("/proc/meminfo") as fh:
            mem_gib = round(int(fh.readline().split()[1]) / 2**20, 1)
    except OSError:
        pass
    return {
        "cpu_cores": os.cpu_count(),
        "memory_gib": mem_gib,
        "python": platform.python_version(),
        "platform": platform.platform(terse=True),
        "processor": platform.processor() or platform.machine(),
    }


def timeit(fn: Callable[[], object], *, repeat: int = 3) -> tuple[float, list[float]]:
    """Median wall time (s) of ``fn`` over ``repeat`` runs, and all the runs."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), runs


def write_results(
    name: str,
    results: dict[str, Any],
    table: str,
    *,
    json_path: str | Path | None,
    doc: Path = BENCH_DOC,
    notes: str = "",
) -> None:
    """Write ``results`` (plus machine info) as JSON and append a dated section to ``doc``."""
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    payload = {"benchmark": name, "date": stamp, "machine": machine(), **results}
    if json_path:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=2, default=float))
    m = payload["machine"]
    section = [
        f"\n## {name} — {stamp}\n",
        f"Machine: {m['cpu_cores']} cores, {m['memory_gib']} GiB, {m['processor']}, "
        f"Python {m['python']}.\n",
    ]
    if notes:
        section.append(notes.strip() + "\n")
    section.append(table + "\n")
    doc.parent.mkdir(parents=True, exist_ok=True)
    if not doc.exists():
        doc.write_text("# Benchmarks\n\nEach section is appended by a `spherelabel bench …` run.\n")
    with doc.open("a") as fh:
        fh.write("\n".join(section))
