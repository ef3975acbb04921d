"""The stored cells' structure check (polyplan/structure.py): the screen of all cells at once
says "consistent" only where the per-cell rule finds nothing, so the check's sentences are the
rule's, cell for cell, on tampered cells of every kind and size near every tolerance."""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyplan.cellspec import cell_specs
from polyplan.structure import ALLCLOSE_RELATIVE, cell_failures, failures, screen
from polyplan.tolerances import STRUCTURE_TOL
from polyplan.vocab import EXIT, GOAL

ROOT = Path(__file__).resolve().parent.parent


@cache
def _specs(name: str) -> tuple:
    from polyplan.api import load_map
    from polyplan.pipeline import compute

    v = compute(load_map(ROOT / "maps" / f"{name}.yaml").config, "plan")
    return tuple(cell_specs(v["decompose"], v["plan"]))


def _rule(specs) -> dict[int, list[str]]:
    """The simple path: the rule applied to every cell."""
    by_id = {s.id: s for s in specs}
    out: dict[int, list[str]] = {}
    for s in specs:
        lines = cell_failures(s, by_id)
        if lines:
            out.setdefault(s.id, []).extend(lines)
    return out


def _outcome(fn, specs):
    try:
        return fn(specs)
    except Exception as err:  # noqa: BLE001 - a crash must be the same crash
        return type(err).__name__


def _agree(specs) -> None:
    assert _outcome(failures, specs) == _outcome(_rule, specs)
    by_id = {s.id: s for s in specs}
    try:
        clear = screen(specs, by_id)
    except Exception:  # noqa: BLE001 - then the rule must crash too (checked above)
        return
    for s, ok in zip(specs, clear, strict=True):
        if ok:
            assert cell_failures(s, by_id) == [], s.id


@pytest.mark.parametrize("name", ["office", "fig2", "fig7"])
def test_the_screen_clears_every_consistent_exit_cell(name):
    specs = _specs(name)
    clear = screen(specs, {s.id: s for s in specs})
    assert clear.tolist() == [s.mode == EXIT for s in specs]
    assert failures(specs) == {} == _rule(specs)


def _moved(specs, offset):
    """The same cells moved by ``offset``: every length and offset grows, and with it the
    relative part of the rule's tolerances."""
    o = np.asarray(offset, dtype=float)
    return tuple(dataclasses.replace(s.translated(-o), landmarks=s.landmarks + o) for s in specs)


#: multiples of a tolerance a stored number is moved by: either side of the screen's half and
#: of the rule's whole tolerance
FACTORS = [0.0, 0.3, 0.49, 0.51, 0.9, 0.999, 1.001, 1.5, 1e3]


