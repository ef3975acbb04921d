"""The synthesize stage on several cores: the cells' LPs do not couple, so blocks of cells
are solved in a process pool and put back in order.

Bit-identical to the serial run: every worker solves whole blocks of
:data:`~polyplan.synthesis.design.BLOCK` cells, and the serial run starts the
hot-starting solvers cold at the same block boundaries (HiGHS keeps no state between
calls), so each cell's gains, slacks and radii are the same numbers, in the same order.
Only the timings and the count of solver structures built (per process) differ. Maps of
fewer than :data:`PARALLEL_MIN_CELLS` cells stay serial: starting the pool would cost more
than it saves.

With a Dask scheduler (``--scheduler``, :func:`design_cluster`) the same blocks are tasks
of the cluster's workers instead (:func:`~polyplan.cluster.map_tasks`): the map is sent to
the workers once, each task is a range of whole blocks, and the results are put back in
order, so the controllers are again the serial run's. A task whose worker is lost is run
again on another one by the scheduler, so nothing is lost or solved twice into the result;
a worker with another polyplan (its source), CasADi or numpy refuses its task.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from ..executor import TASKS_PER_WORKER, run_tasks, split, start_method, workers
from .design import BLOCK, Controllers, _identity, design, design_walls

#: Below this many cells the stage runs serially whatever ``jobs`` says.
PARALLEL_MIN_CELLS = 128

_WORK: tuple | None = None  # (name, dec, plan, spec, walls) in a worker process


def _init(name, dec, plan, spec, walls) -> None:
    global _WORK
    _WORK = (name, dec, plan, spec, walls)


def _solve(cells: range) -> Controllers:
    name, dec, plan, spec, walls = _WORK
    return design(name, dec, plan, spec, cells=cells, walls=walls)


def _task(cells: range) -> Controllers:
    return _solve(cells)  # looked up when called: the tests replace it


def _cluster_task(work: tuple, cells: range) -> Controllers:
    """A Dask worker's range of blocks (``work``: the map, sent once to every worker)."""
    name, dec, plan, spec, walls = work
    return design(name, dec, plan, spec, cells=cells, walls=walls)


_start_method = start_method


def chunks(n: int, parts: int) -> list[range]:
    """``range(n)`` cut into at most ``parts`` consecutive ranges of whole blocks."""
    return split(n, parts, BLOCK)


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
    jobs = workers(jobs, len(parts))
    results = run_tasks(_task, parts, jobs, _init, (name, dec, plan, spec, walls),
                        label="synthesize", who="a synthesis worker", progress=progress,
                        method=_start_method())
    return _merged(results, t0, {"jobs": jobs})


def design_cluster(name: str, dec, plan, spec, scheduler: str,
                   progress: Callable[[Iterable, int, str], Iterable] = _identity
                   ) -> Controllers:
    """:func:`~polyplan.synthesis.design.design` on the workers of the Dask scheduler at
    ``scheduler`` (serial, in this process, for maps of fewer than
    :data:`PARALLEL_MIN_CELLS` cells)."""
    n = len(dec.cells)
    if n < PARALLEL_MIN_CELLS:
        return design(name, dec, plan, spec, progress=progress)
    from ..cluster import map_tasks

    t0 = time.perf_counter()
    walls = design_walls(dec, plan, spec)
    results, jobs = map_tasks(_cluster_task, (name, dec, plan, spec, walls),
                              lambda threads: chunks(n, threads * TASKS_PER_WORKER), scheduler,
                              label="synthesize", progress=progress)
    return _merged(results, t0, {"jobs": jobs, "scheduler": scheduler})


def _merged(results: list[Controllers], t0: float, extra: dict) -> Controllers:
    """The blocks' controllers as one, in cell order, with the run's statistics."""
    first = results[0]
    cells = [c for r in results for c in r.cells]
    stats = {"wall_time_s": time.perf_counter() - t0,
             "solver_time_s": sum(c.solver_time for c in cells),
             "tiebreak_time_s": sum(c.tiebreak_time for c in cells),
             "in_solver_s": sum(r.stats["in_solver_s"] for r in results),
             "solver_builds": sum(r.stats["solver_builds"] for r in results),
             "solver_calls": sum(r.stats["solver_calls"] for r in results), **extra}
    return Controllers(first.map, first.order, first.gains, first.input_set, first.velocity_set,
                       cells, first.solver, first.tiebreak_solver, first.formulation, stats,
                       first.design, first.dynamics)
