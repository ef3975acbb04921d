"""The certified state sets of the handoff design (FORMULATION 5b), before any gain.

A second-order cell is safe only for states that start in its set
``E = {x in C, v in W, h_w >= 0, psi_w >= 0 for its walls w}`` (``psi = hdot + p1 h``), and
a design is sound only if every state that leaves a cell through its exit face lies in
the next cell's ``E`` (the handoff). Near a corner of the exit face the next cell's walls
are not implied by this cell's: the robot could reach the face too fast towards the next
cell's wall at that corner.

The handoff design makes the handoff hold by construction. Where a wall ``w = (a, b)`` of
the next cell (its own face or one carried into it) is not implied on this cell's leaving
states, this cell gets the **carried wall**

    h'(x) = h_w(x) + mu |a| V(x),      V = the distance to this cell's exit face,

with both rows ``h' >= 0`` and ``psi' = hdot' + p1 h' >= 0``. On the exit face ``V = 0`` and
``Vdot <= 0`` (leaving), so ``h' = h_w`` and ``psi' = psi_w + mu |a| Vdot <= psi_w``: both rows
of ``w`` hold for every leaving state. Away from the face the carried wall relaxes by
``mu |a| V``; with ``mu = 1`` its line is the bisector of the next cell's angle at the corner.
For a wall through a corner of the exit face its half-plane then contains this cell (it is
carried only when the two cells' angles there sum to less than pi), so it only costs speed
near the corner: the physical requirement. A wall carried from farther away may also cut
off positions of the cell near a corner; they are then outside the certified set
(docs/formulation.md, 5b). It is stored with a unit normal (the same half-plane). The
carried wall is an ordinary (virtual) wall, kept by the same ECBF row as the cell's own
faces. It may in turn not be implied on the leaving states of
the cell before (around a fan of cells at one reflex vertex), and is carried on until it
is; everything here is geometry, so the sets are computed once, before any LP, from the
goal (or the patrol cycle) backwards, and a cycle is iterated to its fixed point.

Whether a row is implied is an LP over the leaving states (HiGHS through the synthesis's
cached CasADi solvers; the certificate's own check, ``handoff.py``, uses SciPy's). The vertices of
a set (for the vertex form of the robust LP) are enumerated by brute force over 4-row
combinations; the certificate enumerates them its own way.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..cellspec import CellSpec
from ..entry_set import EntrySet
from ..errors import DesignError
from ..frame import Frame, snap
from ..poles import psi_roots
from ..tolerances import ENTRY_TOL, GEOM_TOL, INPUT_ROUNDOFF
from ..vocab import EXIT

#: The relaxation of a carried wall per unit distance to the exit face (relative to the
#: wall's normal): 1 puts the carried wall on the bisector of the next cell's corner.
MU = 1.0


@dataclass(frozen=True)
class Wall:
    """``h(x) = b - a . x >= 0``, kept with ``psi = -a . v + p1 h >= 0``; ``source`` is the
    (cell, face) it was first written for."""

    a: np.ndarray
    b: float
    source: tuple[int, int]
    carried: bool


def _rows(spec: CellSpec, walls: list[Wall], vel_A, vel_b, p1: float):
    """``G s <= h`` of the set, with each row's kind, its wall (or None) and source."""
    G, h, kind, src = [], [], [], []
    for i, (a, b) in enumerate(zip(spec.A, spec.b, strict=True)):
        G.append([a[0], a[1], 0.0, 0.0])
        h.append(b)
        kind.append("exit" if spec.mode == EXIT and i == spec.exit_face else "face")
        src.append((spec.id, i))
    for a, b in zip(vel_A, vel_b, strict=True):
        G.append([0.0, 0.0, a[0], a[1]])
        h.append(b)
        kind.append("velocity")
        src.append(None)
    for w in walls:
        if w.carried:
            G.append([w.a[0], w.a[1], 0.0, 0.0])
            h.append(w.b)
            kind.append("wall")
            src.append(w.source)
        G.append([p1 * w.a[0], p1 * w.a[1], w.a[0], w.a[1]])  # -psi <= 0
        h.append(p1 * w.b)
        kind.append("psi")
        src.append(w.source)
    return np.array(G, dtype=float), np.array(h, dtype=float), kind, src


def entry_set(spec: CellSpec, walls: list[Wall], vel_A, vel_b, K_h, K_vel) -> EntrySet:
    """The cell's set with the rate of every row: faces and walls ``p1`` (their ``psi`` row
    is in the set), ``psi`` rows ``p2`` (the ECBF), velocity rows ``K_vel``, exit none."""
    p1, p2 = psi_roots(K_h)
    (c_w,) = K_vel
    G, h, kind, src = _rows(spec, walls, vel_A, vel_b, p1)
    rate = {"face": p1, "wall": p1, "psi": p2, "velocity": float(c_w), "exit": np.nan}
    return EntrySet(G, h, np.array([rate[k] for k in kind]), tuple(kind), tuple(src))


