"""A real dask.distributed cluster for the tests: a scheduler and two single-threaded
workers, each a subprocess in its own process group (``dask scheduler`` / ``dask worker``),
whose tasks sleep first (``polyplan.cluster.SLEEP_ENV``) so that a run lasts long enough
to kill a worker in the middle."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from polyplan.cluster import SLEEP_ENV

BIN = Path(sys.executable).parent


def dask_command(*args) -> list[str]:
    exe = BIN / "dask"
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "dask", *args]


def stop(p: subprocess.Popen) -> None:
    """Kill ``p``'s process group (a worker and its nanny) and reap it."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout=10)


def wait_for(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _client_script(address: str, body: str, timeout: float) -> None:
    """Run ``body`` with ``c`` a Client of ``address`` in a subprocess: a client in the test
    process would leave Dask's event-loop thread behind, and a process with threads does
    not fork its worker pools (tests/test_parallel.py checks which start method it gets)."""
    code = (f"from distributed import Client\nwith Client({address!r}, timeout='30s') as c:\n"
            + "".join(f"    {line}\n" for line in body.splitlines()))
    subprocess.run([sys.executable, "-c", code], check=True, timeout=timeout,
                   stdout=subprocess.DEVNULL)


def wait_until_busy(address: str, worker: str, timeout: float = 120) -> None:
    """Return once the worker named ``worker`` is processing a task."""
    _client_script(address, f"""import time
end = time.monotonic() + {timeout}
w = next(a for a, x in c.scheduler_info()['workers'].items() if x['name'] == {worker!r})
while not c.processing().get(w):
    assert time.monotonic() < end, 'no task reached worker {worker}'
    time.sleep(0.05)""", timeout + 60)


@contextlib.contextmanager
def dask_cluster(folder: Path, sleep: float = 0.5, workers: int = 2
                 ) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """Yields (scheduler address, worker processes); everything is killed after."""
    folder.mkdir(parents=True, exist_ok=True)
    sched_file = folder / "scheduler.json"
    env = {**os.environ, SLEEP_ENV: str(sleep)}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    procs = []
    try:
        procs.append(subprocess.Popen(
            dask_command("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                         "--scheduler-file", str(sched_file)),
            cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True))
        wait_for(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60,
                 "the scheduler file")
        wait_for(lambda: "address" in sched_file.read_text(), 10, "the scheduler address")
        address = json.loads(sched_file.read_text())["address"]
        started = []
        for i in range(workers):
            (folder / f"w{i}").mkdir()
            started.append(subprocess.Popen(
                dask_command("worker", address, "--nthreads", "1", "--nworkers", "1",
                             "--no-dashboard", "--host", "127.0.0.1", "--local-directory",
                             str(folder / f"w{i}"), "--name", f"w{i}"),
                cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True))
        procs += started
        _client_script(address, f"c.wait_for_workers({workers}, timeout=60)", 90)
        yield address, started
    finally:
        for p in reversed(procs):
            stop(p)


def kill_worker_process(nanny: subprocess.Popen) -> None:
    """SIGKILL the worker process that ``nanny`` (a ``dask worker`` command) runs, not the
    nanny: the nanny starts a new worker, with none of the old one's data."""
    children = Path(f"/proc/{nanny.pid}/task/{nanny.pid}/children").read_text().split()
    assert children, "the nanny has no worker process"
    for pid in children:
        with contextlib.suppress(ProcessLookupError):
            os.kill(int(pid), signal.SIGKILL)
