"""Hostile inputs (issue 12): plugin names, names that become paths, YAML bombs, temp-file
symlinks. Every outcome is one line on stderr and exit 2 (or 1), never a traceback, and
nothing is written outside --out."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from click.testing import CliRunner

from polyplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
POLYPLAN = [sys.executable, "-m", "polyplan.cli"]

GOOD = """\
name: t
environment:
  boundary: [[0, 0], [100, 0], [100, 60], [0, 60]]
  holes:
    - {name: pillar, vertices: [[40, 20], [60, 20], [60, 40], [40, 40]]}
objective: {kind: stabilize, goal: [90, 30]}
gains: {K_h: [1.0], K_V: [0.02]}
"""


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
