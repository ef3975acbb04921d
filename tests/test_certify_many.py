"""The first-order certificate on stacked cells (certify.certify_first_order_many) is the
cell-by-cell certificate (certify.certify_first_order), number for number: every margin,
vertex, tolerance, sensitivity, pole, equilibrium and failure, on random convex cells far
from and near the origin, with random gains (some certified, some not), and on real maps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyplan import certify
from polyplan.cellspec import cell_spec
from polyplan.vocab import EXIT, GOAL

ROOT = Path(__file__).resolve().parent.parent


def _key(c: certify.Certificate) -> tuple:
    """Everything a certificate says, exactly (repr of a float is its value)."""
    return (c.cell, c.mode, repr([(m.family, m.index, m.margin, m.vertex, m.tol, m.sensitivity,
                                   m.velocity_sensitivity, m.detail) for m in c.margins]),
            repr(np.asarray(c.poles).tolist()), repr(c.equilibrium), list(c.failures),
            repr(c.rho), repr(c.delta), c.handoff_failure)


@st.composite
def _cells(draw, c_h: float = 1.0, c_V: float = 0.02, n_max: int = 8):
    """Convex CCW cells of one number of vertices, each with gains, radii and a mode. Half of
    the gains are built to certify (with ``K_h = [c_h]``, ``K_V = [c_V]``): an exit cell
    steered towards a landmark just beyond its exit face, a goal cell towards its goal, at a
    rate between ``c_V`` and ``c_h``; the others are random (rarely certified)."""
    d = draw(st.integers(3, 9))
    designed = draw(st.booleans())
    m = d + (1 if designed else draw(st.sampled_from([0, 0, 1])))
    far = draw(st.sampled_from([0.0, 1e3, 1e6]))
    out = []
    for c in range(draw(st.integers(1, n_max))):
        gaps = np.array(draw(st.lists(st.floats(0.2, 1.0), min_size=d, max_size=d)))
        ang = np.cumsum(gaps / gaps.sum() * 2 * math.pi) + draw(st.floats(0, 6.3))
        rx, ry = draw(st.floats(0.5, 50)), draw(st.floats(0.5, 50))
        cx, cy = (draw(st.floats(-1, 1)) * far + draw(st.floats(-10, 10)) for _ in range(2))
        v = np.column_stack([cx + rx * np.cos(ang), cy + ry * np.sin(ang)])
        mode = draw(st.sampled_from([EXIT, EXIT, GOAL]))
        i = draw(st.integers(0, d - 1))
        p, q = v[i], v[(i + 1) % d]
        beyond = 0.5 * (p + q) + 1e-3 * np.array([q[1] - p[1], p[0] - q[0]])  # outward of face i
        lm = v if m == d else np.vstack([v, beyond if designed else v.mean(axis=0) + 0.5])
        spec = cell_spec(c, v, mode, i if mode == EXIT else None, i if mode == GOAL else None,
                         c + 1 if mode == EXIT else None, landmarks=lm)
        if designed:
            k = np.zeros(m)
            k[-1 if mode == EXIT else i] = c_V + draw(st.floats(0.01, 0.99)) * (c_h - c_V)
            k += draw(st.sampled_from([0.0, 0.0, 1e-4, 1e-2])) * np.array(
                draw(st.lists(st.floats(-1, 1), min_size=m, max_size=m)))
        else:
            k = np.array(draw(st.lists(st.floats(-1, 1), min_size=m, max_size=m)))
            k *= draw(st.sampled_from([1e-3, 0.1, 1.0]))
            if draw(st.integers(0, 9)) == 0:
                k -= k.mean()  # 1^T k about zero: no unique equilibrium
        out.append((spec, k, draw(st.sampled_from([0.0, 0.0, 1e-4, 0.5])),
                    draw(st.sampled_from([0.0, 0.0, 1e-4]))))
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), gains=st.sampled_from([(1.0, 0.02), (0.3, 0.1), (5.0, 0.5)]),
       bound=st.sampled_from([0.5, 2.0, 1e3]), rows=st.sampled_from([4, 0, 8]))
def test_the_stacked_certificate_is_the_cell_by_cell_certificate(data, gains, bound, rows):
    (c_h, c_V) = gains
    K_h, K_V = [c_h], [c_V]
    cells = data.draw(_cells(c_h, c_V))
    ang = np.arange(rows) * 2 * math.pi / max(rows, 1)
    input_A = np.column_stack([np.cos(ang), np.sin(ang)]).reshape(-1, 2)
    input_b = np.full(rows, bound)
    groups: dict[tuple, list] = {}  # exit and goal cells: a barrier face more or less
    for cell in cells:
        groups.setdefault(certify.stackable_first_order(cell[0], cell[1]), []).append(cell)
    assert None not in groups
    for group in groups.values():
        specs, ks, rhos, deltas = (list(x) for x in zip(*group, strict=True))
        with np.errstate(all="ignore"):
            one = [certify.certify_first_order(s, k, K_h, K_V, input_A, input_b, r, dl)
                   for s, k, r, dl in group]
            many = certify.certify_first_order_many(specs, ks, K_h, K_V, input_A, input_b,
                                                    rhos, deltas)
        assert [_key(c) for c in many] == [_key(c) for c in one]


@pytest.mark.parametrize("name", ["office", "fig2", "fig7"])
def test_a_first_order_map_is_certified_alike_stacked_and_cell_by_cell(name):
    """certify_many groups the cells of a real design by shape and puts the certificates
    back in cell order."""
    from design_cache import design

    ctrl = design(str(ROOT / "maps" / f"{name}.yaml")).controllers
    assert ctrl.model in certify.STACKED_CERTIFICATES
    many = certify.certify_many(ctrl, list(ctrl.cells))
    one = [certify.certify_cell(ctrl, c) for c in ctrl.cells]
    assert len({len(c.spec.vertices) for c in ctrl.cells}) > 1 or name != "office"
    assert [_key(c) for c in many] == [_key(c) for c in one]


def test_a_cell_with_another_memory_layout_is_evaluated_cell_by_cell():
    """A Fortran-ordered face matrix could make numpy call BLAS differently: such a cell is
    not stacked, and its certificate is the per-cell one."""
    import dataclasses

    from design_cache import design

    ctrl = design(str(ROOT / "maps" / "fig2.yaml")).controllers
    c0 = ctrl.cells[0]
    spec = dataclasses.replace(c0.spec, A=np.asfortranarray(c0.spec.A))
    k = np.asarray(c0.gains["k"], dtype=float)
    assert certify.stackable_first_order(spec, k) is None
    assert certify.stackable_first_order(c0.spec, k) is not None


@given(st.lists(st.tuples(st.sampled_from(["progress", "clf", "barrier", "input", "velocity"]),
                          st.floats(allow_nan=True) | st.sampled_from([0.0, -0.0, 1.0])),
                max_size=12))
def test_the_worst_margins_in_one_pass_are_worst_of_each_family(ms):
    """Certificate.worsts (the JSON's and the summary's) is Certificate.worst of every family
    present, bit for bit: NaN, ties and signed zeros where min puts them."""
    margins = [certify.Margin(f, None, v, [0.0, 0.0], 1e-9) for f, v in ms]
    c = certify.Certificate(0, EXIT, margins, np.zeros(2), None)
    w = c.worsts()
    assert sorted(w) == sorted({f for f, _ in ms})
    assert all(repr(w[f]) == repr(c.worst(f)) for f in w)


@pytest.mark.parametrize("faces", [(), (1.0, 2.0), (-1, 0), (0, 0, 1), (True, 2), (99,)])
def test_stored_barrier_faces_of_any_kind_give_what_the_per_cell_evaluator_gives(faces):
    """A hand-edited file's barrier faces (none, floats, negative, repeated, out of range):
    the stacked path gives the per-cell certificate, or the same error."""
    import dataclasses

    from design_cache import design

    ctrl = design(str(ROOT / "maps" / "fig2.yaml")).controllers
    cells = [dataclasses.replace(c, spec=dataclasses.replace(c.spec, barrier_faces=faces))
             if i % 2 == 0 else c for i, c in enumerate(ctrl.cells)]

    def outcome(fn):
        try:
            return [_key(c) for c in fn()]
        except Exception as err:  # noqa: BLE001 - the same error either way
            return type(err).__name__

    assert outcome(lambda: certify.certify_many(ctrl, cells)) \
        == outcome(lambda: [certify.certify_cell(ctrl, c) for c in cells])
