"""The check stage alone, by parts, on generated halls: ``polyplan run MAP --until
synthesize`` once, then the check stage on the stored controllers in fresh processes.

    .venv/bin/python benchmarks/check.py [--sizes 21,54] [--repeat 5] [--jobs N] [--out DIR]

Maps: the pillar halls of ``benchmarks/pipeline.py`` (k = 21, 54: about 1,000 and 6,400
cells; first order, margin design). Each repeat is a fresh process that imports what a
``polyplan run`` has imported by the time the check runs (the CLI, the figures, the LP
solvers) and loads ``synthesize/controllers.json``; then it times the stage's ``compute``
as a run does (python-control not imported yet: the certificates' closed-loop poles import
it, in this process or in the workers), its ``files`` (``check.json``, ``summary.md``), and
then, warm, two parts of the compute: the certificates (``certify.certify_cells``) and the
stored cells' structure check (``certify.structure_failures``). ``import control``: the
same imports, then python-control's (it imports ``scipy.signal``), in a process of its own.
Wall seconds, and CPU seconds of the process and its workers (``process_time`` and
``RUSAGE_CHILDREN``); best of ``--repeat`` each (the machine may be shared). Each part
starts after a full collection and ends with a collection of the youngest generation: what
a part leaves the garbage collector to do (it pauses it: ``polyplan/gcpause.py``) is
charged to it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from pipeline import cli, write_hall  # noqa: E402

PARTS = ["compute wall", "compute cpu", "files cpu", "certify_cells cpu", "structure cpu",
         "import control"]

#: The timed process: argv[1] the map folder, argv[2] --jobs.
PROBE = r"""
import gc, json, resource, sys, time
from pathlib import Path
import matplotlib.figure, scipy.optimize  # noqa: F401 - imported by the stages before check
import polyplan.cli, polyplan.plots  # noqa: F401
from polyplan import certify
from polyplan.pipeline.stage import RunContext
from polyplan.stages import check, synthesize

def cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + r.ru_utime + r.ru_stime

folder, jobs = Path(sys.argv[1]), int(sys.argv[2])
ctrl = synthesize.load(folder / "synthesize")
out = {}
def timed(name, fn):
    gc.collect()
    c = cpu()
    value = fn()
    gc.collect(0)  # what the part left the collector to do, if it paused it
    out[name] = cpu() - c
    return value
s = check.Settings(folder.name)
def compute():
    w = time.perf_counter()
    rep = check.compute(s, {"synthesize": ctrl}, RunContext(jobs=jobs))
    gc.collect(0)
    out["compute wall"] = time.perf_counter() - w
    return rep
rep = timed("compute cpu", compute)
timed("files cpu", lambda: check.files(s, rep, {"synthesize": ctrl}))
timed("certify_cells cpu", lambda: certify.certify_cells(ctrl, jobs))
timed("structure cpu", lambda: certify.structure_failures(ctrl))
print(json.dumps({"cells": len(ctrl.cells), **out}))
"""

IMPORT = r"""
import time
import matplotlib.figure, scipy.optimize  # noqa: F401
import polyplan.cli, polyplan.plots, polyplan.certify, polyplan.stages.synthesize  # noqa: F401
c = time.process_time()
import control  # noqa: F401
print(time.process_time() - c)
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="21,54", help="pillar grid sizes k")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2, help="--jobs of the check (default 2)")
    ap.add_argument("--out", type=Path, default=None,
                    help="keep the synthesized halls here (reused when present)")
    args = ap.parse_args()
    head = f"{'cells':>6} " + " ".join(f"{p + ' s':>19}" for p in PARTS)
    print(head)
    print("-" * len(head))
    with tempfile.TemporaryDirectory() as tmp:
        base = args.out or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        for k in (int(k) for k in args.sizes.split(",")):
            path, _ = write_hall(k, base)
            out = base / f"out{k}"
            if not (out / f"hall{k}" / "synthesize" / "controllers.json").exists():
                cli(["run", str(path), "--until", "synthesize", "--allow-infeasible",
                     "--out", str(out), "-q"])
            runs = []
            for _ in range(args.repeat):
                r = subprocess.run([sys.executable, "-c", PROBE, str(out / f"hall{k}"),
                                    str(args.jobs)], capture_output=True, text=True, check=True)
                run = json.loads(r.stdout.splitlines()[-1])
                r = subprocess.run([sys.executable, "-c", IMPORT], capture_output=True, text=True,
                                   check=True)
                runs.append({**run, "import control": float(r.stdout.split()[-1])})
            best = {p: min(r[p] for r in runs) for p in PARTS}
            print(f"{runs[0]['cells']:>6} " + " ".join(f"{best[p]:>19.3f}" for p in PARTS),
                  flush=True)


if __name__ == "__main__":
    main()
