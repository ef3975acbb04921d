"""What the CLI prints: one line per stage by default, the tables with -v, nothing but errors
with -q; lazy imports (validate loads neither matplotlib nor CasADi); the progress bar."""

import io
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from polyplan.cli import main
from polyplan.progress import Progress, is_progress_line, progress

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
TOO_FAST = ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml"
UNTIL_CHECK = ["decompose", "plan", "synthesize", "check"]


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_default_is_one_line_per_stage_and_the_tables_go_to_summary_md(tmp_path):
    r = _run("run", FIG2, "--out", tmp_path, "--until", "check")
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert len(lines) == len(UNTIL_CHECK), r.stdout
    for line, stage in zip(lines, UNTIL_CHECK, strict=True):
        assert line.startswith(f"[{stage}] ran in "), line
    assert r.stderr == ""
    for stage in ("synthesize", "check"):
        assert "| cell |" in (tmp_path / "fig2" / stage / "summary.md").read_text()
    # skipped stages: one line each too
    r = _run("run", FIG2, "--out", tmp_path, "--until", "check")
    assert [ln.split()[1] for ln in r.stdout.splitlines()] == ["skipped:"] * len(UNTIL_CHECK)


@pytest.mark.parametrize("where", ["group", "command"])
def test_verbose_prints_exactly_the_summaries(tmp_path, where):
    args = ["run", FIG2, "--out", tmp_path, "--until", "check"]
    r = _run("-v", *args) if where == "group" else _run(*args, "-v")
    assert r.exit_code == 0, r.output
    d = tmp_path / "fig2"
    tables = [(d / s / "summary.md").read_text() for s in ("decompose", "synthesize", "check")]
    stage_lines = [ln for ln in r.stdout.splitlines(keepends=True) if ln.startswith("[")]
    assert [ln.split("]")[0][1:] for ln in stage_lines] == UNTIL_CHECK
    # everything else is the tables, as written to summary.md, each echoed once
    rest = r.stdout
    for ln in stage_lines:
        rest = rest.replace(ln, "", 1)
    assert rest == "".join(t + "\n" for t in tables)


@pytest.mark.parametrize("args", [
    ["-q", "run", FIG2, "--until", "check", "--out"],
    ["run", FIG2, "--until", "check", "--quiet", "--out"],
    ["synthesize", FIG2, "-q", "--out"],
    ["decompose", FIG2, "-q", "--out"],
    ["-q", "validate", FIG2],
    ["validate", FIG2, "-q"],
])
def test_quiet_prints_nothing(tmp_path, args):
    r = _run(*args, tmp_path) if args[-1] == "--out" else _run(*args)
    assert r.exit_code == 0, r.output
    assert r.stdout == "" and r.stderr == ""


def test_quiet_still_prints_the_error_line(tmp_path):
    r = _run("-q", "synthesize", TOO_FAST, "--out", tmp_path)
    assert r.exit_code == 1
    assert r.stdout == ""
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: fig2-too-fast: ")
    r = _run("-q", "validate", tmp_path / "missing.yaml")
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and r.stdout == ""


def test_quiet_and_verbose_together_is_a_one_line_error(tmp_path):
    r = _run("-q", "run", FIG2, "-v", "--out", tmp_path)
    assert r.exit_code == 2
    assert r.stderr == "error: -q/--quiet and -v/--verbose exclude each other\n"
    assert not (tmp_path / "fig2").exists()


HEAVY = ("matplotlib", "casadi", "control", "scipy")
SCRIPT = """
import sys
from polyplan.cli import main
try:
    main({args!r}, standalone_mode=False)
except SystemExit as e:
    assert not e.code, e.code
print(" ".join(sorted({{m.split(".")[0] for m in sys.modules}} & set({heavy!r}))))
"""


