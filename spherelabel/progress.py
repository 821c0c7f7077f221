"""Progress reporting: core functions take a callback, the CLI turns it into a tqdm bar on a
terminal and into log lines with percent and ETA elsewhere."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

ProgressFn = Callable[[float, str], None]
"""callback(fraction_done in [0, 1], short message)."""


def no_progress(fraction: float, message: str) -> None:
    """The default callback: report nothing."""


def scaled(progress: ProgressFn, start: float, stop: float) -> ProgressFn:
    """A callback for a sub-step that maps its own [0, 1] onto [start, stop] of the parent."""

    def inner(fraction: float, message: str) -> None:
        progress(start + (stop - start) * min(max(fraction, 0.0), 1.0), message)

    return inner


class LineReporter:
    """Progress as log lines for a stream that is not a terminal (a log file, a container's log):
    ``desc: 40 % (ETA 12 s) message`` each time another ``every`` of the work is done or
    ``interval_s`` has passed, then ``desc: done in 9.8 s``."""

    def __init__(
        self,
        desc: str,
        stream: TextIO,
        *,
        every: float = 0.1,
        interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.desc, self.stream, self.every, self.interval_s = desc, stream, every, interval_s
        self.clock = clock
        self.start = clock()
        self._next = every
        self._last = self.start

    def __call__(self, fraction: float, message: str) -> None:
        fraction = min(max(fraction, 0.0), 1.0)
        now = self.clock()
        if fraction < self._next and now - self._last < self.interval_s:
            return
        elapsed = now - self.start
        eta = f", ETA {elapsed * (1 - fraction) / fraction:.0f} s" if 0 < fraction < 1 else ""
        note = f" {message}" if message else ""
        self.stream.write(f"{self.desc}: {100 * fraction:.0f} %{eta}{note}\n")
        self.stream.flush()
        self._last = now
        while self._next <= fraction:
            self._next += self.every

    def close(self) -> None:
        self.stream.write(f"{self.desc}: done in {self.clock() - self.start:.1f} s\n")
        self.stream.flush()


@contextmanager
def cli_bar(
    desc: str, *, enabled: bool = True, stream: TextIO | None = None
) -> Iterator[ProgressFn]:
    """Progress on ``stream`` (stderr) driven by a ProgressFn: a tqdm bar on a terminal, a line
    per tenth of the work with percent and ETA otherwise (``LineReporter``); nothing when not
    ``enabled``."""
    out = stream or sys.stderr
    if not enabled:
        yield no_progress
        return
    if not out.isatty():
        lines = LineReporter(desc, out)
        yield lines
        lines.close()  # not after an error: its one line is the last word
        return
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=desc, unit="‰", leave=False, file=out)

    def update(fraction: float, message: str) -> None:
        bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        bar.set_postfix_str(message, refresh=False)
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()
