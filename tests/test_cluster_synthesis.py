"""--scheduler ADDRESS: the synthesize stage's blocks of cells, and the deform stage's jitter
samples, on a real dask.distributed cluster (a scheduler and two workers started here as
subprocesses) give the serial run's controllers and curves to the last digit, also when a
worker is killed in the middle; a worker with other versions refuses its task; an
unreachable scheduler is one error line."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from dask_cluster import dask_cluster, kill_worker_process, stop, wait_until_busy
from test_parallel import _controllers, _hall

from polyplan.cli import main
from polyplan.cluster import same_software, software
from polyplan.errors import PipelineError
from polyplan.synthesis.design import BLOCK

BIN = Path(sys.executable).parent
FIG2 = Path(__file__).resolve().parents[1] / "maps" / "fig2.yaml"


def _serial(tmp_path, m):
    r = CliRunner().invoke(main, ["synthesize", str(m), "--jobs", "1", "--out",
                                  str(tmp_path / "serial"), "--allow-infeasible"])
    assert r.exit_code == 0, r.output
    return _controllers(tmp_path / "serial" / "hall")


def _env(**extra) -> dict:
    env = {**os.environ, **extra}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


def _synthesize_killing(m, address: str, out: Path, kill) -> None:
    """``polyplan synthesize m --scheduler address``, with ``kill(run)`` called once worker
    w0 holds a task; the run must succeed."""
    run = subprocess.Popen([str(BIN / "polyplan"), "synthesize", str(m), "--scheduler", address,
                            "--out", str(out), "--allow-infeasible"], env=_env(),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    try:
        wait_until_busy(address, "w0")
        kill(run)
        _, stderr = run.communicate(timeout=300)
    finally:
        stop(run)
    assert run.returncode == 0, stderr


def test_a_real_scheduler_gives_the_serial_controllers_even_when_a_worker_dies(tmp_path):
    m = _hall(tmp_path, k=10)  # ~230 cells: 4 blocks, so 4 tasks on 2 workers
    serial, _ = _serial(tmp_path, m)
    assert len(serial["cells"]) > 3 * BLOCK
    with dask_cluster(tmp_path / "cluster", sleep=2.0) as (address, workers):
        # the option, all workers alive
        p = subprocess.run([str(BIN / "polyplan"), "synthesize", str(m), "--scheduler", address,
                            "--out", str(tmp_path / "remote"), "--allow-infeasible"],
                           env=_env(), capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        remote, stats = _controllers(tmp_path / "remote" / "hall")
        assert stats["scheduler"] == address and stats["jobs"] == 2
        assert json.dumps(remote) == json.dumps(serial)  # equal text is equal bits

        # fig2's jitter Monte Carlo (50 samples; its 18 cells are solved locally)
        for args, folder in (([], "local"), (["--scheduler", address], "jitter")):
            p = subprocess.run([str(BIN / "polyplan"), "deform", str(FIG2), "--jobs", "1", *args,
                                "--out", str(tmp_path / folder)], env=_env(),
                               capture_output=True, text=True, timeout=300)
            assert p.returncode == 0, p.stderr
        deform = [(tmp_path / f / "fig2" / "deform" / "deform.json").read_bytes()
                  for f in ("local", "jitter")]
        assert deform[0] == deform[1] and b'"jitter"' in deform[0]

        # worker w0 (and its nanny) killed while it holds a task
        def kill(run):
            assert run.poll() is None, "the run ended before a worker could be killed"
            stop(workers[0])

        _synthesize_killing(m, address, tmp_path / "killed", kill)
        killed, stats = _controllers(tmp_path / "killed" / "hall")
        assert [c["id"] for c in killed["cells"]] == list(range(len(serial["cells"])))
        assert json.dumps(killed) == json.dumps(serial)  # nothing lost, nothing twice


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")
def test_the_only_worker_restarted_by_its_nanny_still_gives_the_serial_controllers(tmp_path):
    """The map is sent to the workers as a task's result, which the scheduler computes again
    when the worker holding it is lost: with one worker, killed while it solves a block and
    started again by its nanny, nothing is lost (scattered data would be)."""
    m = _hall(tmp_path, k=10)
    serial, _ = _serial(tmp_path, m)
    with dask_cluster(tmp_path / "cluster", sleep=2.0, workers=1) as (address, workers):
        _synthesize_killing(m, address, tmp_path / "killed",
                            lambda run: kill_worker_process(workers[0]))
    killed, _ = _controllers(tmp_path / "killed" / "hall")
    assert json.dumps(killed) == json.dumps(serial)


def test_a_worker_with_other_versions_refuses_its_task():
    same_software(software())  # the same: nothing to say
    other = {**software(), "casadi": "0.0.1"}
    with pytest.raises(PipelineError, match=r"casadi .* \(this run: 0\.0\.1\).*same polyplan"):
        same_software(other)
    # a development copy with other code has the same version: its source digest differs
    assert len(software()["polyplan source"]) == 16
    other = {**software(), "polyplan source": "0" * 16}
    with pytest.raises(PipelineError, match="polyplan source"):
        same_software(other)


def test_an_unreachable_scheduler_is_one_line_exit_2(tmp_path):
    m = _hall(tmp_path)
    p = subprocess.run([str(BIN / "polyplan"), "synthesize", str(m), "--scheduler",
                        "tcp://127.0.0.1:9", "--out", str(tmp_path / "out")],
                       env=_env(DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="2s"),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0], p.stderr
    assert not (tmp_path / "out" / "hall" / "synthesize").exists()


@pytest.mark.parametrize("address, message", [
    ("garbage", "is not a Dask scheduler address"),
    ("http://127.0.0.1:9", "is not a Dask scheduler address"),
    ("tcp://host:notaport", "is not a Dask scheduler address"),
    ("tcp://127.0.0.1:99999", "is not a Dask scheduler address"),
    ("tls://127.0.0.1:1", "cannot reach the Dask scheduler"),  # no SSL context: a TypeError
])
def test_a_malformed_address_is_one_line_at_once(tmp_path, address, message):
    """Refused before any stage runs, or when the client cannot even be built: one line,
    exit 2, at once (the half-built client once waited a minute and printed a traceback)."""
    m = _hall(tmp_path)
    t0 = time.monotonic()
    p = subprocess.run([str(BIN / "polyplan"), "synthesize", str(m), "--scheduler", address,
                        "--out", str(tmp_path / "out")], env=_env(), capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert time.monotonic() - t0 < 30


def test_the_environment_variable_is_the_sweeps_alone(tmp_path):
    """DASK_SCHEDULER_ADDRESS names the sweep's scheduler; a pipeline run uses a cluster only
    when --scheduler asks (a stale variable in a shell must not stop `polyplan run`)."""
    m = _hall(tmp_path)
    p = subprocess.run([str(BIN / "polyplan"), "synthesize", str(m), "--out",
                        str(tmp_path / "out"), "--allow-infeasible"],
                       env={**_env(), "DASK_SCHEDULER_ADDRESS": "tcp://127.0.0.1:9"},
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    _, stats = _controllers(tmp_path / "out" / "hall")
    assert "scheduler" not in stats
