"""The largest error radii of a second-order cell (FORMULATION 4f): ``rho*`` and ``delta*``.

Order 2's rows (ECLF, ECBF and carried-wall rows, velocity and input rows, over the cell's
certified set ``E``) gain under landmark errors ``|delta_j|_inf <= rho`` and an acceleration
error ``|d|_inf <= delta`` at worst ``rho sum_j ||K1_j^T w||_1 + delta ||w||_1`` (``w``:
the row's direction in ``u``). Unlike first order there is no common factor: the landmark
term depends on the row's direction through the gains.

* ``rho*`` (:meth:`Radii2.rho_max`) is one LP by the Charnes-Cooper transform on the bound
  ``sum_j ||K1_j^T w||_1 <= ||w||_1 sum_j ||K1_j||_inf`` (``||.||_inf``: the largest row
  sum): with ``sigma = 1 / sum_j ||K1_j||_inf`` and ``theta' = sigma theta`` the rows become
  ``row(theta') + sigma (q + delta ||w||_1) + ||w||_1 z <= 0`` with ``sum_j t_j <= 1``,
  ``t_j >= ||K1'_j||_inf``, and ``max z`` is the largest radius of the bound. The bound is
  above the exact term, so this radius is a certified LOWER bound of the exact ``rho*``
  (measured 0.37-0.95 of it on the shipped maps): the rows are feasible at it.
* :meth:`Radii2.rho_exact` is the exact ``rho*`` by bisection on the feasibility of the
  exact rows (the dualizer's error factors); for the tests, and for an absolute
  ``landmark_error`` above the bound (one feasibility LP at that radius).
* ``delta*`` (:meth:`Radii2.delta_max`) at a fixed ``rho`` is one LP: the delta term is
  linear in ``delta``, the landmark term the exact one (error factors) at ``rho``.

All on the vertex form over ``E``; feasibility verdicts by SciPy's HiGHS (a zero-cost LP
whose status CasADi does not always report, measured on these LPs).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import linprog

from ..errors import DesignError
from .problem import CellProblem
from .robust import LinearProgram, dual_program, vertex_program
from .solve import LOOSE, ConicCache


def _linprog(lp: LinearProgram):
    """SciPy's HiGHS on ``lp``: ``(status, x)`` (status 0: optimal, 2: infeasible)."""
    eq = np.isfinite(lp.lba) & np.isfinite(lp.uba) & (lp.lba == lp.uba)
    up = np.isfinite(lp.uba) & ~eq
    lo = np.isfinite(lp.lba) & ~eq
    A_ub = np.vstack([lp.A[up], -lp.A[lo]])
    b_ub = np.concatenate([lp.uba[up], -lp.lba[lo]])
    bounds = list(zip(np.where(np.isfinite(lp.lbx), lp.lbx, None),
                      np.where(np.isfinite(lp.ubx), lp.ubx, None), strict=True))
    r = linprog(lp.cost, A_ub=A_ub if len(A_ub) else None, b_ub=b_ub if len(A_ub) else None,
                A_eq=lp.A[eq] if eq.any() else None, b_eq=lp.uba[eq] if eq.any() else None,
                bounds=bounds, method="highs")
    return r.status, r.x


