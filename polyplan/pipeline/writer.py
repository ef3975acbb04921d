"""A large stage's files written while the run goes on.

Encoding a stage's value (JSON, figures, the manifest) and writing its folder take seconds
on a map of thousands of cells, and the next stage needs only the value, which is in memory.
So :class:`Writers` hands such a stage's encoding and writing to a forked child process (it
inherits the value: nothing is pickled) and returns at once; the run waits for every child
before it ends, before a failed verdict's report and before the map's folder is unlocked.
At most :data:`MAX_CHILDREN` run at once, and they ignore Ctrl-C (the run waits for them on
its way out, so a stage reported as written is written). Each child writes its stage folder
atomically (``files.write_atomic``), so a folder is complete or absent, as when the run
writes it itself; a child's error (a full disk, an
unwritable ``--out``) is the run's error, raised once the children have finished, and a
child that dies is a :class:`~polyplan.errors.PipelineError`.

Only a process without other threads forks (a forked thread could hold a lock for ever in
the child): an API caller with threads, or a Dask worker running a sweep point, writes
every stage itself, as do small stages (fewer than :data:`MIN_CELLS` cells), whose files
take less than starting a child.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from typing import Any

from ..errors import PipelineError, PolyplanError

#: A stage of fewer cells (its ``counts``) writes its files in the run's own process.
MIN_CELLS = 1000
#: At most this many children at once (each is a copy-on-write fork of the run: a third
#: waits for the oldest to finish).
MAX_CHILDREN = 2


def _child(conn, job: Callable[[], None]) -> None:
    # Ctrl-C reaches the whole process group: the run waits for its writers on the way out,
    # so a stage it has reported as written is written
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        job()
        conn.send(None)
    except PolyplanError as err:
        conn.send(err)
    except BaseException:  # noqa: BLE001 - a bug: its traceback goes to the parent
        conn.send(traceback.format_exc())
    finally:
        conn.close()


class Writers:
    """The stages' writing jobs of one run: in children (:meth:`submit`), or at once."""

    def __init__(self):
        self._pending: list[tuple[str, Any, Any]] = []  # (stage, process, connection)
        self._error: BaseException | None = None

    @staticmethod
    def can_fork() -> bool:
        return ("fork" in multiprocessing.get_all_start_methods()
                and threading.active_count() == 1)

    def submit(self, stage: str, job: Callable[[], None], cells: int) -> None:
        """Run ``job`` (encode and write ``stage``'s files) in a child when the stage has
        :data:`MIN_CELLS` cells or more and this process may fork; else now."""
        if cells < MIN_CELLS or not self.can_fork():
            job()
            return
        while len(self._pending) >= MAX_CHILDREN:
            self._finish(self._pending.pop(0))
        ctx = multiprocessing.get_context("fork")
        recv, send = ctx.Pipe(duplex=False)
        sys.stdout.flush()  # else the child would print what this process has buffered
        sys.stderr.flush()
        proc = ctx.Process(target=_child, args=(send, job), name=f"polyplan-{stage}-files")
        proc.start()
        send.close()
        self._pending.append((stage, proc, recv))

    def _finish(self, child: tuple[str, Any, Any]) -> None:
        """Wait for one child; keep its error (the first is raised by :meth:`wait`)."""
        stage, proc, recv = child
        try:
            msg = recv.recv()
        except EOFError:
            msg = PipelineError(f"the process writing the {stage} stage's files died "
                                "(out of memory?)", where=stage)
        finally:
            recv.close()
        proc.join()
        if msg is not None and self._error is None:
            self._error = msg if isinstance(msg, BaseException) else RuntimeError(
                f"writing the {stage} stage's files failed:\n{msg}")

    def wait(self) -> None:
        """Wait for every child; raise the first stage's error (in stage order)."""
        while self._pending:
            self._finish(self._pending.pop(0))
        error, self._error = self._error, None
        if error is not None:
            raise error
