"""Evaluation reports and benchmark figures: HTML pages with PNG plots (numpy + matplotlib).

``build_report(source, out_dir)`` reads a ``ReportSource`` (``FolderSource`` over the CLI's
folders; a server project later) and writes index.html, report.json and img/*.png. ``plots`` and
``html`` are shared with the ``simulate`` and ``ablate`` runners. matplotlib is imported only when
a figure is drawn, with the Agg backend.
"""

from .build import ReportParams, build_report
from .source import FolderSource, ReportSource

__all__ = ["FolderSource", "ReportParams", "ReportSource", "build_report"]
