"""The synthesize stage on several cores: the cells' LPs do not couple, so blocks of cells
are solved in a process pool and put back in order.

Bit-identical to the serial run: every worker solves whole blocks of
:data:`~polyplan.synthesis.design.BLOCK` cells, and the serial run starts the
hot-starting solvers cold at the same block boundaries (HiGHS keeps no state between
calls), so each cell's gains, slacks and radii are the same numbers, in the same order.
Only the timings and the count of solver structures built (per process) differ. Maps of
fewer than :data:`PARALLEL_MIN_CELLS` cells stay serial: starting the pool would cost more
than it saves.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from ..errors import PipelineError
from .design import BLOCK, Controllers, _identity, design, design_walls

#: Below this many cells the stage runs serially whatever ``jobs`` says.
PARALLEL_MIN_CELLS = 128
#: Tasks per worker (more: a finer progress bar and better balance; fewer: less overhead).
TASKS_PER_WORKER = 4

_WORK: tuple | None = None  # (name, dec, plan, spec, walls) in a worker process


def _init(name, dec, plan, spec, walls) -> None:
    global _WORK
    _WORK = (name, dec, plan, spec, walls)


def _solve(cells: range) -> Controllers:
    name, dec, plan, spec, walls = _WORK
    return design(name, dec, plan, spec, cells=cells, walls=walls)


def _start_method() -> str:
    """``fork`` (no start-up cost) in a single-threaded process such as the CLI; a process
    with threads (an event loop, a GUI) must not fork, and gets ``forkserver``."""
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return "fork"
    return "forkserver" if "forkserver" in methods else "spawn"


def chunks(n: int, parts: int) -> list[range]:
    """``range(n)`` cut into at most ``parts`` consecutive ranges of whole blocks."""
    blocks = -(-n // BLOCK)
    parts = max(1, min(parts, blocks))
    edges = [round(k * blocks / parts) * BLOCK for k in range(parts + 1)]
    return [range(a, min(b, n)) for a, b in zip(edges, edges[1:], strict=False) if a < min(b, n)]


def design_parallel(name: str, dec, plan, spec, jobs: int = 1,
                    progress: Callable[[Iterable, int, str], Iterable] = _identity
                    ) -> Controllers:
    """:func:`~polyplan.synthesis.design.design` on ``jobs`` processes (serial for small
    maps or ``jobs`` 1)."""
    n = len(dec.cells)
    if jobs <= 1 or n < PARALLEL_MIN_CELLS:
        return design(name, dec, plan, spec, progress=progress)
    t0 = time.perf_counter()
    walls = design_walls(dec, plan, spec)  # the handoff design's sets: once, not per worker
    parts = chunks(n, jobs * TASKS_PER_WORKER)
    mp = multiprocessing.get_context(_start_method())
    jobs = min(jobs, os.cpu_count() or 1, len(parts))
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp, initializer=_init,
                               initargs=(name, dec, plan, spec, walls))
    try:
        futures = [pool.submit(_solve, r) for r in parts]
        results = [f.result() for f in progress(futures, len(futures), "synthesize")]
    except BrokenProcessPool:
        raise PipelineError("a synthesis worker process died (out of memory, or the solver "
                            "crashed); rerun with --jobs 1 to see where",
                            where="synthesize") from None
    except BaseException:  # Ctrl-C, a design error: stop the queued blocks, do not wait
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    first = results[0]
    cells = [c for r in results for c in r.cells]
    stats = {"wall_time_s": time.perf_counter() - t0,
             "solver_time_s": sum(c.solver_time for c in cells),
             "tiebreak_time_s": sum(c.tiebreak_time for c in cells),
             "in_solver_s": sum(r.stats["in_solver_s"] for r in results),
             "solver_builds": sum(r.stats["solver_builds"] for r in results),
             "solver_calls": sum(r.stats["solver_calls"] for r in results),
             "jobs": jobs}
    return Controllers(first.map, first.order, first.gains, first.input_set, first.velocity_set,
                       cells, first.solver, first.tiebreak_solver, first.formulation, stats,
                       first.design)
