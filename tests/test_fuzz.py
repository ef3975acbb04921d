"""Fuzzing map files through the CLI (issue 12): mutated keys, types, values and YAML
structure. Every outcome is exit 0, 1 or 2 with no traceback, a one-line error, and no
file anywhere but under --out."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import yaml
from click.testing import CliRunner
from hypothesis import event, given, settings
from hypothesis import strategies as st

from polyplan.cli import main

BASE = {
    "name": "fz",
    "environment": {"boundary": [[0, 0], [30, 0], [30, 30], [0, 30]],
                    "holes": [{"name": "p", "vertices": [[12, 12], [18, 12], [18, 18], [12, 18]]}]},
    "objective": {"kind": "stabilize", "goal": [25, 25]},
    "dynamics": {"order": 1, "input_bound": 1.0},
    "gains": {"K_h": [1.0], "K_V": [0.02]},
    "decomposition": {"method": "auto"},
    "synthesis": {"solver": "highs", "tiebreak_solver": "qpoases", "formulation": "dual"},
    "simulation": {"starts": [[5, 5]], "random_starts": 1, "seed": 0, "samples": 50},
    "deformations": [{"name": "w", "stretch": [1.1, 1.0]}],
}

KEYS = ["name", "environment", "boundary", "holes", "vertices", "objective", "kind", "goal",
        "around", "waypoints", "direction", "dynamics", "order", "input_bound",
        "velocity_bound", "gains", "K_h", "K_V", "K_vel", "decomposition", "method", "cells",
        "synthesis", "solver", "tiebreak_solver", "simulation", "seed", "starts", "laps",
        "deformations", "move", "from", "to", "stretch", "jitter", "<<", "", "x" * 200,
        "../x", "p"]

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**40, 10**40), st.sampled_from(
        [0, 1, 2, -1, 1e308, -1e-308, float("inf"), float("nan"), 1e9, 1e10, 0.5]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.sampled_from(["../..", "/etc/passwd", "a\nb", "highs", "clp", "pwn", "patrol", "cells",
                     "stabilize", "ccw", "p", "..", "x" * 300]))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(KEYS), inner, max_size=3)),
    max_leaves=8)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _get(node, path):
    for p in path:
        node = node[p]
    return node


@st.composite
def mutated_maps(draw) -> str:
    import copy

    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 2))):
        paths = list(_paths(data))
        path = draw(st.sampled_from(paths[1:] or [()]))
        parent = _get(data, path[:-1]) if path else None
        op = draw(st.sampled_from(["perturb", "perturb", "replace", "delete", "add", "rename"]))
        if parent is None:
            break
        key = path[-1]
        old = parent[key]
        if op == "perturb":  # a plausible change of the same type
            if isinstance(old, bool) or old is None:
                parent[key] = draw(values)
            elif isinstance(old, int | float):
                parent[key] = draw(st.sampled_from([0, -old, old * 10, old / 10, old + 1,
                                                    old * 1e6, 3]))
            elif isinstance(old, list) and old:
                i = draw(st.integers(0, len(old) - 1))
                if draw(st.booleans()):
                    del old[i]
                else:
                    old.insert(i, copy.deepcopy(old[i]))
            elif isinstance(old, str):
                parent[key] = draw(st.sampled_from([old + "x", old.upper(), "", old * 2]))
            else:
                parent[key] = draw(values)
        elif op == "replace":
            parent[key] = draw(values)
        elif op == "delete":
            del parent[key]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(KEYS))] = draw(values)
        elif op == "add":
            parent.append(draw(values))
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(st.sampled_from(KEYS))] = parent.pop(key)
    text = yaml.safe_dump(data, default_flow_style=draw(st.booleans()), allow_unicode=True)
    # text-level damage: YAML structure, not only values
    edit = draw(st.sampled_from(["none"] * 6 + ["cut", "dup", "alias", "indent", "tag",
                                              "complex", "junk"]))
    lines = text.splitlines()
    at = draw(st.integers(0, max(0, len(lines) - 1)))
    if edit == "cut":
        text = text[: draw(st.integers(0, len(text)))]
    elif edit == "dup" and lines:
        lines.insert(at, lines[at])
        text = "\n".join(lines) + "\n"
    elif edit == "alias":
        text = "anchor: &A [1, 2, [3, 4]]\n" + text.replace("[1.0]", "*A", 1)
    elif edit == "indent" and lines:
        lines[at] = "   " + lines[at]
        text = "\n".join(lines) + "\n"
    elif edit == "tag":
        text = text.replace("1.0", "!!str 1.0", 1).replace("30", "!!binary AAAA", 1)
    elif edit == "complex":
        text += "? [1, 2]\n: 3\n"
    elif edit == "junk":
        lines.insert(at, draw(st.sampled_from(["{", "]", "- -", ": :", "\t", "&a *a", "%YAML 9",
                                               "<<: *nope", "---"])))
        text = "\n".join(lines) + "\n"
    return text


@settings(max_examples=int(os.environ.get("POLYPLAN_FUZZ_EXAMPLES", "80")))
@given(mutated_maps())
def test_fuzzed_map_files_never_crash_or_escape(text):
    with tempfile.TemporaryDirectory() as d:
        work = Path(d) / "work"
        work.mkdir()
        m = work / "m.yaml"
        m.write_text(text)
        cwd = os.getcwd()
        os.chdir(work)
        codes = []
        try:
            for args in (["validate", "m.yaml"], ["run", "m.yaml", "--until", "plan",
                                                  "--out", "out"]):
                r = CliRunner().invoke(main, args)
                assert r.exception is None or isinstance(r.exception, SystemExit), \
                    (args, text, repr(r.exception))
                assert r.exit_code in (0, 1, 2), (args, r.exit_code, r.output)
                event(f"{args[0]}: exit {r.exit_code}")
                codes.append(r.exit_code)
                assert "Traceback" not in r.output
                if r.exit_code:
                    err = r.stderr.strip()
                    assert err.startswith("error: ") and "\n" not in err, err
                    assert len(err) < 600, err
        finally:
            os.chdir(cwd)
        assert codes[0] == codes[1], ("validate and run --until plan disagree", codes, text)
        assert sorted(p.name for p in work.iterdir()) in (["m.yaml"], ["m.yaml", "out"])
        assert sorted(p.name for p in Path(d).iterdir()) == ["work"]
        if (work / "out").exists():
            assert all(p.name != ".." for p in (work / "out").iterdir())
