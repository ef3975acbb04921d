"""A time-based progress bar: tasks done, total, elapsed and ETA, on a terminal only.

It stays silent for the first ``delay`` seconds (short stages print nothing), then redraws
one line (``\\r``) at most every ``every`` seconds; on a stream that is not a terminal
(a log file, a pipe, a test) it never draws. No click, no YAML: the sweep and the CLI
share it.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import IO, TypeVar

T = TypeVar("T")


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """``with Progress(total, label) as bar: ... bar.update(done)``."""

    def __init__(self, total: int, label: str, stream: IO[str] | None = None,
                 delay: float = 0.5, every: float = 0.2, width: int = 30,
                 clock: Callable[[], float] = time.monotonic):
        self.total, self.label, self.width = max(int(total), 0), label, width
        self.stream = sys.stderr if stream is None else stream
        self.delay, self.every, self.clock = delay, every, clock
        self.start = clock()
        self.done = 0
        self._drawn_at: float | None = None
        try:
            self.enabled = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.enabled = False

    def line(self, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        elapsed = now - self.start
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(self.width * frac))
        bar = "#" * filled + "-" * (self.width - filled)
        eta = "?"
        if 0 < self.done < self.total:
            eta = _clock(elapsed * (self.total - self.done) / self.done)
        elif self.done >= self.total:
            eta = "0:00"
        return (f"{self.label} [{bar}] {self.done}/{self.total} elapsed {_clock(elapsed)} "
                f"ETA {eta}")

    def update(self, done: int) -> None:
        self.done = min(int(done), self.total) if self.total else int(done)
        if not self.enabled:
            return
        now = self.clock()
        if now - self.start < self.delay:
            return
        if self._drawn_at is not None and now - self._drawn_at < self.every \
                and self.done < self.total:
            return
        self._drawn_at = now
        self.stream.write("\r" + self.line(now))
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._drawn_at is not None:  # end the line that was drawn
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(it: Iterable[T], length: int, label: str, stream: IO[str] | None = None,
             **kw) -> Iterator[T]:
    """Iterate ``it`` (``length`` items) with a :class:`Progress` bar."""
    with Progress(length, label, stream, **kw) as bar:
        for i, x in enumerate(it):
            yield x
            bar.update(i + 1)
