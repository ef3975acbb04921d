"""The cache under damage (issue 12): tampered, truncated, emptied and deleted artifacts,
an interrupted publish, two runs on one output folder, and runs killed at random points.
Every rerun ends with every stage's files matching its manifest."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from map_texts import SMALL

from polyplan import pipeline
from polyplan.cli import main
from polyplan.config import load_map

POLYPLAN = [sys.executable, "-m", "polyplan.cli"]


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _map(tmp_path: Path) -> Path:
    m = tmp_path / "sq.yaml"
    m.write_text(SMALL)
    return m


def _assert_whole(root: Path) -> None:
    """Every stage folder's files (and published files) match its manifest; no leftovers."""
    stages = [d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")]
    assert sorted(d.name for d in stages) == sorted(pipeline.STAGES)
    for d in stages:
        m = json.loads((d / "manifest.json").read_text())
        ok, why = pipeline.cache_problem(d, m["input_hash"])
        assert ok, (d.name, why)
    assert [p.name for p in root.iterdir() if pipeline.SCRATCH.fullmatch(p.name)] == []


def _mutate(path: Path, kind: str) -> None:
    data = path.read_bytes()
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "delete":
        path.unlink()
    else:  # edit: change one digit (text) or one byte (binary) in the middle
        b = bytearray(data)
        digits = [i for i, c in enumerate(b) if chr(c).isdigit()]
        i = digits[len(digits) // 2] if digits and path.suffix in (".json", ".md") else len(b) // 2
        b[i] = ord("7") if b[i] != ord("7") else ord("3")
        path.write_bytes(bytes(b))


def test_every_damaged_artifact_is_detected_and_recomputed(tmp_path):
    m = _map(tmp_path)
    out = tmp_path / "out"
    r = _cli("run", m, "--out", out)
    assert r.exit_code == 0, r.output
    root = out / "sq"
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.name != ".lock")
    assert len(files) > 20
    kinds = ["edit", "truncate", "empty", "delete"]
    for i, f in enumerate(files):
        kind = kinds[i % len(kinds)]
        _mutate(f, kind)
        r = _cli("run", m, "--out", out)
        assert r.exit_code == 0, (f, kind, r.output)
        assert "Traceback" not in r.output
        stage = f.parent.name if f.parent != root else "report"
        assert f"[{stage}] ran" in r.stdout, (f, kind, r.stdout)
        if f.name != "manifest.json":
            assert f"[{stage}] recomputing: " in r.stdout, (f, kind, r.stdout)
        _assert_whole(root)
    r = _cli("run", m, "--out", out)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("[")]
    assert lines and all("skipped" in ln for ln in lines), r.stdout


@pytest.mark.parametrize("what", ["gain", "vertex", "plan {}"])
def test_hand_edits_are_not_certified(tmp_path, what):
    """Edit a gain in controllers.json, a vertex in cells.json, or empty plan.json: the
    rerun says so and recomputes; the stored values are the computed ones again."""
    m = _map(tmp_path)
    out = tmp_path / "out"
    assert _cli("run", m, "--until", "check", "--out", out).exit_code == 0
    root = out / "sq"
    path = {"gain": root / "synthesize" / "controllers.json",
            "vertex": root / "decompose" / "cells.json", "plan {}": root / "plan" / "plan.json"}[what]
    data = json.loads(path.read_text())
    good = json.loads(path.read_text())
    if what == "gain":
        data["cells"][0]["k"][0] = 123.0
        path.write_text(json.dumps(data, indent=1))
    elif what == "vertex":
        data["vertices"][0][0] += 1.0
        path.write_text(json.dumps(data, indent=1))
    else:
        path.write_text("{}")
    r = _cli("run", m, "--until", "check", "--out", out)
    assert r.exit_code == 0, r.output
    assert f"[{path.parent.name}] recomputing: {path.name} does not match its manifest" in r.stdout
    again = json.loads(path.read_text())
    if what == "gain":
        assert again["cells"][0]["k"] == good["cells"][0]["k"]
    else:
        assert again == good


