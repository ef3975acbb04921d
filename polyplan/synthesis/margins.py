"""The largest error radii a cell admits (FORMULATION 4d): ``rho*`` and ``delta*``.

First order only: there the worst case of every row under landmark errors
``|delta_j|_inf <= rho`` and a velocity error ``|d|_inf <= delta`` is
``||w||_1 (rho ||k||_1 + delta)`` (``w`` the row's direction in ``u``), one common factor
``||k||_1`` for every row. Feasibility of the rows (slacks at zero) is monotone in both radii.

* ``rho*`` (at a fixed ``delta``) is one LP by the Charnes-Cooper transform: with
  ``sigma = 1 / ||k||_1`` and ``k' = sigma k`` the rows become
  ``row(k') + sigma q + ||w||_1 (z + delta sigma) <= 0`` with ``||k'||_1 <= 1``, ``sigma >= 0``,
  and ``max z`` is ``rho*``. (Relaxing ``||k'||_1 = 1`` to ``<= 1`` does not change the
  maximum: a solution with ``||k'||_1 = t < 1`` is feasible for the radius ``z / t >= z``.)
* ``delta*`` (at a fixed ``rho``) is a plain LP: ``max delta`` with ``t >= |k|`` and the rows
  ``row(k) + ||w||_1 (rho 1^T t + delta) <= 0``.

Both are written on the vertex form (the rows are affine in ``x``, so holding at the cell's
vertices is holding on the cell), which shares no code with the dualized design LP; the
tests cross-check ``rho*`` against bisection on the feasibility of the dual design LP.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..errors import DesignError
from .problem import CellProblem
from .robust import LinearProgram
from .solve import LOOSE, ConicCache


@dataclass
class Margins:
    """The radii of one cell (FORMULATION 4d), as the synthesize stage stores them."""

    rho_max: float | None = None
    rho_design: float = 0.0
    delta_max: float | None = None
    delta_design: float = 0.0
    goal_offset_per_error: float | None = None
    violations: list[dict] = field(default_factory=list)
    goal_offset_per_velocity_error: float | None = None


def goal_margins(res) -> Margins:
    """A goal cell's radii: ``rho* = 0`` exactly (at the goal the two barriers through it and
    the CLF force ``u(g) = 0``), and how far its equilibrium moves per unit landmark error
    (``||k||_1 / (1^T k)``) and per unit velocity error (``1 / (1^T k)``)."""
    k = res.block("k")
    off = float(np.abs(k).sum() / k.sum()) if k.sum() > 0 else None
    voff = float(1.0 / k.sum()) if k.sum() > 0 else None
    return Margins(0.0, 0.0, 0.0, 0.0, off, goal_offset_per_velocity_error=voff)


def _rows(prob: CellProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows at every vertex, slacks at zero: ``G theta_g + g0 <= 0`` over the gain
    columns, with each row's error weight ``||w||_1``."""
    (s,) = prob.sets
    if s.errors or s.norm is not None:
        raise ValueError("the radii are computed from the nominal rows")
    gcols = prob.layout.blocks["k"]
    V = s.Q.vertices
    coef = np.einsum("vi,kin->kvn", V, s.C) + s.D[:, None, :]  # (K, nv, n)
    const = s.c0 @ V.T + s.d0[:, None]  # (K, nv)
    w1 = np.abs(prob.u_dirs).sum(axis=1)  # (K,)
    G = coef[:, :, gcols].reshape(-1, gcols.stop - gcols.start)
    return G, const.ravel(), np.repeat(w1, len(V))


def _abs_bound_rows(m: int, n_before: int, n_total: int, t0: int) -> np.ndarray:
    """``+-k_j - t_j <= 0`` for the gains in columns ``n_before..`` and ``t`` from ``t0``."""
    A = np.zeros((2 * m, n_total))
    j = np.arange(m)
    A[2 * j, n_before + j] = 1.0
    A[2 * j + 1, n_before + j] = -1.0
    A[2 * j, t0 + j] = A[2 * j + 1, t0 + j] = -1.0
    return A


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.flags.writeable = False
    return arrays


@functools.lru_cache(maxsize=256)
def _rho_template(R: int, m: int) -> tuple[np.ndarray, ...]:
    """What the ``rho*`` LP of ``R`` vertex rows and ``m`` gains has whatever the cell's
    numbers (built once per shape, read-only): ``A`` without the vertex rows, its
    structural pattern (the vertex rows dense in ``k', sigma, z``: cells of one shape share
    one solver), ``uba``, ``lbx``, ``ubx`` and the cost. Columns: ``k'`` (m), ``sigma``,
    ``z``, ``t`` (m)."""
    n = 2 * m + 2
    A = np.zeros((R + 2 * m + 1, n))
    A[R:R + 2 * m] = _abs_bound_rows(m, 0, n, m + 2)
    A[-1, m + 2:] = 1.0
    P = A != 0
    P[:R, :m + 2] = True
    uba = np.zeros(len(A))
    uba[-1] = 1.0
    lbx = np.r_[np.full(m, -np.inf), 0.0, 0.0, np.zeros(m)]
    cost = np.zeros(n)
    cost[m + 1] = -1.0
    return _frozen(A, P, np.full(len(A), -np.inf), uba, lbx, np.full(n, np.inf), cost)


