"""batch.py builds the LP data of many first-order exit cells at once: bit for bit what the
one-cell builders give (rows, radius rows, with_errors, dual LP, vertex form), and the
margin design solving a block's cells together gives the cell-by-cell design's controllers
to the last digit (the same solver calls in the same order), infeasible cells included."""

import sys
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from synth_helpers import spec

from polyplan.frame import Frame
from polyplan.models import SINGLE_INTEGRATOR
from polyplan.models.single_integrator import first_order, with_errors
from polyplan.synthesis import BoxSet, batch
from polyplan.synthesis.margins import _rows
from polyplan.synthesis.robust import dual_program, vertex_program

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from synthesize import pillar_hall  # noqa: E402 - the benchmarks' halls
from synthesize import spec as hall_spec  # noqa: E402

W = {"beta": 1.0, "S_l": 0.5, "S_b": 2.0}
BOX = BoxSet.box(1.0)


def _same(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, what
    assert np.array_equal(a, b, equal_nan=True), what
    # bit for bit: equal floats can still differ in sign of zero
    if a.dtype.kind == "f":
        assert np.array_equal(np.signbit(a), np.signbit(b)), what


def _lp_same(x, y, what):
    for f in ("A", "lba", "uba", "lbx", "ubx", "cost", "pattern"):
        _same(getattr(x, f), getattr(y, f), f"{what}.{f}")
    assert x.n_theta == y.n_theta


@st.composite
def polygon(draw, nv: int) -> np.ndarray:
    """A convex polygon of ``nv`` vertices (on a stretched circle, CCW), anywhere."""
    gaps = np.array(draw(st.lists(st.floats(0.4, 1.0), min_size=nv, max_size=nv)))
    angles = draw(st.floats(0, 2 * np.pi)) + 2 * np.pi * np.cumsum(gaps) / gaps.sum()
    sx, sy = draw(st.floats(1.0, 30.0)), draw(st.floats(1.0, 30.0))
    centre = np.array([draw(st.sampled_from([0.0, 100.0, -3e4])), draw(st.floats(-50, 50))])
    return centre + np.column_stack([sx * np.cos(angles), sy * np.sin(angles)])


@st.composite
def same_structure_cells(draw):
    """2 to 5 random exit cells with the same number of vertices, each with its own exit
    face, and their local offsets."""
    nv = draw(st.integers(3, 6))
    cells = [spec(draw(polygon(nv)), "exit", draw(st.integers(0, nv - 1)))
             for _ in range(draw(st.integers(2, 5)))]
    speed = draw(st.sampled_from([None, 1.0, 0.01, 30.0]))  # the frames' time units
    frames = [Frame.of(c.vertices, speed=speed) for c in cells]
    return [c.in_frame(f) for c, f in zip(cells, frames, strict=True)], frames


@settings(max_examples=40)
@given(same_structure_cells(), st.floats(0.1, 3.0), st.floats(0.005, 0.2),
       st.floats(0.0, 0.3), st.floats(0.0, 0.2))
def test_batched_lp_data_is_the_one_cell_builders_bit_for_bit(cells_offsets, K_h, K_V, rho,
                                                              delta):
    cells, offsets = cells_offsets
    nom = batch.nominal(cells, offsets, [K_h], [K_V], BOX, W)
    progress = [rho + 0.1 * (j + 1) for j in range(len(cells))]  # room: a norm term
    which = np.arange(len(cells))
    rob = batch.robust(nom, which, np.full(len(cells), rho), np.full(len(cells), delta),
                       np.array(progress))
    for j, (cell, off) in enumerate(zip(cells, offsets, strict=True)):
        # as Setup.nominal builds it: the gains and the input box in the cell's frame
        fg = SINGLE_INTEGRATOR.frame_gains({"K_h": [K_h], "K_V": [K_V]}, off)
        inp, _ = SINGLE_INTEGRATOR.boxes_in_frame(BOX, None, off)
        one = first_order(cell, off, fg["K_h"], fg["K_V"], inp, W)
        many = nom.problem(j)
        (a,), (b,) = one.sets, many.sets
        for f in ("C", "c0", "D", "d0", "C_mask", "D_mask"):
            _same(getattr(b, f), getattr(a, f), f"cell {j} {f}")
        for f in ("G", "h", "vertices"):
            _same(getattr(b.Q, f), getattr(a.Q, f), f"cell {j} Q.{f}")
        assert (b.family, b.index) == (a.family, a.index)
        for f in ("lb", "ub", "cost", "u_dirs"):
            _same(getattr(many, f), getattr(one, f), f"cell {j} {f}")
        assert many.frame is one.frame and many.gains == one.gains
        assert many.layout.blocks == one.layout.blocks
        for x, y, f in zip(nom.rows(j), _rows(one), ("G", "g0", "w1"), strict=True):
            _same(x, y, f"cell {j} rows {f}")
        robust_one = with_errors(one, rho, delta, progress[j])
        robust_many = rob.problem(j)
        assert (robust_many.rho, robust_many.delta) == (robust_one.rho, robust_one.delta)
        (ra,), (rb,) = robust_one.sets, robust_many.sets
        for f in ("cols", "scale", "const"):
            _same(getattr(rb.norm, f), getattr(ra.norm, f), f"cell {j} norm.{f}")
        args = (robust_one.sets, robust_one.lb, robust_one.ub, robust_one.cost)
        _lp_same(rob.dual_program(j), dual_program(*args), f"cell {j} dual")
        _lp_same(rob.vertex_program(j), vertex_program(*args), f"cell {j} vertex")


def _design(k, monkeypatch=None, batched=True):
    from polyplan.geometry import decompose
    from polyplan.planning import plan_stabilize
    from polyplan.synthesis.design import design
    from polyplan.synthesis.designs.margin import MarginDesign

    env, goal = pillar_hall(k, seed=3)
    dec = decompose(env, "auto", goal)
    plan = plan_stabilize(dec)
    if not batched:
        monkeypatch.setattr(MarginDesign, "solve_block", lambda self, *a: {})
    return design("hall", dec, plan, hall_spec(1))


def test_the_margin_design_solving_blocks_together_gives_the_cell_by_cell_gains(monkeypatch):
    """A 250-cell hall (several blocks, several structures, goal cells, and infeasible cells
    that go through the elastic relaxation): every stored number the same."""
    many = _design(10)
    one = _design(10, monkeypatch, batched=False)
    assert len(many.cells) == len(one.cells) > 3 * 64
    assert any(c.status != "optimal" for c in one.cells)  # the one-cell fallback is exercised
    assert sum(c.spec.mode == "goal" for c in one.cells) >= 1
    for a, b in zip(many.cells, one.cells, strict=True):
        assert a.spec.id == b.spec.id and a.status == b.status
        _same(a.gains["k"], b.gains["k"], f"cell {a.spec.id} gains")
        assert (a.slacks, a.objective, a.lp_objective) == (b.slacks, b.objective, b.lp_objective)
        assert (a.rho_max, a.rho_design, a.delta_max, a.delta_design) == \
            (b.rho_max, b.rho_design, b.delta_max, b.delta_design)
        assert a.violations == b.violations


def test_a_failing_cell_is_the_one_a_cell_by_cell_design_names(monkeypatch):
    """A radius LP that fails (simulated) in two cells of one block, the earlier of another
    structure than the block's first exit cell: the error names the earlier cell, as the
    cell-by-cell design does (the block's cells of one structure are solved first)."""
    import pytest

    from polyplan.cellspec import cell_specs
    from polyplan.errors import DesignError
    from polyplan.geometry import decompose
    from polyplan.planning import plan_stabilize
    from polyplan.synthesis import margins
    from polyplan.synthesis.design import design

    env, goal = pillar_hall(4, seed=3)
    dec = decompose(env, "auto", goal)
    plan = plan_stabilize(dec)
    exits = [s for s in cell_specs(dec, plan) if s.mode == "exit"][:64]
    first = len(exits[0].vertices)
    a = next(s.id for s in exits if len(s.vertices) != first)
    b = next(s.id for s in exits if len(s.vertices) == first and s.id > a)
    original = margins.Radii.rho_max

    def rho_max(self, delta):
        if self.prob.cell.id in (a, b):
            raise DesignError("simulated", where=f"cell {self.prob.cell.id}")
        return original(self, delta)

    monkeypatch.setattr(margins.Radii, "rho_max", rho_max)
    with pytest.raises(DesignError, match=rf"^cell {a}: simulated"):
        design("hall", dec, plan, hall_spec(1))
