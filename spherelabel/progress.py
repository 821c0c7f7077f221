"""Progress reporting: core functions take a callback, the CLI turns it into a tqdm bar."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

ProgressFn = Callable[[float, str], None]
"""callback(fraction_done in [0, 1], short message)."""


def no_progress(fraction: float, message: str) -> None:
    """The default callback: report nothing."""


def scaled(progress: ProgressFn, start: float, stop: float) -> ProgressFn:
    """A callback for a sub-step that maps its own [0, 1] onto [start, stop] of the parent."""

    def inner(fraction: float, message: str) -> None:
        progress(start + (stop - start) * min(max(fraction, 0.0), 1.0), message)

    return inner


@contextmanager
def cli_bar(desc: str, *, enabled: bool = True) -> Iterator[ProgressFn]:
    """A tqdm bar on stderr driven by a ProgressFn (disabled when not a terminal unless forced)."""
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=desc, unit="‰", disable=not enabled, leave=False)

    def update(fraction: float, message: str) -> None:
        bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        bar.set_postfix_str(message, refresh=False)
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()