def test_interrupted_publish_is_detected(tmp_path, monkeypatch):
    """Killed after the top-level report.md was written, before report/ was renamed into
    place: the rerun sees that the pieces disagree and writes the report again."""
    m = _map(tmp_path)
    cfg = load_map(m)
    out = tmp_path / "out"
    pipeline.run(cfg, out=out)
    root = out / "sq"
    text = m.read_text().replace("samples: 50", "samples: 60")
    m.write_text(text)
    cfg2 = load_map(m)
    real = pipeline.files.write_atomic  # what the runner calls

    def killed(folder, files):
        if folder.name == "report":
            raise KeyboardInterrupt
        return real(folder, files)

    monkeypatch.setattr(pipeline.files, "write_atomic", killed)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg2, out=out)
    monkeypatch.setattr(pipeline.files, "write_atomic", real)
    reports = pipeline.run(cfg2, out=out)
    assert [r.status for r in reports if r.stage == "report"] == ["ran"]
    _assert_whole(root)
    (root / "report.md").unlink()  # a missing top-level report.md
    reports = pipeline.run(cfg2, out=out)
    assert [r.status for r in reports if r.stage == "report"] == ["ran"]
    _assert_whole(root)


def test_two_runs_on_one_output_folder(tmp_path):
    m = _map(tmp_path)
    out = tmp_path / "out"
    procs = [subprocess.Popen(POLYPLAN + ["run", str(m), "--out", str(out), "--force"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (_so, se) in zip(procs, results, strict=True):
        assert p.returncode == 0, se
        assert se.strip() == "", se  # no traceback, and no CasADi/shapely warning lines
    _assert_whole(out / "sq")
    r = _cli("run", m, "--out", out)
    assert r.exit_code == 0 and "ran" not in r.stdout, r.stdout


def test_runs_killed_at_random_points_leave_a_consistent_cache(tmp_path):
    m = _map(tmp_path)
    out = tmp_path / "out"
    t0 = time.perf_counter()
    first = subprocess.run(POLYPLAN + ["run", str(m), "--out", str(out)], capture_output=True,
                           text=True, timeout=600)
    duration = time.perf_counter() - t0
    assert first.returncode == 0, first.stderr
    rng = random.Random(12)
    for _ in range(3):
        p = subprocess.Popen(POLYPLAN + ["run", str(m), "--out", str(out), "--force"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.3, 1.0) * duration)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=60)
        r = _cli("run", m, "--out", out)
        assert r.exit_code == 0, r.output
        _assert_whole(out / "sq")


def test_a_second_run_waits_for_the_lock(tmp_path):
    import fcntl
    import os

    m = _map(tmp_path)
    out = tmp_path / "out"
    (out / "sq").mkdir(parents=True)
    fd = os.open(out / "sq" / ".lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        p = subprocess.Popen(POLYPLAN + ["run", str(m), "--until", "decompose", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(10)  # time to start; it must still be waiting for the lock
        assert p.poll() is None and not (out / "sq" / "decompose").exists()
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    so, se = p.communicate(timeout=300)
    assert p.returncode == 0, se
    assert f"waiting: another polyplan run is writing {out / 'sq'}/" in so
    assert (out / "sq" / "decompose" / "cells.json").is_file()


def test_leftovers_of_killed_runs_are_removed(tmp_path):
    m = _map(tmp_path)
    out = tmp_path / "out"
    root = out / "sq"
    root.mkdir(parents=True)
    for name in (".plan.tmp-99999", ".plan.tmp-1-abc", ".decompose.old-4242-x", ".report.md.tmp-7-y"):
        if name.endswith("-y"):
            (root / name).write_text("half")
        else:
            (root / name).mkdir()
            (root / name / "cells.json").write_text("{")
    (root / "keep.txt").write_text("not ours")
    r = _cli("run", m, "--until", "plan", "--out", out)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in root.iterdir()) == [".lock", "decompose", "keep.txt", "plan"]


def test_an_output_folder_that_cannot_be_created(tmp_path, monkeypatch):
    m = _map(tmp_path)
    real = Path.mkdir

    def denied(self, *a, **k):
        if "denied" in str(self):
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", denied)
    r = _cli("run", m, "--until", "decompose", "--out", tmp_path / "denied")
    assert r.exit_code == 2 and r.exception is None or isinstance(r.exception, SystemExit)
    assert r.stderr.strip() == f"error: {tmp_path / 'denied'}: cannot write the artifacts: " \
        "Permission denied", r.stderr