def entry_sets(specs: list[CellSpec], walls: dict[int, list[Wall]], vel_A, vel_b, K_h,
               K_vel) -> dict[int, EntrySet]:
    """:func:`entry_set` of every cell, keyed by cell id."""
    return {s.id: entry_set(s, walls[s.id], vel_A, vel_b, K_h, K_vel) for s in specs}


def _leaving_max(spec: CellSpec, G, h, rows: np.ndarray, cache=None) -> np.ndarray:
    """``max G_r . s`` over the leaving states ``{s in E : n . x + v0 = 0, n . v <= 0}`` for
    every row of ``rows`` (-inf when nothing leaves): one small LP per row, through the
    synthesis's cached CasADi HiGHS solvers (``cache``, a ``ConicCache``)."""
    from .robust import LinearProgram
    from .solve import LOOSE, ConicCache

    cache = cache or ConicCache()
    n = spec.n
    A = np.vstack([G, [[0.0, 0.0, n[0], n[1]]], [[n[0], n[1], 0.0, 0.0]]])
    uba = np.concatenate([h, [0.0, -spec.v0]])
    lba = np.concatenate([np.full(len(h) + 1, -np.inf), [-spec.v0]])
    free = np.full(4, np.inf)
    pattern = np.ones(A.shape, dtype=bool)  # dense: the cells of one size share a solver
    out = np.empty(len(rows))
    for k, r in enumerate(rows):
        lp = LinearProgram(A, lba, uba, -free, free, -np.asarray(r, float), 4, pattern)
        res = cache.solve("highs", lp)
        if not res.ok and "nfeasible" not in res.status:
            # HiGHS stopped without a verdict (it does on some tiny, well-scaled LPs, e.g. a
            # cell with an almost straight angle): once more with its own tolerances
            res = cache.solve("highs" + LOOSE, lp)
        if not res.ok:
            if "nfeasible" in res.status and k == 0:  # nothing leaves (the set, not the row)
                out[:] = -np.inf
                return out
            if "nfeasible" in res.status:  # the solver contradicts itself: carry the wall
                out[k] = np.inf  # (a wall too many is sound, one too few is not)
                continue
            raise DesignError(_unsolved(spec, A, r, res.status), where="synthesis")
        out[k] = -res.cost
    return out


def _unsolved(spec: CellSpec, A: np.ndarray, row, status: str) -> str:
    """The line for an LP over the leaving states that HiGHS ended without a verdict (neither
    optimal nor infeasible: it stopped, e.g. "Dual simplex ratio test failed due to
    excessive dual values"). CasADi then reports the status of the solver object's previous
    call, so an "Optimal" here is stale and is not repeated."""
    big = float(np.max(np.abs(row)))
    rows = float(np.max(np.abs(A)))
    said = "" if status in ("Optimal", "SUCCESS") else f"; HiGHS status {status}"
    head = (f"cell {spec.id}: HiGHS stopped without a solution of the LP over the states "
            f"leaving the cell (a wall of the next cell with coefficients up to {big:.3g}, "
            f"the cell's rows up to {rows:.3g}{said})")
    if big > 1e3 * rows:  # a wall's normal grows by up to 2x each time it is carried on
        return (f"{head}: walls carried on through a long chain of small cells grow; use "
                f"fewer cells (raise decomposition.min_cell_size or lower "
                f"decomposition.max_rounds) or lower gains.K_V so that larger cells certify")
    return f"{head}: the LP is too badly scaled for HiGHS; please report the map"


def _scale(spec: CellSpec, vmax: float, p1: float) -> float:
    """The magnitude of a leaving state's row values (a unit row): ``1 +`` speed ``+ p1 *``
    diameter, in the cell's frame (where the diameter is about 1)."""
    diam = float(np.max(np.ptp(spec.vertices, axis=0)))
    return 1.0 + vmax + p1 * diam


