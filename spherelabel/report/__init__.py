"""Evaluation reports and benchmark figures: HTML pages with PNG plots (numpy + matplotlib).

``build_report(source, out_dir)`` reads a ``ReportSource`` (``FolderSource`` over the CLI's
folders; a server project later) and writes index.html, report.json and img/*.png. ``plots`` and
``html`` are shared with the ``simulate`` and ``ablate`` runners. matplotlib is imported only when
a figure is drawn, with the Agg backend. The names below are imported on first use: the console
script imports ``registry`` on every start and must not pay for the readers behind ``build``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .build import ReportParams, build_report
    from .source import FolderSource, ReportSource

__all__ = ["FolderSource", "ReportParams", "ReportSource", "build_report"]
_HOME = {"ReportParams": "build", "build_report": "build"} | {
    "FolderSource": "source",
    "ReportSource": "source",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
