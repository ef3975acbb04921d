"""Independent tasks on the machine's cores: a process pool that returns the results in
the order of the tasks (the synthesize stage's blocks of cells, the check stage's blocks of
certificates, the deform stage's jitter samples).

The workers get the shared inputs once, through the pool's initializer (with ``fork``, the
default in a single-threaded process such as the CLI, they are inherited, not pickled);
each task and its result are pickled. The results do not depend on the number of workers:
every task is computed by the same function from the same inputs, and the caller puts the
results together in task order. A worker that dies (out of memory, a crashed solver) is one
:class:`~polyplan.errors.PipelineError`; an exception in the caller's loop (Ctrl-C, an
error raised by a task) stops the queued tasks and the workers at once.

(Work that outgrows one machine, the sweep, goes to Dask instead: ``sweep.py``.)
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .errors import PipelineError

#: Tasks per worker (more: a finer progress bar and better balance; fewer: less overhead).
TASKS_PER_WORKER = 4


def _identity(it: Iterable, length: int, label: str) -> Iterable:
    return it


def start_method() -> str:
    """``fork`` (no start-up cost) in a single-threaded process such as the CLI; a process
    with threads (an event loop, a GUI) must not fork, and gets ``forkserver``."""
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return "fork"
    return "forkserver" if "forkserver" in methods else "spawn"


def workers(jobs: int, tasks: int) -> int:
    """How many processes ``jobs`` asks for, at most the cores and the tasks."""
    return max(1, min(jobs, os.cpu_count() or 1, tasks))


def split(n: int, parts: int, unit: int = 1) -> list[range]:
    """``range(n)`` cut into at most ``parts`` consecutive ranges of whole ``unit``s."""
    units = -(-n // unit)
    parts = max(1, min(parts, units))
    edges = [round(k * units / parts) * unit for k in range(parts + 1)]
    return [range(a, min(b, n)) for a, b in zip(edges, edges[1:], strict=False) if a < min(b, n)]


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence, jobs: int,
              initializer: Callable[..., None], initargs: tuple, *, label: str, who: str,
              progress: Callable[[Iterable, int, str], Iterable] = _identity,
              method: str | None = None) -> list:
    """``[fn(t) for t in tasks]`` on ``jobs`` processes, each started with
    ``initializer(*initargs)``. ``fn`` and ``initializer`` are module-level functions (the
    pool refers to them by name); ``who`` names the workers in the error of a dead one (``a
    synthesis worker``), ``label`` is the stage."""
    mp = multiprocessing.get_context(method or start_method())
    pool = ProcessPoolExecutor(max_workers=workers(jobs, len(tasks)), mp_context=mp,
                               initializer=initializer, initargs=initargs)
    try:
        futures = [pool.submit(fn, t) for t in tasks]
        return [f.result() for f in progress(futures, len(futures), label)]
    except BrokenProcessPool:
        raise PipelineError(f"{who} process died (out of memory, or a solver crashed); rerun "
                            "with --jobs 1 to see where", where=label) from None
    except BaseException:  # Ctrl-C, an error in a task: stop the queued tasks, do not wait
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
