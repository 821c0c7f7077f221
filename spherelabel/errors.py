"""Typed errors for bad input. Each names the file, what is wrong and what to do.

The CLI prints ``str(error)`` as one line on stderr and exits 2; the server maps them to 4xx.
"""

from __future__ import annotations

from pathlib import Path


class SphereLabelError(Exception):
    """Base of every user-facing error: ``problem`` for the reader, ``hint`` for what to do."""

    def __init__(self, problem: str, *, path: str | Path | None = None, hint: str = "") -> None:
        self.path = None if path is None else str(path)
        self.problem = problem
        self.hint = hint
        super().__init__(self._message())

    def _message(self) -> str:
        head = f"{self.path}: " if self.path else ""
        tail = f" ({self.hint})" if self.hint else ""
        return f"{head}{self.problem}{tail}".replace("\n", " ")


class ScanReadError(SphereLabelError):
    """A scan file is empty, truncated, has a wrong header or holds no usable point."""


class UnknownFormatError(ScanReadError):
    """The file's format cannot be recognised from its suffix or content."""


class FileTooLargeError(ScanReadError):
    """The file is larger than the configured limit."""


class LabelError(SphereLabelError):
    """Labels do not match their points (count) or their schema (ids)."""


class ConfigError(SphereLabelError):
    """A configuration file (class schema, grid, features) is invalid."""


class ScannerPoseError(SphereLabelError):
    """No scanner position can be told for a scan (a merged plot, too few points, a bad value).

    One line: the problem, then ``; `` and the hint (which names the option to give it).
    """

    def _message(self) -> str:
        head = f"{self.path}: " if self.path else ""
        tail = f"; {self.hint}" if self.hint else ""
        return f"{head}{self.problem}{tail}".replace("\n", " ")