def _tamper(draw, s, specs):
    d = len(s.vertices)
    tol = STRUCTURE_TOL * (1.0 + float(np.max(np.abs(s.vertices))))
    kind = draw(st.sampled_from(["A", "b", "n", "v0", "vertex", "exit_face", "next_cell",
                                 "barrier_faces", "mode", "nan", "inf", "reverse", "shape",
                                 "goal_vertex", "collinear"]))
    f = draw(st.sampled_from(FACTORS)) * draw(st.sampled_from([1.0, -1.0]))
    i, j = draw(st.integers(0, d - 1)), draw(st.integers(0, 1))
    if kind in ("A", "b", "n") and getattr(s, kind).size == 0:
        return s
    if kind == "A":
        A = s.A.copy()
        i %= len(A)
        A[i, j] += f * (STRUCTURE_TOL + ALLCLOSE_RELATIVE * abs(A[i, j]))
        return dataclasses.replace(s, A=A)
    if kind == "b":
        b = s.b.copy()
        i %= len(b)
        b[i] += f * (tol + ALLCLOSE_RELATIVE * abs(b[i]))
        return dataclasses.replace(s, b=b)
    if kind == "n":
        n = s.n.copy()
        j %= len(n)
        n[j] += f * (STRUCTURE_TOL + ALLCLOSE_RELATIVE * abs(n[j]))
        return dataclasses.replace(s, n=n)
    if kind == "v0":
        big = draw(st.booleans())  # by the tolerance, or by the rtol part the rule does not use
        return dataclasses.replace(s, v0=s.v0 + f * (tol + (ALLCLOSE_RELATIVE * abs(s.v0)
                                                             if big else 0.0)))
    if kind == "vertex":
        v = s.vertices.copy()
        v[i, j] += f * tol * draw(st.sampled_from([1.0, 1e3, 1e6]))
        return dataclasses.replace(s, vertices=v)
    if kind == "exit_face":
        return dataclasses.replace(s, exit_face=draw(st.sampled_from([None, -1, d, 0, d - 1, i])))
    if kind == "next_cell":
        ids = [c.id for c in specs]
        return dataclasses.replace(s, next_cell=draw(st.sampled_from(
            [s.id, None, max(ids) + 1, *draw(st.lists(st.sampled_from(ids), max_size=2))])))
    if kind == "barrier_faces":
        bf = list(s.barrier_faces)
        return dataclasses.replace(s, barrier_faces=tuple(draw(st.permutations(bf)))[
            :len(bf) - draw(st.integers(0, 1))])
    if kind == "mode":
        return dataclasses.replace(s, mode=GOAL if s.mode == EXIT else EXIT,
                                   exit_face=i, goal_vertex=i)
    if kind == "goal_vertex":
        return dataclasses.replace(s, goal_vertex=draw(st.sampled_from([None, -1, d, i])))
    if kind in ("nan", "inf"):
        field = draw(st.sampled_from(["A", "b", "n", "vertices"]))
        arr = getattr(s, field).copy()
        if arr.size == 0:
            return s
        arr.flat[draw(st.integers(0, arr.size - 1))] = np.nan if kind == "nan" else -np.inf
        return dataclasses.replace(s, **{field: arr})
    if kind == "collinear":
        return _with_midpoint(s, i)
    if kind == "reverse":
        return dataclasses.replace(s, vertices=s.vertices[::-1].copy())
    field = draw(st.sampled_from(["A", "b", "n"]))  # shape
    if getattr(s, field).size == 0:
        return s
    return dataclasses.replace(s, **{field: getattr(s, field)[:-1].copy()})


def _with_midpoint(s, k: int):
    """``s`` with the midpoint of its face ``k`` (not the exit face) as one more vertex, and
    everything else recomputed: consistent but for a turn of zero (exactly, on an
    axis-aligned face) or of a rounding error's sign."""
    from polyplan.cellspec import cell_spec

    if s.mode == EXIT and k == s.exit_face or not isinstance(s.exit_face, (int, type(None))):
        return s
    v = s.vertices
    d = len(v)
    mid = 0.5 * (v[k] + v[(k + 1) % d])
    shift = lambda x: None if x is None else x + (1 if x > k else 0)  # noqa: E731
    try:  # (a cell tampered with before may have no valid goal vertex)
        return dataclasses.replace(
            cell_spec(s.id, np.insert(v, k + 1, mid, axis=0), s.mode, shift(s.exit_face),
                      shift(s.goal_vertex), s.next_cell), landmarks=s.landmarks)
    except (IndexError, TypeError):
        return s


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_the_screen_and_the_rule_agree_on_tampered_cells(data):
    draw = data.draw
    specs = list(_specs(draw(st.sampled_from(["office", "fig2"]))))
    if draw(st.booleans()):
        specs = list(_moved(specs, draw(st.sampled_from([(1e3, -2e3), (3e6, 1e6), (-1e9, 0)]))))
    for _ in range(draw(st.integers(1, 4))):
        k = draw(st.integers(0, len(specs) - 1))
        specs[k] = _tamper(draw, specs[k], specs)
    if draw(st.booleans()):  # a duplicated id
        a, b = draw(st.integers(0, len(specs) - 1)), draw(st.integers(0, len(specs) - 1))
        specs[a] = dataclasses.replace(specs[a], id=specs[b].id)
    _agree(specs)