class Radii2:
    """The radius LPs of one second-order cell's nominal problem (rows over ``E``, slacks
    ``<= 0``, frame units); ``with_errors``: the model's robust rows builder."""

    def __init__(self, prob: CellProblem, cache: ConicCache, with_errors, landmark_columns):
        (s,) = prob.sets
        if s.errors or s.norm is not None:
            raise ValueError("the radii are computed from the nominal rows")
        self.prob, self.cache = prob, cache
        self.with_errors = with_errors
        self.cols = landmark_columns(prob)
        lp = vertex_program(prob.sets, prob.lb, prob.ub, prob.cost)
        nv = len(s.Q.vertices)
        self.nrows = s.K * nv  # the (k, v) rows come first
        self.lp = lp
        self.w1 = np.repeat(np.abs(prob.u_dirs).sum(axis=1), nv)

    def _solve(self, lp: LinearProgram):
        out = self.cache.solve("highs", lp)
        if not out.ok:
            out = self.cache.solve("highs" + LOOSE, lp)
        if out.ok:
            return out.x
        status, x = _linprog(lp)
        return x if status == 0 else None

    def rho_max(self, delta: float) -> float:
        """The Charnes-Cooper radius (a certified lower bound of ``rho*``) at the
        acceleration-error radius ``delta``; 0 when even ``rho = 0`` has no room."""
        prob, lp = self.prob, self.lp
        n = prob.layout.size
        A0, uba = lp.A[:, :n], lp.uba
        if len(A0) != self.nrows:
            raise ValueError("the nominal vertex program has rows besides the vertex rows")
        k1 = prob.layout.blocks["K1"]
        nk = k1.stop - k1.start
        m = len(self.cols)
        N = n + 2 + nk + m  # theta', sigma, z, a (|K1'| entries), t_j
        isg, iz, ia, it = n, n + 1, n + 2, n + 2 + nk
        R = np.zeros((len(A0), N))
        R[:, :n] = A0
        R[:, isg] = -uba + delta * self.w1
        R[:, iz] = self.w1
        Ab = np.zeros((2 * nk, N))
        q = np.arange(nk)
        Ab[2 * q, k1.start + q] = 1.0
        Ab[2 * q, ia + q] = -1.0
        Ab[2 * q + 1, k1.start + q] = -1.0
        Ab[2 * q + 1, ia + q] = -1.0
        At = np.zeros((2 * m, N))  # t_j >= each row sum of |K1'_j|
        for j, c in enumerate(self.cols):
            for r in range(2):
                for cc in range(2):
                    At[2 * j + r, ia + (c[r, cc] - k1.start)] = 1.0
                At[2 * j + r, it + j] = -1.0
        S = np.zeros((1, N))
        S[0, it:] = 1.0
        A = np.vstack([R, Ab, At, S])
        ub = np.concatenate([np.zeros(len(R) + 2 * nk + 2 * m), [1.0]])
        lbx = np.concatenate([prob.lb, [0.0, 0.0], np.zeros(nk + m)])
        ubx = np.concatenate([prob.ub, [np.inf, np.inf], np.full(nk + m, np.inf)])
        cost = np.zeros(N)
        cost[iz] = -1.0
        x = self._solve(LinearProgram(A, np.full(len(A), -np.inf), ub, lbx, ubx, cost, N))
        if x is None:  # the zero point is feasible: a failure
            raise DesignError("the LP of the largest landmark-error radius failed",
                              where=f"cell {prob.cell.id}")
        return max(float(x[iz]), 0.0) + 0.0

    def delta_max(self, rho: float) -> float:
        """``delta*`` at the landmark-error radius ``rho`` (the exact landmark term): one LP;
        0 when none is."""
        base = self.with_errors(self.prob, rho, 0.0) if rho > 0 else self.prob
        lp = vertex_program(base.sets, base.lb, base.ub, base.cost)
        col = np.zeros((len(lp.A), 1))
        col[:self.nrows, 0] = self.w1
        A = np.hstack([lp.A, col])
        N = A.shape[1]
        cost = np.zeros(N)
        cost[-1] = -1.0
        x = self._solve(LinearProgram(A, lp.lba, lp.uba, np.append(lp.lbx, 0.0),
                                      np.append(lp.ubx, np.inf), cost, N))
        return 0.0 if x is None else max(float(x[-1]), 0.0) + 0.0

    def feasible(self, rho: float, delta: float = 0.0) -> bool:
        """The exact robust rows at ``(rho, delta)`` have a solution (slacks ``<= 0``): the
        dual form, zero cost, SciPy's HiGHS verdict."""
        p = self.with_errors(self.prob, rho, delta) if (rho > 0 or delta > 0) else self.prob
        lp = dual_program(p.sets, p.lb, p.ub, p.cost)
        return _linprog(replace(lp, cost=np.zeros_like(lp.cost)))[0] == 0

    def rho_exact(self, delta: float = 0.0, rtol: float = 1e-8) -> float:
        """The exact ``rho*`` at ``delta`` by bisection on :meth:`feasible`, started from the
        Charnes-Cooper bound (feasible); relative accuracy ``rtol``."""
        if not self.feasible(0.0, delta):
            return 0.0
        lo = self.rho_max(delta)
        hi = max(2.0 * lo, 1e-6)
        while self.feasible(hi, delta):
            lo, hi = hi, 2.0 * hi
            if hi > 1e6:
                return float("inf")
        while hi - lo > rtol * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.feasible(mid, delta) else (lo, mid)
        return lo