@pytest.mark.parametrize("args, absent", [
    (["validate", str(FIG2)], HEAVY),
    (["stages"], HEAVY),
    (["decompose", str(FIG2), "--out", "{out}"], ("casadi", "control", "scipy")),
])
def test_lazy_imports(tmp_path, args, absent):
    args = [a.replace("{out}", str(tmp_path)) for a in args]
    p = subprocess.run([sys.executable, "-c", SCRIPT.format(args=args, heavy=HEAVY)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    loaded = set(p.stdout.splitlines()[-1].split())
    assert not loaded & set(absent), loaded
    if args[0] == "decompose":  # the figure needs matplotlib: the check above can fail
        assert "matplotlib" in loaded


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_is_time_based_with_eta():
    now = [0.0]
    out = _Tty()
    bar = Progress(10, "synthesize", out, delay=1.0, every=0.5, clock=lambda: now[0])
    bar.update(1)  # within the first second: nothing
    assert out.getvalue() == ""
    now[0] = 2.0
    bar.update(4)  # 4 of 10 in 2 s: 3 s to go
    assert out.getvalue().endswith("4/10 elapsed 0:02 ETA 0:03")
    now[0] = 2.1
    bar.update(5)  # too soon to redraw
    assert "5/10" not in out.getvalue()
    now[0] = 5.0
    bar.close()
    assert out.getvalue().endswith("5/10 elapsed 0:05 ETA 0:05\n")


def test_progress_off_a_terminal_is_a_line_every_few_seconds():
    """A log (a pipe, CI) gets whole lines, no redraws: none for a short loop, then one per
    log_every seconds of a slow one (a real slow loop, not a mocked clock), and the end."""
    import time

    out = io.StringIO()
    assert list(progress(range(5), 5, "x", out, delay=0.0, every=0.0)) == list(range(5))
    assert out.getvalue() == ""  # fast: nothing (the default is a line every 5 s)

    def slow(n):
        for i in range(n):
            time.sleep(0.05)
            yield i

    out = io.StringIO()
    t0 = time.monotonic()
    assert list(progress(slow(24), 24, "synthesize", out, log_every=0.3)) == list(range(24))
    seconds = time.monotonic() - t0
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and out.getvalue().endswith("\n")
    assert 2 <= len(lines) <= seconds / 0.3 + 2, (len(lines), seconds)
    assert all(ln.startswith("synthesize [") and " elapsed " in ln for ln in lines)
    assert all(is_progress_line(ln) for ln in lines)
    assert lines[-1].startswith("synthesize [" + "#" * 30 + "] 24/24 ")


def test_heartbeat_reports_a_silent_stage_every_few_seconds():
    """A stage without a bar (a real busy loop and a sleep) gets a line every ``every``
    seconds; one whose bar logs more often gets none."""
    import time

    from polyplan.progress import Heartbeat

    out = io.StringIO()
    with Heartbeat("[refine]", out, every=0.3, tick=0.05) as hb:
        assert hb.active
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.7:  # busy Python code
            sum(range(1000))
        time.sleep(0.5)  # and a blocking call
    lines = out.getvalue().splitlines()
    assert 3 <= len(lines) <= 6, lines
    assert all(ln.startswith("[refine] still running, 0:0") and ln.endswith(" elapsed")
               and is_progress_line(ln) for ln in lines)
    assert not is_progress_line("error: m.yaml: gains.K_V: still running, 0:01 elapsed")
    import signal

    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # the timer is gone

    def slow(n):
        for i in range(n):
            time.sleep(0.05)
            yield i

    out = io.StringIO()
    with Heartbeat("[synthesize]", out, every=0.5, tick=0.05):
        list(progress(slow(20), 20, "synthesize", out, log_every=0.2))
    assert "still running" not in out.getvalue()
    assert out.getvalue().count("synthesize [") >= 3


def test_a_slow_stage_is_never_silent_for_long(tmp_path, monkeypatch):
    """Through the pipeline: a stage (plan, made slow) reports that it is still running."""
    import dataclasses
    import time

    from polyplan import pipeline
    from polyplan.config import load_map
    from polyplan.pipeline import registry
    from polyplan.progress import Heartbeat

    plan = registry.STAGES["plan"]

    def slow_compute(s, up, ctx):
        time.sleep(1.0)
        return plan.compute(s, up, ctx)

    stages = dict(registry.STAGES, plan=dataclasses.replace(plan, compute=slow_compute))
    monkeypatch.setattr(registry, "STAGES", stages)
    err = io.StringIO()
    lines = []
    ctx = pipeline.RunContext(heartbeat=lambda label: Heartbeat(label, err, every=0.3,
                                                                tick=0.05))
    pipeline.run(load_map(FIG2), out=tmp_path, until="plan", echo=lines.append, ctx=ctx)
    beats = err.getvalue().splitlines()
    assert any(b.startswith("[plan] still running") for b in beats), beats
    assert all(b.split("]")[0] in ("[decompose", "[plan", "[writing the artifacts")
               and "] still running, 0:0" in b for b in beats), beats  # (a busy machine)
    assert [ln.split("]")[0] for ln in lines] == ["[decompose", "[plan"]


def test_the_cli_reports_long_stages_unless_quiet():
    from polyplan.cli import _run_context
    from polyplan.progress import Heartbeat

    with main.make_context("polyplan", ["run", str(FIG2)]) as ctx, ctx.scope():
        assert isinstance(_run_context()[1].heartbeat("[x]"), Heartbeat)
    with main.make_context("polyplan", ["-q", "run", str(FIG2)]) as ctx, ctx.scope():
        assert not isinstance(_run_context()[1].heartbeat("[x]"), Heartbeat)


def test_quiet_silences_the_qp_solver_too(tmp_path):
    """qpOASES prints its error chains (e.g. 'Premature homotopy termination') whatever its
    printLevel; on the pillar hall with CLP one such line reached stdout under -q."""
    import yaml
    from map_texts import pillar_hall

    m = tmp_path / "pillar-hall.yaml"
    m.write_text(yaml.safe_dump(pillar_hall()))
    # a subprocess: the solver writes to file descriptor 1, which CliRunner does not see
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "polyplan.cli", "-q", "synthesize", str(m),
                        "--solver", "clp", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "" and r.stderr == ""


def test_a_logged_progress_bar_ends_with_one_final_line():
    """Off a terminal the bar logs whole lines; when its last update already logged the
    final count, closing it does not write that line again."""
    import io

    from polyplan.progress import Progress

    out = io.StringIO()
    bar = Progress(3, "deform", stream=out, log_every=0.0)
    for done in (1, 2, 3):
        bar.update(done)
    bar.close()
    lines = out.getvalue().splitlines()
    assert [ln.split(" elapsed")[0] for ln in lines] == [
        "deform [##########--------------------] 1/3",
        "deform [####################----------] 2/3",
        "deform [##############################] 3/3"]
    out = io.StringIO()
    bar = Progress(3, "deform", stream=out, log_every=0.0)
    bar.update(1)
    bar.log_every = 1e9  # the last updates are not logged: closing writes the end
    bar.update(3)
    bar.close()
    assert out.getvalue().splitlines()[-1].startswith("deform [####") and \
        "3/3" in out.getvalue().splitlines()[-1] and len(out.getvalue().splitlines()) == 2
