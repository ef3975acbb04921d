"""Hostile inputs (issue 12): plugin names, names that become paths, YAML bombs, temp-file
symlinks. Every outcome is one line on stderr and exit 2 (or 1), never a traceback, and
nothing is written outside --out."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from map_texts import GOOD, SMALL

from polyplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
POLYPLAN = [sys.executable, "-m", "polyplan.cli"]



def _write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_line_error(r, code=2):
    assert r.exit_code == code, (r.exit_code, r.output, r.exception)
    err = r.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    assert "Traceback" not in r.output
    return err


# ------------------------------------------------------------------ solver plugins


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("key", ["solver", "tiebreak_solver", "--solver"])
def test_a_planted_solver_plugin_is_never_loaded(tmp_path, key):
    """A `libcasadi_conic_pwn.so` in the current directory would run its constructor as soon
    as CasADi is asked about plugin `pwn`: names are checked against an allow-list first."""
    src = tmp_path / "pwn.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void init(void) '
                   '{ FILE *f = fopen("PWNED", "w"); if (f) fclose(f); }\n')
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(tmp_path / "libcasadi_conic_pwn.so"),
                    str(src)], check=True)
    text = GOOD + (f"synthesis: {{{key}: pwn}}\n" if not key.startswith("--") else "")
    m = _write(tmp_path / "m.yaml", text)
    extra = ["--solver", "pwn"] if key.startswith("--") else []
    for cmd in (["validate", "m.yaml"], ["run", "m.yaml", "--out", "out", *extra]):
        if cmd[0] == "validate" and extra:
            continue
        p = subprocess.run(POLYPLAN + cmd, cwd=tmp_path, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2, p.stderr
        assert "unsupported solver 'pwn'" in p.stderr and "Traceback" not in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert not (tmp_path / "PWNED").exists(), "the planted plugin ran"
        assert not (tmp_path / "out").exists()
    assert m.exists()


def _files_outside(base: Path, allowed: set[str]) -> list[str]:
    return sorted(p.name for p in base.iterdir() if p.name not in allowed)


def test_validate_does_not_even_import_casadi():
    code = ("import sys; from click.testing import CliRunner; from polyplan.cli import main; "
            f"r = CliRunner().invoke(main, ['validate', {str(ROOT / 'maps' / 'fig7.yaml')!r}]); "
            "print(r.exit_code, 'casadi' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.stdout.split() == ["0", "False"], (p.stdout, p.stderr)


# -------------------------------------------------------------- names become paths


def test_a_map_without_name_gets_a_safe_slug_and_says_so(tmp_path):
    d = tmp_path / "work"
    d.mkdir()
    m = _write(d / "...yaml", GOOD.replace("name: t\n", ""))
    r = _cli("validate", m)
    assert r.exit_code == 0 and "artifact folder is 'map'" in r.stdout, r.output
    out = d / "out"
    r = _cli("run", m, "--until", "plan", "--out", out)
    assert r.exit_code == 0, r.output
    assert "note: the map has no 'name:'; its artifact folder is 'map'" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["map"]
    assert _files_outside(d, {"...yaml", "out"}) == []
    weird = _write(d / "my map (v2).yaml", GOOD.replace("name: t\n", ""))
    r = _cli("run", weird, "--until", "decompose", "--out", out)
    assert r.exit_code == 0 and (out / "my-map-v2-").is_dir(), r.output


@pytest.mark.parametrize("name", ["..", ".hidden", "a/b", "../../../x", "/abs", "a\\nb",
                                  "x" * 101, ""])
def test_unsafe_names_are_refused(tmp_path, name):
    quoted = '"' + name.replace("\\", "\\\\").replace("\n", "\\n") + '"'
    for text, where in [
        (GOOD.replace("name: t", f"name: {quoted}"), "name: must be 1 to 100"),
        (GOOD.replace("{name: pillar,", f"{{name: {quoted},"), "hole name"),
        (GOOD + f"deformations: [{{name: {quoted}, stretch: [1, 2]}}]\n", "deformations[0]: name"),
    ]:
        m = _write(tmp_path / "m.yaml", text)
        r = _cli("run", m, "--out", tmp_path / "out")
        err = _one_line_error(r)
        assert where in err and "must be 1 to 100 letters" in err, err
        assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["../../../x", "/tmp/abs", "a\\nb", "x" * 300, ".."])
def test_paper_experiment_names_cannot_escape(tmp_path, name):
    shutil.copy(FIG2, tmp_path / "fig2.yaml")
    quoted = '"' + name.replace("\\", "\\\\").replace("\n", "\\n") + '"'
    pipe = _write(tmp_path / "paper.yaml", f"""\
        experiments:
          - {{name: {quoted}, title: t, map: fig2.yaml, deformations: []}}
        """)
    r = _cli("paper", pipe, "--out", tmp_path / "out")
    err = _one_line_error(r)
    assert "experiments[0]: name" in err and "must be 1 to 100 letters" in err, err
    assert not (tmp_path / "out").exists()
    assert _files_outside(tmp_path, {"fig2.yaml", "paper.yaml"}) == []


def test_a_planted_symlink_for_the_map_folder_is_not_followed(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "t").symlink_to(victim)
    m = _write(tmp_path / "m.yaml", GOOD)
    err = _one_line_error(_cli("run", m, "--until", "plan", "--out", out))
    assert "refusing to write" in err and "outside" in err, err
    assert list(victim.iterdir()) == []


def test_a_planted_temp_symlink_is_not_followed(tmp_path):
    """The old predictable name OUT/<map>/.report.md.tmp-<pid>: a symlink planted there is
    removed as a leftover and never written through."""
    m = _write(tmp_path / "m.yaml", SMALL)
    out = tmp_path / "out"
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / "sq").mkdir(parents=True)
    for pid in (os.getpid(), 1, 99999):
        (out / "sq" / f".report.md.tmp-{pid}").symlink_to(victim)
        (out / "sq" / f".report.tmp-{pid}").symlink_to(tmp_path)
    r = _cli("run", m, "--out", out)
    assert r.exit_code == 0, r.output
    assert victim.read_text() == "precious"
    assert not [p for p in (out / "sq").iterdir() if ".tmp-" in p.name]
    assert (out / "sq" / "report.md").stat().st_size > 0


# ------------------------------------------------------------------ YAML resources


def _bomb(levels: int) -> str:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    prev = "a"
    for i in range(1, levels):
        cur = chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
        prev = cur
    return "\n".join(lines) + f"\nname: *{prev}\n"


YAML_CASES = {
    "alias bomb 9 levels": (_bomb(9), "aliases expand too much"),
    "alias bomb 8 levels": (_bomb(8), "aliases expand too much"),
    "recursive alias": ("name: &a [*a]\n", "name[0]: a YAML alias refers to the value"),
    "nesting 20000 deep": ("name: " + "[" * 20000 + "]" * 20000 + "\n",
                           "line 1: nesting deeper than 40 levels"),
    "nesting in mappings": ("a:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, 60)),
                            "nesting deeper than 40 levels"),
    "complex key": (GOOD + "? [1, 2]\n: x\n", "(top level): line 8: a key must be a plain name"),
    "mapping key": (GOOD + "? {a: 1}\n: x\n", "a key must be a plain name, not a mapping"),
    "400-digit integer": (GOOD.replace("K_V: [0.02]", "K_V: [" + "9" * 400 + "]"),
                          "an integer of 400 digits is too long"),
    "5000-digit integer": (GOOD.replace("K_V: [0.02]", "K_V: [" + "9" * 5000 + "]"),
                           "an integer of 5000 digits is too long"),
    "huge string": (GOOD.replace("name: t", "name: " + "x" * 20000), "characters is too long"),
    "duplicate nested key": (GOOD.replace("objective: {kind: stabilize,",
                                          "objective: {kind: stabilize, kind: patrol,"),
                             "objective.kind: line 6: key 'kind' appears twice"),
    "merge key": ("g: &g {K_h: [1.0]}\n" + GOOD.replace("gains: {K_h: [1.0], K_V: [0.02]}",
                                                        "gains: {<<: *g, K_V: [0.02]}"),
                  "gains: line 8: YAML merge keys ('<<') are not supported"),
    "1e308 is a number": (GOOD + "dynamics: {input_bound: 1e308}\n",
                          "dynamics.input_bound: 1e+308 is too large"),
    "1e400 is a number": (GOOD + "dynamics: {input_bound: -1e400}\n",
                          "dynamics.input_bound: expected a finite number, got -inf"),
    "python tag": (GOOD + "x: !!python/object/apply:os.system [echo hi]\n", "YAML syntax error"),
    "two documents": (GOOD + "---\n" + GOOD, "YAML syntax error"),
    "binary garbage": ("\x00\x01\x02", "YAML syntax error"),
    "a list, not a mapping": ("- 1\n- 2\n", "the file must be a YAML mapping"),
    "empty file": ("", "the file must be a YAML mapping"),
    "long unknown key": (GOOD + "k" * 1000 + ": 1\n", "unknown key 'kkkkkkkk"),
    "longer key than YAML allows": (GOOD + "k" * 5000 + ": 1\n", "YAML syntax error"),
}


@pytest.mark.parametrize("case", sorted(YAML_CASES))
def test_hostile_yaml_is_one_short_line_quickly(tmp_path, case):
    text, expected = YAML_CASES[case]
    m = tmp_path / "m.yaml"
    m.write_text(text)
    t0 = time.perf_counter()
    r = _cli("run", m, "--out", tmp_path / "out")
    assert time.perf_counter() - t0 < 30
    err = _one_line_error(r)
    assert err.startswith(f"error: {m}: ") and expected in err, err
    assert len(err) < 400, len(err)
    assert not (tmp_path / "out").exists()


def test_file_size_limit(tmp_path):
    from polyplan import config

    m = tmp_path / "m.yaml"
    m.write_text(GOOD + "#" * (config.MAX_FILE_BYTES + 10) + "\n")
    err = _one_line_error(_cli("validate", m))
    assert "bytes; at most" in err, err


@pytest.mark.parametrize("kind", ["directory", "fifo", "/dev/null", "missing"])
def test_map_that_is_not_a_file(tmp_path, kind):
    target = {"directory": tmp_path / "d.yaml", "fifo": tmp_path / "f.yaml",
              "/dev/null": Path("/dev/null"), "missing": tmp_path / "nope.yaml"}[kind]
    if kind == "directory":
        target.mkdir()
    elif kind == "fifo":
        os.mkfifo(target)
    want = {"directory": "is a directory, not a map file", "fifo": "is a pipe (FIFO)",
            "/dev/null": "is a device", "missing": "file not found"}[kind]
    err = _one_line_error(_cli("validate", target))
    assert err == f"error: {target}: {want}" or err.startswith(f"error: {target}: {want}"), err


def test_stdin_as_map_is_refused():
    p = subprocess.run(POLYPLAN + ["validate", "/dev/stdin"], input="name: x\n",
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip() == \
        "error: /dev/stdin: is a pipe (FIFO), not a map file (give a .yaml file)", p.stderr


def test_empty_pipeline_is_refused(tmp_path):
    m = _write(tmp_path / "m.yaml", GOOD)
    pipe = _write(tmp_path / "p.yaml", "stages: []\n")
    err = _one_line_error(_cli("run", m, "--pipeline", pipe, "--out", tmp_path / "out"))
    assert "stages: the list is empty" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------- validate catches it first

PATROL = GOOD.replace("{kind: stabilize, goal: [90, 30]}", "{kind: patrol, around: pillar}")

VALIDATE_CASES = {
    "unstable gains": (GOOD.replace("K_V: [0.02]", "K_V: [-0.02]"),
                       "gains.K_V: the transversal dynamics of K_V = [-0.02] are not stable"),
    "unstable order-2 gains": (GOOD.replace("gains: {K_h: [1.0], K_V: [0.02]}",
                                            "gains: {K_h: [1, -2], K_V: [1, 1], K_vel: [1]}")
                               + "dynamics: {order: 2, velocity_bound: 1}\n",
                               "gains.K_h: the transversal dynamics"),
    "impossible patrol": (PATROL.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]",
                                         "[[40, 0], [60, 30], [40, 40]]"),
                          "objective.around: no simple cycle of cells winds around hole"),
    "unsupported tie-break solver": (GOOD + "synthesis: {tiebreak_solver: osqp}\n",
                                     "synthesis.tiebreak_solver: unsupported solver 'osqp' "
                                     "(polyplan supports: qpoases, highs)"),
    "invalid user cells": (SMALL + "decomposition: {method: cells, cells: [[[0, 0], [30, 0], "
                           "[30, 30]], [[0, 0], [30, 30], [10, 30]]]}\n",
                           "decomposition.cells: the cells leave part of the free space"),
    "non-convex user cell": (SMALL + "decomposition: {method: cells, cells: [[[0, 0], [30, 0], "
                             "[30, 30], [20, 10], [0, 30]], [[0, 30], [20, 10], [30, 30]]]}\n",
                             "decomposition.cells[0]:"),
    "order true": (GOOD + "dynamics: {order: true}\n",
                   "dynamics.order: expected an integer, got True"),
    "order 3": (GOOD + "dynamics: {order: 3}\n", "dynamics.order: must be 1 or 2, got 3"),
    "input bound 1e308": (GOOD + "dynamics: {input_bound: 1e308}\n", "is too large"),
    "negative seed": (GOOD + "simulation: {seed: -1}\n", "simulation.seed: must be 0 or more"),
    "huge random starts": (GOOD + "simulation: {random_starts: 100000000}\n",
                           "simulation.random_starts: must be at most 10,000"),
    "K_h 1e300": (GOOD.replace("K_h: [1.0]", "K_h: [1e300]"), "gains.K_h: 1e+300 is too large"),
    "map shifted by 1e9": (GOOD.replace("[[0, 0], [100, 0], [100, 60], [0, 60]]",
                                        "[[1e9, 1e9], [1.0000001e9, 1e9], [1.0000001e9, "
                                        "1.00000006e9], [1e9, 1.00000006e9]]"),
                           "environment.boundary[1]: 1000000100.0 is too large"),
    "map shifted by 1e8": (SMALL.replace("[[0, 0], [30, 0], [30, 30], [0, 30]]",
                                         "[[1e8, 1e8], [100000100, 1e8], [100000100, 100000060], "
                                         "[1e8, 100000060]]")
                           .replace("simulation: {starts: [[5, 5]], ", "simulation: {")
                           .replace("[25, 25]", "[100000025, 100000025]"),
                           "environment.boundary: the map lies 1e+08 from the origin but is "
                           "only 117 across"),
    "map scaled by 1e9": (GOOD.replace("[[0, 0], [100, 0], [100, 60], [0, 60]]",
                                       "[[0, 0], [1e11, 0], [1e11, 6e10], [0, 6e10]]"),
                          "environment.boundary[1]: 100000000000.0 is too large"),
}


@pytest.mark.parametrize("case", sorted(VALIDATE_CASES))
def test_validate_catches_what_run_would_fail_on(tmp_path, case):
    text, expected = VALIDATE_CASES[case]
    m = _write(tmp_path / "m.yaml", text)
    for cmd in (["validate", m], ["run", m, "--out", tmp_path / "out"]):
        err = _one_line_error(_cli(*cmd))
        assert err.startswith(f"error: {m}: ") and expected in err, err
        assert not (tmp_path / "out").exists()


def test_absurd_gains_are_a_one_line_design_failure(tmp_path):
    m = _write(tmp_path / "m.yaml", GOOD.replace("K_V: [0.02]", "K_V: [1e6]"))
    err = _one_line_error(_cli("run", m, "--until", "synthesize", "--out", tmp_path / "o"), 1)
    assert err.startswith("error: t: ") and ("infeasible" in err or "badly scaled" in err), err


def test_badly_scaled_lp_is_a_one_line_design_failure(tmp_path):
    text = GOOD.replace("[[0, 0], [100, 0], [100, 60], [0, 60]]",
                        "[[0, 0], [1e8, 0], [1e8, 6e7], [0, 6e7]]").replace(
        "[[40, 20], [60, 20], [60, 40], [40, 40]]", "[[4e7, 2e7], [6e7, 2e7], [6e7, 4e7], "
        "[4e7, 4e7]]").replace("goal: [90, 30]", "goal: [9e7, 3e7]")
    m = _write(tmp_path / "m.yaml", text)
    r = _cli("run", m, "--until", "synthesize", "--out", tmp_path / "o")
    err = _one_line_error(r, 1)
    assert err.startswith("error: t: "), err


# --------------------------------------------------------------- the output folder


def test_output_folder_that_cannot_be_written(tmp_path):
    m = _write(tmp_path / "m.yaml", GOOD)
    f = tmp_path / "file"
    f.write_text("x")
    for out in (f, f / "sub"):
        err = _one_line_error(_cli("run", m, "--until", "decompose", "--out", out))
        assert "cannot write the artifacts" in err, err
        assert f"{f} is a file" in err and "must" in err and "folder" in err, err
    # OUT/<map> and OUT/<map>/<stage> taken by files: the message names the file
    for blocking in (tmp_path / "o1" / "t", tmp_path / "o2" / "t" / "decompose"):
        blocking.parent.mkdir(parents=True)
        blocking.write_text("x")
        out = blocking.parent if blocking.name == "t" else blocking.parent.parent
        err = _one_line_error(_cli("run", m, "--until", "decompose", "--out", out))
        assert f"{blocking} is a file, and it must be a folder" in err, err
    assert f.read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_read_only_output_folder(tmp_path):
    m = _write(tmp_path / "m.yaml", GOOD)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        err = _one_line_error(_cli("run", m, "--until", "decompose", "--out", ro))
        assert "Permission denied" in err, err
    finally:
        ro.chmod(0o700)


def test_a_figure_matplotlib_cannot_render_is_skipped_with_a_warning(capsys):
    import matplotlib.pyplot as plt

    from polyplan import plots

    fig, ax = plt.subplots()
    ax.set_title("huge")
    ax.text(1e9, 1e9, "far away", transform=ax.transAxes)  # "image size too large"
    png = plots.to_png(fig)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    err = capsys.readouterr().err.strip()
    assert err.startswith("warning: figure 'huge' skipped: ") and "\n" not in err, err
