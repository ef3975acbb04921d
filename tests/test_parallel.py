"""--jobs N: the synthesize stage on a process pool gives the serial run's controllers to
the last digit, in the same order; small maps stay serial."""

import json

import numpy as np
import yaml
from click.testing import CliRunner

from polyplan.cli import main
from polyplan.synthesis.design import BLOCK
from polyplan.synthesis.parallel import PARALLEL_MIN_CELLS, chunks

TIMINGS = ("solve_time_s", "solver_time_s", "tiebreak_time_s")


def _hall(tmp_path, k: int = 8):
    """A square hall with a jittered k x k grid of square pillars (~150 cells for k = 8)."""
    rng = np.random.default_rng(0)
    side = 10.0 * (k + 1)
    holes = []
    for i in range(k):
        for j in range(k):
            x, y = 10 * (i + 1) - 1.5 + rng.uniform(-2, 2), 10 * (j + 1) - 1.5 + rng.uniform(-2, 2)
            holes.append({"name": f"p{i}-{j}", "vertices": [[x, y], [x + 3, y], [x + 3, y + 3],
                                                            [x, y + 3]]})
    data = {"name": "hall", "environment": {"boundary": [[0, 0], [side, 0], [side, side],
                                                         [0, side]], "holes": holes},
            "objective": {"kind": "stabilize", "goal": [side - 4.0, side - 4.0]},
            "gains": {"K_h": [1.0], "K_V": [0.02]}}
    p = tmp_path / "hall.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _controllers(folder):
    data = json.loads((folder / "synthesize" / "controllers.json").read_text())
    stats = data.pop("stats")
    for c in data["cells"]:
        for k in TIMINGS:
            c.pop(k)
    return data, stats


def test_parallel_synthesis_is_bit_identical_to_serial(tmp_path):
    m = _hall(tmp_path)
    out = {}
    for jobs in (1, 2):
        r = CliRunner().invoke(main, ["synthesize", str(m), "--jobs", str(jobs), "--out",
                                      str(tmp_path / f"j{jobs}"), "--allow-infeasible"])
        assert r.exit_code == 0, r.output
        out[jobs] = _controllers(tmp_path / f"j{jobs}" / "hall")
    (serial, s_stats), (par, p_stats) = out[1], out[2]
    n = len(serial["cells"])
    assert n >= max(PARALLEL_MIN_CELLS, 2 * BLOCK + 1)  # the pool runs, with several blocks
    assert p_stats["jobs"] == 2 and "jobs" not in s_stats
    # json floats are repr()s: equal text is equal bits
    assert json.dumps(par) == json.dumps(serial)
    assert [c["id"] for c in par["cells"]] == list(range(n))


