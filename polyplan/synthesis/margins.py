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

from dataclasses import dataclass, field

import numpy as np

from ..errors import DesignError
from .problem import CellProblem
from .robust import LinearProgram
from .solve import ConicCache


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
    for j in range(m):
        A[2 * j, n_before + j] = 1.0
        A[2 * j + 1, n_before + j] = -1.0
        A[2 * j:2 * j + 2, t0 + j] = -1.0
    return A


def _pattern(A: np.ndarray, n_rows: int, n_cols: int) -> np.ndarray:
    """Structural non-zeros: the vertex rows are dense in their first ``n_cols`` columns
    whatever this cell's numbers, so cells of one shape share one solver."""
    P = A != 0
    P[:n_rows, :n_cols] = True
    return P


def rho_max(prob: CellProblem, delta: float, cache: ConicCache, solver: str = "highs") -> float:
    """``rho*``: the largest landmark-error radius for which the cell's rows are feasible at
    the velocity-error radius ``delta`` (one LP, Charnes-Cooper). 0 when even ``rho = 0`` is
    infeasible or has no room. The LP is always feasible (the zero point), so a solver
    failure raises :class:`DesignError`."""
    G, g0, w1 = _rows(prob)
    m = G.shape[1]
    # columns: k' (m), sigma, z, t (m)
    n = 2 * m + 2
    rows = np.zeros((len(g0), n))
    rows[:, :m] = G
    rows[:, m] = g0 + w1 * delta
    rows[:, m + 1] = w1
    A = np.vstack([rows, _abs_bound_rows(m, 0, n, m + 2), np.r_[np.zeros(m + 2), np.ones(m)]])
    uba = np.r_[np.zeros(len(g0) + 2 * m), 1.0]
    lbx = np.r_[np.full(m, -np.inf), 0.0, 0.0, np.zeros(m)]
    ubx = np.full(n, np.inf)
    cost = np.zeros(n)
    cost[m + 1] = -1.0
    out = cache.solve(solver, LinearProgram(A, np.full(len(uba), -np.inf), uba, lbx, ubx, cost, n,
                                            _pattern(A, len(g0), m + 2)))
    if not out.ok:  # the zero point is feasible and the input rows bound it: a solver failure
        raise DesignError(f"the LP of the largest landmark-error radius failed ({out.status})",
                          where=f"cell {prob.cell.id}")
    return max(float(out.x[m + 1]), 0.0) + 0.0  # + 0.0: no -0


def delta_max(prob: CellProblem, rho: float, cache: ConicCache, solver: str = "highs") -> float:
    """``delta*``: the largest velocity-error radius for which the cell's rows are feasible
    at the landmark-error radius ``rho`` (one LP). 0 when none is."""
    G, g0, w1 = _rows(prob)
    m = G.shape[1]
    # columns: k (m), t (m), delta
    n = 2 * m + 1
    rows = np.zeros((len(g0), n))
    rows[:, :m] = G
    rows[:, m:2 * m] = (rho * w1)[:, None]
    rows[:, 2 * m] = w1
    A = np.vstack([rows, _abs_bound_rows(m, 0, n, m)])
    uba = np.r_[-g0, np.zeros(2 * m)]
    lbx = np.r_[np.full(m, -np.inf), np.zeros(m), 0.0]
    cost = np.zeros(n)
    cost[-1] = -1.0
    out = cache.solve(solver, LinearProgram(A, np.full(len(uba), -np.inf), uba, lbx,
                                            np.full(n, np.inf), cost, n, _pattern(A, len(g0), n)))
    if not out.ok:
        return 0.0
    return max(float(out.x[-1]), 0.0) + 0.0
