"""``spherelabel report --project NAME``: installs the server's project source into the report.

The report command itself lives in ``spherelabel.cli.report``; the core cannot import ``server``,
so this module (one of the console script's COMMAND_MODULES) registers the factory that
``--project`` calls. SQLAlchemy is imported only when a project report runs.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spherelabel.report.registry import register_project_source

if TYPE_CHECKING:
    from spherelabel.report.source import ReportSource


def _open(
    name: str, data_dir: Path | None, read_points: bool
) -> AbstractContextManager[ReportSource]:
    from server.report_source import open_project_source

    return open_project_source(name, data_dir, read_points)


def register(_subparsers: Any) -> None:
    """No subcommand of its own: adds ``--project`` support to ``spherelabel report``."""
    register_project_source(_open)