def carry_walls(specs: list[CellSpec], order: list[int], vel_A, vel_b, K_h,
                max_passes: int | None = None, skip: set[int] | None = None
                ) -> tuple[dict[int, list[Wall]], bool]:
    """Every cell's walls: its barrier faces, plus the walls carried into it so that the
    handoff holds. ``order`` lists the cells from the goal (or cycle) outwards; the passes
    repeat until nothing changes (a patrol cycle needs more than one). Returns the walls
    and whether the fixed point was reached. ``skip``: cells that carry nothing and pass
    nothing on (a deformation made them invalid)."""
    skip = skip or set()
    p1, _ = psi_roots(K_h)
    vmax = float(np.max(np.abs(vel_b)))
    by_id = {s.id: s for s in specs}
    walls = {s.id: [Wall(s.A[i].copy(), float(s.b[i]), (s.id, i), False)
                    for i in s.barrier_faces] for s in specs}
    passes = max_passes or 2 * len(specs) + 2
    # walls are only ever added, and a cell's own carried walls only shrink its leaving
    # states: its decisions change only when its next cell's walls did (``seen``: how many
    # the next cell had when this cell was last decided)
    seen: dict[int, int] = {}
    from .solve import ConicCache

    cache = ConicCache()
    with cache.quiet():  # HiGHS may print to fd 1 whatever its options say
        for _ in range(passes):
            changed = False
            for cid in order:
                s = by_id[cid]
                if s.mode != EXIT or s.next_cell is None or cid in skip or s.next_cell in skip:
                    continue
                nxt = walls[s.next_cell]
                if seen.get(cid) == len(nxt):
                    continue
                seen[cid] = len(nxt)
                G, h, _, _ = _rows(s, walls[cid], vel_A, vel_b, p1)
                cand = []
                for w in nxt:
                    cand.append([w.a[0], w.a[1], 0.0, 0.0])
                    cand.append([p1 * w.a[0], p1 * w.a[1], w.a[0], w.a[1]])
                if not cand:
                    continue
                rhs = np.array([[w.b, p1 * w.b] for w in nxt]).ravel()
                cand = np.array(cand)
                # in the cell's nondimensional frame (polyplan.frame): the LPs and the
                # tolerance see the same numbers whatever the map's units and position
                frame = Frame.of(s.vertices, speed=vmax)
                fs = s.in_frame(frame, rounded=True)
                Gf, hf = (snap(a) for a in frame.rows(G, h))  # the frame's grid
                cf, rf = (snap(a) for a in frame.rows(cand, rhs))
                top = _leaving_max(fs, Gf, hf, cf, cache)
                # carry on any violation above round-off: a wall too many is always sound, a
                # wall too few leaves the handoff to the certificate's tolerance
                tol = ENTRY_TOL * _scale(fs, frame.size(vmax, 1), frame.rate(p1))
                # ... and above the round-off the map's own coordinates carry (1e-16 of their
                # distance from the origin, in the frame's lengths): a wall violated by less is
                # violated by no more than the map is known to, and whether it is carried must
                # not depend on where the map was placed
                tol += INPUT_ROUNDOFF * float(np.abs(s.vertices).max()) * frame.inverse
                norms = np.linalg.norm(cf, axis=1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    # a zero row (a wall whose normal vanished on the grid) says 0 <= rf
                    excess = np.where(norms > 0, (top - rf) / norms,
                                      np.where(rf >= 0, -np.inf, np.inf))
                bad = excess.reshape(-1, 2).max(axis=1) > tol
                have = {(w.a.tobytes(), w.b) for w in walls[cid]}
                for w, fails in zip(nxt, bad, strict=True):
                    if not fails:
                        continue
                    na = float(np.linalg.norm(w.a))
                    a2 = w.a - MU * na * s.n
                    b2 = w.b + MU * na * s.v0
                    # the same half-plane with a unit normal (h' and psi' divided by |a2| > 0:
                    # the same rows' signs); unnormalized, a wall carried along a chain of
                    # cells grew up to 2x per cell, to 1e6 and beyond (HiGHS then failed)
                    n2 = float(np.linalg.norm(a2))
                    if n2 <= GEOM_TOL * na:
                        # w's normal is n's: h' = b2 is a constant (a length; its round-off
                        # grows with the distance from the origin): >= 0 keeps nothing
                        if b2 >= -GEOM_TOL * na * frame.unit:
                            continue
                    else:
                        a2, b2 = a2 / n2, b2 / n2
                    key = (a2.tobytes(), float(b2))
                    if key in have:
                        continue
                    walls[cid].append(Wall(a2, float(b2), w.source, True))
                    have.add(key)
                    changed = True
            if not changed:
                return walls, True
        return walls, False


def propagation_order(plan) -> list[int]:
    """Cells from the goal (or the patrol cycle, against its direction) outwards."""
    cells = sorted(plan.cells, key=lambda p: (p.cost, p.cell))
    order = [p.cell for p in cells]
    if plan.cycle:
        cyc = list(plan.cycle)[::-1]
        rest = [c for c in order if c not in set(cyc)]
        order = cyc + rest
    return order


def vertices(G: np.ndarray, h: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The vertices of the bounded polytope ``{s : G s <= h}`` (4-D), by trying every
    4-row combination; each vertex once."""
    R, d = G.shape
    tol = 1e-9 * max(scale, 1.0)
    idx = np.array(list(itertools.combinations(range(R), d)))
    if len(idx) == 0:
        return np.zeros((0, d))
    M = G[idx]
    det = np.linalg.det(M)
    ok = np.abs(det) > 1e-12 * np.prod(np.linalg.norm(M, axis=2), axis=1)
    X = np.linalg.solve(M[ok], h[idx[ok]][..., None])[..., 0]
    X = X[np.all(X @ G.T <= h + tol, axis=1)]
    if len(X) == 0:
        return X
    key = np.round(X / (100 * tol)).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return X[np.sort(first)]
