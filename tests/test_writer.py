"""pipeline/writer.py: a large stage's files are written by a forked child while the run goes
on. Forced here for every stage of fig2 (MIN_CELLS 0), each case in a fresh process (a
process with threads, as pytest's may be after other tests, writes inline): the same files,
byte for byte, as a run that writes them itself (timings aside); a child's error is the
run's, once, after the children are done, with no half-written folder; a child that dies
is one error; a process with threads writes everything itself."""

import json
import os
import re
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

from polyplan import pipeline
from polyplan.config import load_map
from polyplan.pipeline import files as io
from polyplan.pipeline import writer

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
#: What differs between two runs of the same map: timings, and what is computed from them.
VARYING = {"stats", "created", "manifest_sha256", "sha256", "published",
           "bytes"}  # report.md's length: its times have more or fewer digits

CHILD = """
import json, os, sys
from pathlib import Path
from polyplan import pipeline
from polyplan.config import load_map
from polyplan.errors import PolyplanError
from polyplan.pipeline import files as io
from polyplan.pipeline import writer

writer.MIN_CELLS = 0
forked = []
submit = writer.Writers.submit
def counted(self, stage, job, cells):
    if writer.Writers.can_fork():
        forked.append(stage)
    return submit(self, stage, job, cells)
writer.Writers.submit = counted
real = io.write_atomic
{patch}
try:
    pipeline.run(load_map({fig2!r}), out=Path(sys.argv[1]), until={until!r})
    error = None
except PolyplanError as err:
    error = str(err)
print(json.dumps({{"forked": forked, "error": error}}))
"""


def _child_run(out: Path, patch: str = "", until: str | None = None) -> dict:
    code = CHILD.format(patch=textwrap.dedent(patch), fig2=str(FIG2), until=until)
    p = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def _scrub(x):
    if isinstance(x, dict):
        return {k: _scrub(v) for k, v in x.items()
                if k not in VARYING and not k.endswith("_s")}
    if isinstance(x, list):
        return [_scrub(v) for v in x]
    return x


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root``; JSON without its timings, Markdown without its decimals."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != ".lock":
            data = p.read_bytes()
            if p.suffix == ".json":
                data = json.dumps(_scrub(json.loads(data)), sort_keys=True).encode()
            elif p.suffix == ".md":  # its tables show times too: the numbers as in the JSON
                data = re.sub(rb"\d+\.\d+", b"#", data)
            out[str(p.relative_to(root))] = data
    return out


def test_children_write_the_files_a_run_writes_itself(tmp_path):
    pipeline.run(load_map(FIG2), out=tmp_path / "inline")  # MIN_CELLS: fig2 writes inline
    res = _child_run(tmp_path / "forked")
    assert res["error"] is None
    assert res["forked"] == list(pipeline.registry.stage_order(None, None))
    a, b = _tree(tmp_path / "inline"), _tree(tmp_path / "forked")
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name] == b[name], name


def test_a_childs_error_is_the_runs_after_the_others_finished(tmp_path):
    res = _child_run(tmp_path, """
        def full_disk(folder, files):
            if folder.name == "plan":
                raise OSError(28, "No space left on device")
            return real(folder, files)
        io.write_atomic = full_disk  # inherited by the children
        """, until="check")
    assert res["forked"] == ["decompose", "plan", "synthesize", "check"]
    assert "No space left on device" in res["error"] and "\n" not in res["error"]
    root = tmp_path / "fig2"
    assert not (root / "plan").exists()  # no half-written folder
    for stage in ("decompose", "synthesize", "check"):  # the others are complete
        m = json.loads((root / stage / "manifest.json").read_text())
        assert all((root / stage / f).is_file() for f in m["files"]), stage
    assert not [p for p in root.iterdir() if io.SCRATCH.fullmatch(p.name)]


def test_a_child_that_dies_is_one_error(tmp_path):
    res = _child_run(tmp_path, """
        def killed(folder, files):
            if folder.name == "plan":
                os._exit(9)  # as if the kernel killed it
            return real(folder, files)
        io.write_atomic = killed
        """, until="plan")
    assert res["forked"] == ["decompose", "plan"]
    assert "writing the plan stage's files died" in res["error"]


def test_a_process_with_threads_writes_the_files_itself(monkeypatch):
    monkeypatch.setattr(writer, "MIN_CELLS", 0)
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not writer.Writers.can_fork()
        w = writer.Writers()
        done = []
        w.submit("plan", lambda: done.append(os.getpid()), 10**6)
        assert done == [os.getpid()]  # run at once, here
        w.wait()
    finally:
        stop.set()
        t.join()
