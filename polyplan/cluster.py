"""A Dask client for work that outgrows one machine: the sweep's points, a large map's
synthesis blocks.

:func:`connect` yields a ``distributed.Client`` of a running scheduler (``--scheduler
tcp://host:8786``, or ``$DASK_SCHEDULER_ADDRESS``), or of a ``LocalCluster`` of
single-threaded worker processes started for the occasion. A scheduler that cannot be
reached is one :class:`SchedulerError` line (exit 2), not a traceback. The workers of a
remote scheduler must have the same polyplan (and CasADi, numpy) installed:
:func:`same_software` is what a task checks before it computes anything, so that a worker
with other versions fails loudly instead of returning other numbers.

(Work that fits one machine uses the process pool of ``executor.py``: no start-up cost.)
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from .config import _clip
from .errors import PipelineError, PolyplanError

#: Seconds a task sleeps before it computes (diagnostics, and the worker-failure tests: a
#: run long enough to kill a worker in the middle).
SLEEP_ENV = "POLYPLAN_TASK_SLEEP"
#: Seconds the workers may take to receive the map (a worker that cannot unpickle it, and
#: dies each time, would otherwise be waited for as long as the scheduler restarts it).
SHARED_TIMEOUT = 300.0


class SchedulerError(PolyplanError):
    """The Dask scheduler cannot be reached (exit 2)."""


#: The schemes of Dask scheduler addresses (``tcp://host:8786``).
SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")  # tls, ucx: with Dask's configuration for them


def check_address(address: str, where: str = "--scheduler") -> str:
    """``address`` if it has the form of a Dask scheduler address (``tcp://host:port``, or
    ``host:port``, which Dask reads as tcp), else a one-line :class:`~polyplan.errors.ConfigError`
    (before any stage runs)."""
    from .errors import ConfigError

    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    host, colon, port = rest.rpartition(":")
    ok = (colon and scheme in SCHEMES and host and not any(c.isspace() for c in address)
          and port.isdigit() and 0 < int(port) < 65536)
    if not ok:
        raise ConfigError(f"{_clip(address)} is not a Dask scheduler address (e.g. "
                          "tcp://host:8786)", where=where)
    return address


def _collect_quietly() -> None:
    import gc
    import sys

    hook = sys.unraisablehook
    sys.unraisablehook = lambda *_: None
    try:
        gc.collect()
    finally:
        sys.unraisablehook = hook


def _quiet_dask() -> None:
    for name in ("distributed", "distributed.worker", "distributed.scheduler",
                 "distributed.nanny", "distributed.core", "distributed.client"):
        logging.getLogger(name).setLevel(logging.ERROR)


@contextlib.contextmanager
def connect(scheduler: str | None, workers: int = 1, scratch: Path | None = None
            ) -> Iterator[Any]:
    """A ``distributed.Client``: of the scheduler at ``scheduler``, or (None) of a new
    ``LocalCluster`` of ``workers`` single-threaded processes whose files go to
    ``scratch``. Closed (and the local cluster stopped) on the way out."""
    import dask
    from distributed import Client, LocalCluster

    _quiet_dask()
    cluster = None
    settings = {"distributed.worker.daemon": False,
                "distributed.scheduler.allowed-failures": 5}
    if scratch is not None:
        settings["temporary-directory"] = str(scratch)
    with dask.config.set(settings):
        failure = None
        try:
            if scheduler is None:
                # the dashboard on a free port of this machine only: 8787 may be another
                # cluster's (a warning), and nothing needs to reach it from outside
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, dashboard_address="127.0.0.1:0",
                                       silence_logs=logging.ERROR,
                                       local_directory=None if scratch is None else str(scratch))
                client = Client(cluster, set_as_default=False)
            else:
                # how long to try: distributed.comm.timeouts.connect (default 30 s;
                # DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT in the environment)
                client = Client(scheduler, set_as_default=False,
                                timeout=dask.config.get("distributed.comm.timeouts.connect"))
        except Exception as err:  # noqa: BLE001 - OSError, TimeoutError, ValueError; TypeError
            # (tls:// without an SSL context, ucx:// without UCX): never a traceback
            failure = f"{type(err).__name__}: {_clip(str(err))}"
        if failure is not None:
            if cluster is not None:
                cluster.close()
            # outside the except block: there the traceback still holds the half-built
            # client, whose __del__ would wait a minute and print a traceback at exit
            _collect_quietly()
            raise SchedulerError(f"cannot reach the Dask scheduler ({failure})",
                                 where=scheduler or "LocalCluster")
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def threads(client, wait: float = 30.0) -> int:
    """The worker threads of ``client``'s cluster; waits up to ``wait`` seconds for a
    first worker (a scheduler without workers would queue the tasks for ever)."""
    nthreads = client.nthreads()
    if not nthreads:
        try:
            client.wait_for_workers(1, timeout=wait)
        except TimeoutError:
            raise SchedulerError(f"the Dask scheduler has no workers (waited {wait:g} s): "
                                 "start some with 'dask worker ADDRESS'",
                                 where=str(client.scheduler.address)) from None
        nthreads = client.nthreads()
    return max(1, sum(nthreads.values()))


def task_delay() -> None:
    """Sleep :data:`SLEEP_ENV` seconds (0 when unset)."""
    import os
    import time

    delay = float(os.environ.get(SLEEP_ENV, "0") or 0)
    if delay > 0:
        time.sleep(delay)


@functools.lru_cache(maxsize=1)
def software() -> dict[str, str]:
    """What a task's numbers depend on: polyplan's version and a digest of its source (every
    development commit is the same version), and the versions of CasADi (the solvers are
    its plugins) and numpy."""
    import casadi
    import numpy

    from . import __version__

    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return {"polyplan": __version__, "polyplan source": digest.hexdigest()[:16],
            "casadi": casadi.__version__, "numpy": numpy.__version__}


def _mismatch(mine: dict[str, str], expected: dict[str, str], where: str) -> None:
    """Raise :class:`PipelineError` naming ``where`` if ``mine`` is not ``expected``."""
    if mine != expected:
        diff = ", ".join(f"{k} {mine.get(k)} (this run: {v})" for k, v in expected.items()
                         if mine.get(k) != v)
        raise PipelineError(f"it has {diff}: install the same polyplan, CasADi and numpy on "
                            "every worker (the gains could differ)", where=where)


def same_software(expected: dict[str, str]) -> None:
    """Raise :class:`PipelineError` if this process (a Dask worker) runs other versions
    than ``expected`` (the client's :func:`software`)."""
    mine = software()
    if mine != expected:
        try:
            from distributed import get_worker

            where = f"Dask worker {get_worker().address}"
        except (ImportError, ValueError):
            where = "Dask worker"
        _mismatch(mine, expected, where)


def _run_task(fn: Callable[[Any, Any], Any], shared: Any, task: Any,
              expected: dict[str, str]) -> Any:
    """On a worker: ``fn(shared, task)``, after the versions check."""
    same_software(expected)
    task_delay()
    return fn(shared, task)


def map_tasks(fn: Callable[[Any, Any], Any], shared: Any, make_tasks: Callable[[int], Sequence],
              scheduler: str, *, label: str,
              progress: Callable[[Iterable, int, str], Iterable] = lambda it, n, label: it
              ) -> tuple[list, int]:
    """``[fn(shared, t) for t in tasks]`` on the workers of the Dask scheduler at
    ``scheduler``, in task order, and the cluster's worker threads. ``shared`` (the map, its
    decomposition, ...) is sent to every worker once; ``make_tasks(threads)`` cuts the work
    for that many threads. ``fn`` is a module-level function (the workers import it by
    name). A task whose worker is lost is run again elsewhere by the scheduler (as is the
    task holding ``shared``); one that every worker it ran on died of
    (``distributed.scheduler.allowed-failures``) is a :class:`PipelineError`; a task's own
    error (a :class:`PolyplanError`) is raised as it is, any other (a worker without this
    polyplan) as one :class:`PipelineError` line."""
    from concurrent.futures import CancelledError

    from distributed import KilledWorker, as_completed

    with connect(scheduler) as client:
        jobs = threads(client)
        tasks = list(make_tasks(jobs))
        expected = software()
        _check_workers(client, expected, label)
        try:
            # the shared data as the result of a task, not scattered: the scheduler can
            # compute a task's result again when every worker holding it is lost (scattered
            # data is gone with them); its size in the graph is expected
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*[Ll]arge graph.*")
                warnings.filterwarnings("ignore", message=".*[Ll]arge object.*")
                work = client.submit(_shared, shared, pure=False)
            failed = work.exception(timeout=SHARED_TIMEOUT)  # waits; None: it is there
            if failed is not None:
                raise failed
            # ... and on every worker before the tasks are placed: else they would all go to
            # the worker that holds it
            client.replicate([work])
        except PolyplanError:
            raise
        except Exception as err:  # noqa: BLE001 - a worker that cannot take the map
            raise PipelineError(f"the Dask workers cannot take the map ({type(err).__name__}: "
                                f"{_clip(str(err))}): do they have this polyplan installed?",
                                where=label) from None
        # no retries: a task that raises raises again (the gains are a function of the
        # task); a task whose worker is lost is the scheduler's to run again elsewhere
        # (distributed.scheduler.allowed-failures), then KilledWorker
        futures = {client.submit(_run_task, fn, work, t, expected, pure=False): i
                   for i, t in enumerate(tasks)}
        results: list[Any] = [None] * len(tasks)
        for fut in progress(as_completed(list(futures), loop=client.loop), len(tasks), label):
            i = futures[fut]
            what = f"task {i + 1} of {len(tasks)}"
            try:
                results[i] = fut.result()
            except PolyplanError:
                raise  # the task's own error, as a local run gives it
            except KilledWorker:
                raise PipelineError(f"{what}: every Dask worker that ran it died (out of "
                                    "memory, or a solver crashed); rerun without --scheduler "
                                    "to see where", where=label) from None
            except CancelledError:
                raise SchedulerError(f"the scheduler dropped {what} (lost connection, or the "
                                     "scheduler stopped)", where=scheduler) from None
            except Exception as err:  # noqa: BLE001 - e.g. a worker without this polyplan
                raise PipelineError(f"{what} failed on a Dask worker ({type(err).__name__}: "
                                    f"{_clip(str(err))}): do the workers have this polyplan "
                                    "installed?", where=label) from None
    return results, jobs


def _check_workers(client, expected: dict[str, str], label: str) -> None:
    """Every worker of the cluster runs :func:`software` and must give ``expected``: one
    error line naming the first that does not, or that cannot run polyplan at all (a
    worker that joins later is checked by its tasks)."""
    try:
        theirs = client.run(software)
    except Exception as err:  # noqa: BLE001 - a worker without polyplan, or an older one
        raise PipelineError(f"a Dask worker cannot run this polyplan ({type(err).__name__}: "
                            f"{_clip(str(err))}): install it on every worker", where=label) from None
    for address, mine in sorted(theirs.items()):
        _mismatch(mine, expected, f"Dask worker {address}")


def _shared(value: Any) -> Any:
    return value
