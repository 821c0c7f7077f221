"""The factory of ``spherelabel report --project`` sources, installed by the server's CLI module.

Kept apart from ``source`` (which imports the projected-scan readers and their numba kernels) so
the console script can register the factory on every start without paying for those imports.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigError

if TYPE_CHECKING:
    from .source import ReportSource

ProjectSourceFactory = Callable[[str, Path | None, bool], AbstractContextManager["ReportSource"]]
"""(project name, data dir or None for the configured one, read points) -> an open source."""

_project_sources: list[ProjectSourceFactory] = []


def register_project_source(factory: ProjectSourceFactory) -> None:
    """Install the factory of ``--project`` sources (the server's CLI module calls this)."""
    _project_sources[:] = [factory]


def open_project_source(
    name: str, data_dir: Path | None, *, read_points: bool = True
) -> AbstractContextManager[ReportSource]:
    """The registered project source for ``name``; ConfigError when no server is installed."""
    if not _project_sources:
        raise ConfigError(
            "--project needs the SphereLabel server package, which is not installed",
            hint="report on folders with --data instead",
        )
    return _project_sources[0](name, data_dir, read_points)
