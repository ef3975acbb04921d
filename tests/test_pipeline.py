"""Pipeline: artifacts and manifests, skipping unchanged stages, --force, atomic writes."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from polyplan import pipeline
from polyplan.cli import main
from polyplan.config import load_map

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_run_writes_artifacts_and_second_run_skips(tmp_path):
    r = _run("run", FIG2, "--out", tmp_path)
    assert r.exit_code == 0, r.output
    assert "[decompose] ran" in r.stdout and "[plan] ran" in r.stdout
    d = tmp_path / "fig2"
    cells = json.loads((d / "decompose" / "cells.json").read_text())
    assert set(cells) >= {"vertices", "cells", "adjacency"}
    assert all(set(c) >= {"id", "vertex_ids"} for c in cells["cells"])
    plan = json.loads((d / "plan" / "plan.json").read_text())
    assert len(plan["cells"]) == len(cells["cells"])
    for stage, files in [("decompose", ["cells.json", "cells.png", "summary.md"]),
                         ("plan", ["plan.json", "plan.png"])]:
        m = json.loads((d / stage / "manifest.json").read_text())
        assert m["files"] == sorted(files) and len(m["input_hash"]) == 64
        assert m["packages"]["shapely"] and m["wall_time_s"] >= 0
        assert (d / stage / f"{stage if stage == 'plan' else 'cells'}.png").read_bytes()[:8] \
            == b"\x89PNG\r\n\x1a\n"
    mtime = (d / "plan" / "plan.json").stat().st_mtime_ns
    r2 = _run("run", FIG2, "--out", tmp_path)
    assert r2.exit_code == 0
    assert "[decompose] skipped" in r2.stdout and "[plan] skipped" in r2.stdout
    assert (d / "plan" / "plan.json").stat().st_mtime_ns == mtime
    r3 = _run("run", FIG2, "--out", tmp_path, "--force")
    assert "[decompose] ran" in r3.stdout and "[plan] ran" in r3.stdout
    # no temporary folders are left behind (.lock is the output folder's lock file)
    assert sorted(p.name for p in d.iterdir()) == [
        ".lock", "check", "decompose", "deform", "plan", "refine", "report", "report.md",
        "simulate", "synthesize"]


def test_changing_the_objective_reruns_only_plan(tmp_path):
    text = FIG2.read_text()
    m = tmp_path / "fig2.yaml"
    m.write_text(text)
    out = tmp_path / "a"
    assert _run("run", m, "--out", out).exit_code == 0
    m.write_text(text.replace("goal: [85, 45]", "goal: [85, 45]\n  # same goal\n"))
    r = _run("run", m, "--out", out)
    assert "[decompose] skipped" in r.stdout and "[plan] skipped" in r.stdout
    # the goal is an input of decompose (cells are split at it)
    m.write_text(text.replace("goal: [85, 45]", "goal: [80, 40]"))
    r = _run("run", m, "--out", out)
    assert "[decompose] ran" in r.stdout and "[plan] ran" in r.stdout
    # simulation settings are no input of either stage
    m.write_text(text.replace("random_starts: 10", "random_starts: 3"))
    r = _run("run", m, "--out", out)
    assert "[decompose] ran" in r.stdout  # goal changed back
    r = _run("run", m, "--out", out)
    assert "[decompose] skipped" in r.stdout


def test_until_and_stage_commands(tmp_path):
    r = _run("decompose", FIG2, "--out", tmp_path)
    assert r.exit_code == 0 and "[plan]" not in r.stdout
    assert not (tmp_path / "fig2" / "plan").exists()
    r = _run("plan", FIG2, "--out", tmp_path)
    assert "[decompose] skipped" in r.stdout and "[plan] ran" in r.stdout
    r = _run("run", FIG2, "--until", "decompose", "--out", tmp_path)
    assert "[plan]" not in r.stdout


def test_damaged_artifacts_are_recomputed(tmp_path):
    assert _run("run", FIG2, "--out", tmp_path).exit_code == 0
    (tmp_path / "fig2" / "plan" / "plan.png").unlink()
    r = _run("run", FIG2, "--out", tmp_path)
    assert "[decompose] skipped" in r.stdout and "[plan] ran" in r.stdout
    (tmp_path / "fig2" / "decompose" / "manifest.json").write_text("{not json")
    r = _run("run", FIG2, "--out", tmp_path)
    assert "[decompose] ran" in r.stdout


def test_interrupted_write_leaves_the_previous_result(tmp_path, monkeypatch):
    cfg = load_map(FIG2)
    pipeline.run(cfg, out=tmp_path)
    before = (tmp_path / "fig2" / "plan" / "plan.json").read_bytes()

    def boom(*a, **k):
        raise KeyboardInterrupt

    stage = pipeline.STAGES["plan"]
    monkeypatch.setitem(pipeline.STAGES, "plan",
                        pipeline.Stage(**{**stage.__dict__, "files": boom}))
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg, out=tmp_path, force=True)
    assert (tmp_path / "fig2" / "plan" / "plan.json").read_bytes() == before
    m = json.loads((tmp_path / "fig2" / "plan" / "manifest.json").read_text())
    assert m["files"] == ["plan.json", "plan.png"]


def test_write_atomic_replaces_a_folder_whole(tmp_path):
    f = tmp_path / "s"
    pipeline.write_atomic(f, {"a.txt": b"1", "b.txt": b"2"})
    pipeline.write_atomic(f, {"a.txt": b"3"})
    assert sorted(p.name for p in f.iterdir()) == ["a.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_pipeline_twice_skips_every_stage(tmp_path):
    venv = Path(sys.prefix)
    env = {**os.environ, "VENV": str(venv)}
    # the stamp file tells make the virtualenv is installed; with a foreign VENV there is none
    stamp = venv / ".installed"
    if not stamp.exists():
        pytest.skip("the test interpreter is not a make-managed virtualenv")
    # -o: never reinstall it, even when this checkout's pyproject.toml is newer than the
    # stamp (a second checkout testing with the first one's virtualenv would otherwise point
    # its editable install at itself)
    cmd = ["make", "-s", "-C", str(ROOT), "-o", str(stamp), "pipeline", f"OUT={tmp_path}",
           f"VENV={venv}"]
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0, first.stderr
    assert "[decompose] ran" in first.stdout and "[plan] ran" in first.stdout
    second = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert second.returncode == 0, second.stderr
    lines = [ln for ln in second.stdout.splitlines() if ln.startswith("[")]
    stages = pipeline.load_pipeline(ROOT / "pipelines" / "default.yaml")
    assert len(lines) == len(stages) and all("skipped" in ln for ln in lines), second.stdout


TOP_MAPS = sorted((ROOT / "maps").glob("*.yaml"))


@pytest.mark.parametrize("path", TOP_MAPS, ids=[p.stem for p in TOP_MAPS])
def test_every_map_runs_the_whole_default_pipeline(tmp_path, path):
    """`make pipeline MAP=...` on every map: all cells certified, every trajectory safe and
    arriving (or patrolling), figures and the report written."""
    cfg = load_map(path)
    stages = pipeline.load_pipeline(ROOT / "pipelines" / "default.yaml")
    reports = pipeline.run(cfg, out=tmp_path, stages=stages)
    assert [r.stage for r in reports] == stages
    d = tmp_path / cfg.name
    for f in ("trajectories.png", "vector_field.png", "states.png", "trajectories.npz"):
        assert (d / "simulate" / f).stat().st_size > 0
    text = (d / "report.md").read_text()
    assert "cells certified" in text and "![trajectories](simulate/trajectories.png)" in text
    summary = json.loads((d / "simulate" / "summary.json").read_text())
    assert summary["all_ok"] and summary["trajectories"]


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=20)


@given(st.dictionaries(st.text(max_size=8), _json_values | st.lists(
    st.dictionaries(st.text(max_size=6), _json_values, max_size=4), min_size=1, max_size=5),
    max_size=6))
@settings(max_examples=200, deadline=None)
def test_artifact_json_text_reads_back_equal(data):
    # the artifacts' writer (one key per line, one object of a list per line) is JSON that
    # reads back to the same value, key order included
    from polyplan.artifacts import json_bytes

    text = json_bytes(data)
    assert text.endswith(b"\n")
    back = json.loads(text)
    assert back == data and list(back) == list(data)
    lists = [v for v in data.values()
             if isinstance(v, list) and v and all(isinstance(x, dict) for x in v)]
    lines = text.splitlines()
    assert sum(ln.startswith(b"  {") for ln in lines) == sum(len(v) for v in lists)
    # "{", a line per key, the objects' lines and a closing line per list of objects, "}"
    assert len(lines) == (2 + len(data) + sum(len(v) + 1 for v in lists) if data else 1)


def test_artifact_json_text_writes_keys_as_json_does():
    from polyplan.artifacts import json_bytes

    data = {1: [{"a": 1}], False: 2, None: "x", 1.5: []}
    assert json.loads(json_bytes(data)) == json.loads(json.dumps(data))