@functools.lru_cache(maxsize=256)
def _delta_template(R: int, m: int) -> tuple[np.ndarray, ...]:
    """The same for the ``delta*`` LP; columns ``k`` (m), ``t`` (m), ``delta``."""
    n = 2 * m + 1
    A = np.zeros((R + 2 * m, n))
    A[R:] = _abs_bound_rows(m, 0, n, m)
    P = A != 0
    P[:R] = True
    lbx = np.r_[np.full(m, -np.inf), np.zeros(m), 0.0]
    cost = np.zeros(n)
    cost[-1] = -1.0
    return _frozen(A, P, np.full(len(A), -np.inf), lbx, np.full(n, np.inf), cost)


class Radii:
    """The radius LPs of one cell's nominal problem: its rows at the vertices are computed
    once, for every ``rho*`` and ``delta*`` asked of it."""

    def __init__(self, prob: CellProblem, cache: ConicCache, solver: str = "highs",
                 rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None):
        """``rows``: ``_rows(prob)`` computed already (``batch.py``, for many cells at once).

        The radius LPs are HiGHS's whatever the design's ``solver``: CLP returns "optimal"
        radius LPs whose radius is 0 (measured: every exit cell of fig2 in its frame, 46 of
        60 of a hall), so the margin design would silently have no room. The radii are a
        property of the cell, not of the solver that designs its gains."""
        self.prob, self.cache = prob, cache
        self.solver = "highs" if solver.removesuffix(LOOSE) == "clp" else solver
        self.G, self.g0, self.w1 = _rows(prob) if rows is None else rows

    def _solve(self, lp: LinearProgram):
        """The LP, and once more with the solver's own defaults if the strict one fails on
        it (both radius LPs are feasible: the zero point)."""
        out = self.cache.solve(self.solver, lp)
        return out if out.ok else self.cache.solve(self.solver + LOOSE, lp)

    def rho_max(self, delta: float) -> float:
        """``rho*`` at the velocity-error radius ``delta`` (one LP, Charnes-Cooper). 0 when
        even ``rho = 0`` is infeasible or has no room. The LP is always feasible (the zero
        point), so a solver failure raises :class:`DesignError`."""
        G, g0, w1 = self.G, self.g0, self.w1
        R, m = G.shape
        A0, P, lba, uba, lbx, ubx, cost = _rho_template(R, m)
        A = A0.copy()
        A[:R, :m] = G
        A[:R, m] = g0 + w1 * delta
        A[:R, m + 1] = w1
        out = self._solve(LinearProgram(A, lba, uba, lbx, ubx, cost, A.shape[1], P))
        if not out.ok:  # the zero point is feasible and the input rows bound it: a failure
            raise DesignError(f"the LP of the largest landmark-error radius failed "
                              f"({out.status})", where=f"cell {self.prob.cell.id}")
        return max(float(out.x[m + 1]), 0.0) + 0.0  # + 0.0: no -0

    def delta_max(self, rho: float) -> float:
        """``delta*`` at the landmark-error radius ``rho`` (one LP). 0 when none is."""
        G, g0, w1 = self.G, self.g0, self.w1
        R, m = G.shape
        A0, P, lba, lbx, ubx, cost = _delta_template(R, m)
        A = A0.copy()
        A[:R, :m] = G
        A[:R, m:2 * m] = (rho * w1)[:, None]
        A[:R, 2 * m] = w1
        uba = np.zeros(len(A))
        uba[:R] = -g0
        out = self._solve(LinearProgram(A, lba, uba, lbx, ubx, cost, A.shape[1], P))
        if not out.ok:
            return 0.0
        return max(float(out.x[-1]), 0.0) + 0.0


def rho_max(prob: CellProblem, delta: float, cache: ConicCache, solver: str = "highs") -> float:
    """``rho*``: the largest landmark-error radius for which the cell's rows are feasible at
    the velocity-error radius ``delta`` (:meth:`Radii.rho_max`)."""
    return Radii(prob, cache, solver).rho_max(delta)


def delta_max(prob: CellProblem, rho: float, cache: ConicCache, solver: str = "highs") -> float:
    """``delta*``: the largest velocity-error radius for which the cell's rows are feasible
    at the landmark-error radius ``rho`` (:meth:`Radii.delta_max`)."""
    return Radii(prob, cache, solver).delta_max(rho)
