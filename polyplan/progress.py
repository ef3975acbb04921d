"""Progress of long work: a time-based bar (tasks done, total, elapsed and ETA) and a
heartbeat for work that has no bar, so that no stage stays silent for long.

:class:`Progress` stays silent for the first ``delay`` seconds (short stages print
nothing), then on a terminal redraws one line (``\\r``) at most every ``every`` seconds; on
a stream that is not a terminal (a log file, a pipe, CI) it writes the same text as whole
lines instead, at most one every ``log_every`` seconds (the first after ``log_every``).
:class:`Heartbeat` writes ``[stage] still running, 0:20 elapsed`` every ``every`` seconds in
which nothing else was written (a bar's line counts). No click, no YAML: the sweep and the
CLI share it.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import IO, TypeVar

T = TypeVar("T")

#: When a bar or heartbeat last wrote (``time.monotonic``), and whether a terminal bar's
#: line is open (drawn with ``\\r``, not ended yet): the heartbeat stays quiet then.
_state = {"wrote": 0.0, "open_line": False}


def _wrote(open_line: bool = False) -> None:
    _state["wrote"] = time.monotonic()
    _state["open_line"] = open_line


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """``with Progress(total, label) as bar: ... bar.update(done)``."""

    def __init__(self, total: int, label: str, stream: IO[str] | None = None,
                 delay: float = 0.5, every: float = 0.2, width: int = 30,
                 clock: Callable[[], float] = time.monotonic, log_every: float = 5.0):
        self.total, self.label, self.width = max(int(total), 0), label, width
        self.stream = sys.stderr if stream is None else stream
        self.delay, self.every, self.clock = delay, every, clock
        self.log_every = log_every
        self.start = clock()
        self.done = 0
        self._drawn_at: float | None = None
        self._logged_at: float | None = None
        self._logged_done = -1  # the count of the last line logged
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
        now = self.clock()
        if not self.enabled:  # a log: whole lines, one every log_every seconds
            if now - (self.start if self._logged_at is None else self._logged_at) \
                    >= self.log_every:
                self._logged_at, self._logged_done = now, self.done
                self.stream.write(self.line(now) + "\n")
                self.stream.flush()
                _wrote()
            return
        if now - self.start < self.delay:
            return
        if self._drawn_at is not None and now - self._drawn_at < self.every \
                and self.done < self.total:
            return
        self._drawn_at = now
        self.stream.write("\r" + self.line(now))
        self.stream.flush()
        _wrote(open_line=True)

    def close(self) -> None:
        if self.enabled and self._drawn_at is not None:  # end the line that was drawn
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()
            _wrote()
        elif not self.enabled and self._logged_at is not None and self.done > 0 \
                and self._logged_done != self.done:  # (not the line just logged, again)
            self.stream.write(self.line() + "\n")  # a log that showed the bar: its end
            self.stream.flush()
            _wrote()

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


_PROGRESS_LINE = re.compile(r"^\S.* \[[#-]*\] \d+/\d+ elapsed \d+:\d\d(:\d\d)? ETA \S+$"
                            r"|^\[[^\]]+\] still running, \d+:\d\d(:\d\d)? elapsed$")


def is_progress_line(line: str) -> bool:
    """Whether a line of stderr is one of this module's (a logged bar or a heartbeat), not
    an error or a warning: what a caller that reads stderr (a test, a log filter) drops."""
    return bool(_PROGRESS_LINE.match(line.rstrip("\n")))


class Heartbeat:
    """``with Heartbeat("[refine]"): ...``: while the block runs, one line ``[refine] still
    running, 0:20 elapsed`` on ``stream`` every ``every`` seconds in which nothing else was
    written by a :class:`Progress` bar or another heartbeat (checked every ``tick``
    seconds).

    It ticks on ``SIGALRM`` in the main thread, not in a thread of its own: a second thread
    would make the process pools and the artifact writers stop forking
    (:mod:`polyplan.executor`, :mod:`polyplan.pipeline.writer`). So it does nothing outside
    the main thread, where there is no ``setitimer``, or while another timer is set (e.g. a
    test runner's timeout), and it writes with one ``os.write`` where the stream has a file
    descriptor (a signal handler must not re-enter the stream's buffer)."""

    def __init__(self, label: str, stream: IO[str] | None = None, every: float = 10.0,
                 tick: float = 1.0):
        self.label, self.every, self.tick = label, every, tick
        self.stream = sys.stderr if stream is None else stream
        self.active = False
        self._previous = None

    def _line(self, now: float) -> str:
        return f"{self.label} still running, {_clock(now - self.start)} elapsed\n"

    def _beat(self, signum=None, frame=None) -> None:
        now = time.monotonic()
        if _state["open_line"] or now - max(self.start, _state["wrote"]) < self.every:
            return
        text = self._line(now)
        try:
            try:
                fd = self.stream.fileno()
            except (AttributeError, OSError, ValueError):
                fd = None
            if fd is not None:
                self.stream.flush()
                os.write(fd, text.encode())
            else:
                self.stream.write(text)
        except (OSError, RuntimeError, ValueError):  # a closed or busy stream: skip a beat
            return
        _wrote()

    def __enter__(self) -> Heartbeat:
        self.start = time.monotonic()
        if (threading.current_thread() is not threading.main_thread()
                or not hasattr(signal, "setitimer")
                or signal.getitimer(signal.ITIMER_REAL)[0] > 0):
            return self
        self._previous = signal.signal(signal.SIGALRM, self._beat)
        signal.siginterrupt(signal.SIGALRM, False)  # restart interrupted system calls
        signal.setitimer(signal.ITIMER_REAL, self.tick, self.tick)
        self.active = True
        return self

    def __exit__(self, *exc) -> None:
        if self.active:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM,
                          signal.SIG_DFL if self._previous is None else self._previous)
            self.active = False