def test_a_stored_v0_off_by_more_than_its_tolerance_is_refused_far_from_the_origin():
    """The rule compares v0 with its absolute tolerance only (no relative part): the screen
    must not let the relative part that the faces' comparisons have clear it."""
    specs = list(_moved(_specs("office"), (5e3, 5e3)))
    k = next(i for i, s in enumerate(specs) if s.mode == EXIT)
    tol = STRUCTURE_TOL * (1.0 + float(np.max(np.abs(specs[k].vertices))))
    specs[k] = dataclasses.replace(specs[k], v0=specs[k].v0 + 10 * tol)
    out = failures(specs)
    assert "Lyapunov direction" in out[specs[k].id][0]
    _agree(specs)


@pytest.mark.parametrize("name", ["office", "fig2"])
def test_a_face_offset_moved_beyond_the_absolute_tolerance_is_found(name):
    # the rule's comparisons were numpy's default rtol=1e-5 on top of its absolute, scaled
    # tolerance: a face offset b moved by 1e-5 |b| passed, and the certificate evaluates the
    # barrier rows with the stored b (found by the check's speed-up work)
    specs = list(_specs(name))
    i = next(k for k, s in enumerate(specs) if s.mode == EXIT and np.abs(s.b).max() > 1.0)
    s = specs[i]
    scale = 1.0 + float(np.max(np.abs(s.vertices)))
    j = int(np.argmax(np.abs(s.b)))
    for shift, found in [(0.5 * STRUCTURE_TOL * scale, False), (3 * STRUCTURE_TOL * scale, True),
                         (0.5e-5 * abs(s.b[j]), True)]:
        b = s.b.copy()
        b[j] += shift
        specs[i] = dataclasses.replace(s, b=b)
        got = failures(specs)
        assert (s.id in got) == found, (shift, got.get(s.id))
        _agree(tuple(specs))


def test_a_nan_v0_is_inconsistent():
    specs = list(_specs("fig2"))
    i = next(k for k, s in enumerate(specs) if s.mode == EXIT)
    specs[i] = dataclasses.replace(specs[i], v0=float("nan"))
    assert any("Lyapunov direction" in f for f in failures(specs)[specs[i].id])
    _agree(tuple(specs))


def test_far_from_the_origin_the_faces_are_compared_with_the_cell_scaled_tolerance_only():
    """numpy's default ``rtol=1e-5`` (on top of ``STRUCTURE_TOL (1 + |vertices|)``) let a
    stored barrier offset move some 10 units outward on the office moved 1e6 from the origin
    (a map 120 across with walls 1 thick: enough to certify a field that leaves its cell
    through a wall), and matched an exit face with the wrong face of the next cell (6 units
    away), so that the honest design failed ('exits back through the same face')."""
    specs = list(_moved(_specs("office"), (1e6, 1e6)))
    assert failures(specs) == {} == _rule(specs)  # the honest cells
    k = next(i for i, s in enumerate(specs) if s.mode == EXIT)
    s = specs[k]
    i = s.barrier_faces[0]
    b = s.b.copy()
    b[i] += 0.5e-5 * abs(b[i])  # ~5 units; the tolerance is ~1e-3
    tampered = list(specs)
    tampered[k] = dataclasses.replace(s, b=b)
    assert failures(tampered)[s.id] == ["the stored cell is inconsistent: its faces A, b are "
                                        "not those of its vertices"]
    _agree(tampered)
    # the next cell moved by a unit (its own faces consistent): the exit face is not its face
    from polyplan.cellspec import cell_spec

    j = next(i for i, c in enumerate(specs) if c.id == s.next_cell)
    c = specs[j]
    tampered = list(specs)
    tampered[j] = dataclasses.replace(
        cell_spec(c.id, c.vertices + 1.0, c.mode, c.exit_face, c.goal_vertex, c.next_cell),
        landmarks=c.landmarks)
    assert f"its exit face is not a face of the next cell {c.id}" in failures(tampered)[s.id][0]
    _agree(tampered)