def test_small_maps_stay_serial(tmp_path):
    from pathlib import Path

    fig2 = Path(__file__).resolve().parents[1] / "maps" / "fig2.yaml"
    r = CliRunner().invoke(main, ["synthesize", str(fig2), "--jobs", "2", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    _, stats = _controllers(tmp_path / "fig2")
    assert "jobs" not in stats


def test_chunks_are_whole_blocks_in_order():
    for n in (1, BLOCK - 1, BLOCK, 3 * BLOCK + 5, 6365):
        for parts in (1, 2, 8):
            cs = chunks(n, parts)
            assert [i for c in cs for i in c] == list(range(n))
            assert all(c.start % BLOCK == 0 for c in cs) and len(cs) <= parts


def test_a_process_with_threads_does_not_fork(tmp_path):
    """Forking a process that runs threads can deadlock the child: such a caller (here: a
    thread that is still alive) gets forkserver workers, with the same result."""
    import threading

    from polyplan.api import synthesize
    from polyplan.synthesis import parallel

    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert parallel._start_method() != "fork"
        m = _hall(tmp_path, k=8)
        serial = synthesize(m, jobs=1)
        par = synthesize(m, jobs=2)
    finally:
        stop.set()
        t.join()
    assert parallel._start_method() == "fork"
    n = len(serial.controllers.cells)
    assert n >= PARALLEL_MIN_CELLS and par.controllers.stats["jobs"] == 2
    for a, b in zip(serial.controllers.cells, par.controllers.cells, strict=True):
        assert a.spec.id == b.spec.id and np.array_equal(a.gains["k"], b.gains["k"])


def test_the_memo_is_safe_from_threads():
    """API callers may validate and synthesize from several threads: the memo's lookups
    and evictions are locked (a KeyError escaped before)."""
    import threading

    from polyplan.memo import once

    def work(k):
        return k * 2

    errors = []

    def run(t):
        try:
            for i in range(2000):
                assert once(work, (t * 7 + i) % 9) == 2 * ((t * 7 + i) % 9)
        except Exception as err:  # noqa: BLE001
            errors.append(err)

    threads = [threading.Thread(target=run, args=(t,)) for t in range(6)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []


def _die(cells):  # module level: the pool pickles it by name
    import os

    os._exit(3)


def test_a_dead_worker_is_one_error_line(tmp_path, monkeypatch):
    """A synthesis worker that dies (out of memory, a solver crash; here it exits at once)
    breaks the pool: the run says so in one line with exit 2, no traceback."""
    from polyplan.synthesis import parallel

    monkeypatch.setattr(parallel, "_solve", _die)
    monkeypatch.setattr(parallel, "_start_method", lambda: "fork")  # the child inherits `die`
    m = _hall(tmp_path)
    r = CliRunner().invoke(main, ["synthesize", str(m), "--jobs", "2", "--out",
                                  str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert "a synthesis worker process died" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o" / "hall" / "synthesize").exists()


def test_parallel_check_gives_the_serial_certificates(tmp_path, monkeypatch):
    """The check stage's certificates on a process pool: the same check.json as the serial
    check, cell for cell, in the same order. (First-order cells are evaluated stacked and in
    the parent; here the pool gets them, evaluated one by one, against the stacked serial
    check.)"""
    from polyplan import artifacts, certify
    from polyplan.api import load_map, synthesize

    d = synthesize(load_map(_hall(tmp_path)), jobs=1)
    serial = certify.check_controllers(d.controllers, jobs=1)
    monkeypatch.setattr(certify, "PARALLEL_MIN_CELLS", 16)  # a small hall is enough
    monkeypatch.setattr(certify, "STACKED_CERTIFICATES", {})
    par = certify.check_controllers(d.controllers, jobs=2)
    assert len(par.certificates) == len(d.controllers.cells) >= 16
    assert artifacts.check_to_json("hall", par) == artifacts.check_to_json("hall", serial)


def test_parallel_jitter_gives_the_serial_curves(tmp_path):
    """fig2's jitter Monte Carlo (margin design and the paper design on the same samples) on
    a process pool: the same deform.json as the serial run."""
    from polyplan import artifacts, deformation
    from polyplan.config import load_map as load_config
    from polyplan.pipeline import RunContext, compute

    cfg = load_config("maps/fig2.yaml")
    up = compute(cfg, "simulate", RunContext(allow_infeasible=True))
    final = up["refine"]
    args = (cfg, final.decomposition, final.plan, final.controllers)
    serial = deformation.run_deformations(*args, jobs=1)
    par = deformation.run_deformations(*args, jobs=2)
    jit = [r for r in par.results if r.kind == "jitter"]
    assert jit and len(jit[0].variants) >= deformation.PARALLEL_MIN_SAMPLES
    assert artifacts.deform_to_json(par) == artifacts.deform_to_json(serial)


def test_designs_in_threads_leave_stdout_as_it_was():
    """The chatty solvers' silencing redirects the process's file descriptor 1 and
    sys.stdout: designs running in several threads share one redirection (the last one out
    restores it), so stdout is never left on /dev/null or on a stale buffer (found by
    review: 2 of 3 runs lost stdout for good)."""
    import os
    import sys
    import threading

    from polyplan.api import load_map, synthesize

    m = load_map("maps/fig2.yaml")
    before_fd, before_obj = os.fstat(1), sys.stdout
    errors = []

    def run():
        try:
            synthesize(m, jobs=1)
        except Exception as err:  # noqa: BLE001
            errors.append(err)

    for _ in range(3):
        threads = [threading.Thread(target=run) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        after = os.fstat(1)
        assert (after.st_dev, after.st_ino) == (before_fd.st_dev, before_fd.st_ino)
        assert sys.stdout is before_obj


def _gc_on(_) -> bool:
    import gc

    return gc.isenabled()


def test_a_worker_forked_during_a_collector_pause_collects_again():
    # review finding: the check's order-2 pool is started inside gcpause.paused(), and its
    # workers ran their whole life with the collector off (freeze_inherited did nothing)
    import gc
    import multiprocessing

    from polyplan.gcpause import freeze_inherited, paused

    assert gc.isenabled()
    with paused():
        with multiprocessing.get_context("fork").Pool(1, initializer=freeze_inherited) as pool:
            assert pool.map(_gc_on, [0]) == [True]
        assert not gc.isenabled()
    assert gc.isenabled()
