"""`polyplan sweep`: grid parsing and its errors, a local run (table, Pareto front, plot,
nothing written outside --out), and a real dask.distributed scheduler with two workers
(started here as subprocesses): the same table as the local run, also when a worker is
killed mid-sweep."""

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from dask_cluster import dask_cluster, stop, wait_for

from polyplan.cli import main
from polyplan.errors import ConfigError
from polyplan.sweep import pareto, parse_grid_option, split_values

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
BIN = Path(sys.executable).parent
# two points, few random starts: fast, and one of them is the Pareto-best
GRID = ["--grid", "gains.K_V=0.01,0.03", "--grid", "simulation.random_starts=2"]


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _table(folder: Path) -> list[dict]:
    """sweep.csv without the timing column (the only one that may differ between runs)."""
    with open(folder / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.pop("synthesis_s")
    return rows


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    r = _run("sweep", FIG2, *GRID, "--jobs", "1", "--out", out)
    assert r.exit_code == 0, r.output
    return out / "sweep"


def test_values_split_outside_brackets():
    assert split_values("0.1,[0.06,0.5], [1,2]") == ["0.1", "[0.06,0.5]", "[1,2]"]
    assert parse_grid_option("gains.K_V=0.01,0.02") == ("gains.K_V", [0.01, 0.02])
    assert parse_grid_option("decomposition.method=auto,triangles") == (
        "decomposition.method", ["auto", "triangles"])
    for bad in ("gains.K_V", "=1,2", "gains.K_V="):
        with pytest.raises(ConfigError):
            parse_grid_option(bad)


def test_local_sweep_writes_the_table_and_suggests_the_pareto_best(serial):
    rows = _table(serial)
    assert [r["point"] for r in rows] == ["fig2-000", "fig2-001"]
    assert [r["gains.K_V"] for r in rows] == ["[0.01]", "[0.03]"]
    ok, fast = rows
    # K_V 0.03 certifies too (the refine stage would split a cell too deep for it): faster,
    # with less room for errors, and both points are on the front (robustness against
    # arrival time)
    assert float(ok["certified_fraction"]) == 1 and float(fast["certified_fraction"]) == 1
    assert int(ok["cells"]) == 18 and int(fast["cells"]) >= 18
    assert float(ok["min_rho_design"]) > float(fast["min_rho_design"]) > 0
    assert float(ok["mean_arrival_time"]) > float(fast["mean_arrival_time"]) > 0
    assert float(ok["arrived"]) == 1 and float(ok["mean_path_length"]) > 0
    assert (ok["pareto"], ok["suggested"]) == ("yes", "yes")
    assert (fast["pareto"], fast["suggested"]) == ("yes", "")
    md = (serial / "sweep.md").read_text()
    assert "**Suggested:** fig2-000" in md and "| fig2-001 |" in md
    assert (serial / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every point is an ordinary run, with its artifacts
    ctrl = json.loads((serial / "fig2-000" / "fig2" / "synthesize" / "controllers.json").read_text())
    assert ctrl["gains"]["K_V"] == [0.01]


def test_pareto_front_and_suggestion():
    def row(rho, t, cert=1.0):
        return {"error": None, "certified_fraction": cert, "arrived": 1.0, "min_rho_design": rho,
                "mean_arrival_time": t}

    rows = [row(1.0, 10), row(2.0, 20), row(1.5, 15), row(0.5, 12), row(3.0, 5, cert=0.5)]
    front, best = pareto(rows)
    assert front == [0, 1, 2]  # (0.5, 12) is dominated by (1.0, 10); the last is not certified
    assert best == 2  # in the middle of the front: closest to the ideal (2.0, 10)


def test_a_point_never_reads_an_earlier_sweeps_stages(tmp_path):
    """Point folders are named by index: a second sweep into the same folder with fewer
    stages and an uncertified setting must not report the first sweep's results."""
    out = tmp_path / "out"
    r = _run("sweep", FIG2, "--grid", "gains.K_V=0.02", "--grid", "simulation.random_starts=1",
             "--jobs", "1", "--out", out)
    assert r.exit_code == 0, r.output
    f = tmp_path / "sweep.yaml"
    f.write_text(f"name: sweep\nmaps: [{FIG2}]\nstages: [decompose, plan, synthesize, check]\n"
                 "grid: {gains.K_V: [5.0], decomposition.refine: [false]}\n")
    r = _run("sweep", "--pipeline", f, "--jobs", "1", "--out", out)
    assert r.exit_code == 0, r.output
    row = _table(out / "sweep")[0]
    chk = json.loads((out / "sweep" / "fig2-000" / "fig2" / "check" / "check.json").read_text())
    assert chk["certified_cells"] < chk["cells_total"]
    assert float(row["certified_fraction"]) < 1 and row["arrived"] == ""
    assert row["suggested"] == "" and row["pareto"] == ""


def test_hostile_or_huge_grids_are_one_line_errors(tmp_path):
    for grid, message in [("gains.K_V=&a [*a]", "cannot read the value"),
                          ("gains.K_V=" + "[" * 5000, "cannot read the value")]:
        r = _run("sweep", FIG2, "--grid", grid, "--out", tmp_path / "o")
        assert r.exit_code == 2 and r.stderr.count("\n") == 1 and message in r.stderr, r.output
        assert len(r.stderr) < 600
    many = ",".join(str(0.01 + i * 1e-4) for i in range(100))
    r = _run("sweep", FIG2, "--grid", f"gains.K_V={many}", "--grid", f"gains.K_h={many}",
             "--grid", f"synthesis.margin_fraction={','.join(['0.5'] * 100)}",
             "--out", tmp_path / "o")
    assert r.exit_code == 2 and "1,000,000 points; at most 10,000" in r.stderr, r.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, message", [
    (["--grid", "gains.K_X=1,2"], "--grid gains.K_X: unknown key 'gains.K_X' (known: gains.K_h"),
    (["--grid", "environment.boundary=1"], "a grid key is SECTION.KEY with SECTION one of"),
    (["--grid", "gains.K_V"], "expected KEY=V1,V2,..."),
    (["--grid", "gains.K_V=0.01,-0.02"], "gains.K_V: the transversal dynamics"),
    (["--grid", "synthesis.margin_fraction=0.5,abc"], "synthesis.margin_fraction"),
])
def test_bad_grid_is_one_line_exit_2_and_writes_nothing(tmp_path, args, message):
    r = _run("sweep", FIG2, *args, "--out", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.output
    assert not (tmp_path / "out").exists()


def test_bad_sweep_file_is_one_line(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("maps: [m.yaml]\nstages: [decompose, nosuch]\ngrid: {gains.K_V: [0.01]}\n")
    r = _run("sweep", "--pipeline", f, "--out", tmp_path / "out")
    assert r.exit_code == 2 and "stages[1]: unknown stage 'nosuch'" in r.stderr, r.stderr
    r = _run("sweep", "--out", tmp_path / "out")
    assert r.exit_code == 2 and "no map" in r.stderr
    assert not (tmp_path / "out").exists()


def _clean_env(tmp: Path) -> dict:
    """TMPDIR, HOME and the working folder in fresh folders, so that a write outside --out
    shows (Dask's scratch space, its config)."""
    env = dict(os.environ)
    for k in ("TMPDIR", "HOME"):
        (tmp / k).mkdir()
        env[k] = str(tmp / k)
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    env["MPLCONFIGDIR"] = str(tmp / "mpl")  # matplotlib's font cache: not the sweep's doing
    return env


def test_local_cluster_gives_the_serial_table_and_writes_only_under_out(tmp_path, serial):
    env = _clean_env(tmp_path)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    p = subprocess.run([str(BIN / "polyplan"), "sweep", str(FIG2), *GRID, "--jobs", "2",
                        "--out", str(tmp_path / "out")], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    from polyplan.progress import is_progress_line  # the bar's lines (a line every 5 s)

    assert [ln for ln in p.stderr.splitlines() if not is_progress_line(ln)] == [], p.stderr
    assert _table(tmp_path / "out" / "sweep") == _table(serial)
    for d in ("TMPDIR", "HOME", "cwd"):
        assert list((tmp_path / d).iterdir()) == [], d
    assert not (tmp_path / "out" / "sweep" / ".dask").exists()


# ---------------------------------------------------------------- a real scheduler


@pytest.fixture
def cluster(tmp_path):
    with dask_cluster(tmp_path) as c:
        yield c


def test_a_real_scheduler_gives_the_local_table_even_when_a_worker_dies(tmp_path, serial,
                                                                        cluster):
    address, workers = cluster
    out = tmp_path / "remote"
    p = subprocess.run([str(BIN / "polyplan"), "sweep", str(FIG2), *GRID, "--scheduler", address,
                        "--out", str(out)], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    assert _table(out / "sweep") == _table(serial)

    # six points, two workers; one worker (and its nanny) is killed while both are busy
    grid = ["--grid", "gains.K_V=0.005,0.01,0.015,0.02,0.025,0.03",
            "--grid", "simulation.random_starts=2"]
    killed = tmp_path / "killed"
    env = {**os.environ, "DASK_SCHEDULER_ADDRESS": address}  # the variable, not the option
    sweep = subprocess.Popen([str(BIN / "polyplan"), "sweep", str(FIG2), *grid, "--out",
                              str(killed)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        points = killed / "sweep"
        wait_for(lambda: points.is_dir() and len([p for p in points.iterdir()
                                                   if p.name.startswith("fig2-")]) >= 2,
                  120, "two points to start")
        assert sweep.poll() is None, "the sweep ended before a worker could be killed"
        os.killpg(workers[0].pid, signal.SIGKILL)
        stdout, stderr = sweep.communicate(timeout=240)
    finally:
        stop(sweep)
    assert sweep.returncode == 0, stderr
    rows = _table(killed / "sweep")
    ids = [r["point"] for r in rows]
    assert ids == [f"fig2-{i:03d}" for i in range(6)]  # nothing lost, nothing duplicated
    assert "6 points" in stdout
    # the same results as the local run, point by point
    local = tmp_path / "local"
    r = _run("sweep", FIG2, *grid, "--jobs", "1", "--out", local)
    assert r.exit_code == 0, r.output
    assert rows == _table(local / "sweep")
    # no point folder holds leftovers of the killed task (its rerun cleaned them)
    for p in (killed / "sweep").iterdir():
        if p.is_dir():
            assert sorted(x.name for x in (p / "fig2").iterdir() if not x.name.startswith(".lock")) \
                == ["check", "decompose", "plan", "refine", "simulate", "synthesize"], p


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path):
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        r = _run("sweep", FIG2, "--grid", "gains.K_V=0.01", "--scheduler", "tcp://127.0.0.1:9",
                 "--out", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert r.stderr.count("\n") == 1 and "cannot reach the Dask scheduler" in r.stderr, r.stderr
