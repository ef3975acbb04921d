"""The single integrator ``xdot = u`` (FORMULATION 4a, 4d, 6): the state is the position.

Each cell's controller is ``u(x) = sum_j k_j (y_j - x) = Y k - (1^T k) x`` (``Y``: the
landmarks as columns), so the closed loop is ``xdot = -(1^T k) x + Y k``: ``M = -(1^T k) I``,
and the simulation has a closed form. The LP's rows (4a) are progress ``n.u <= beta``, the
CLF ``n.u + c_V V <= S_l``, a barrier ``a_i.u - c_h h_i <= S_b,i`` per barrier face and the
hard input box, for every ``x`` in the cell; with the margin design (4d) every row is robust
to landmark and velocity errors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from ..cellspec import CellSpec
from ..frame import Frame
from ..synthesis.problem import (
    BoxSet,
    CellProblem,
    Layout,
    cost_vector,
    error_factors,
    norm_term,
    slack_bounds,
)
from ..synthesis.robust import Polytope, RobustSet
from .base import Gains, Model


@dataclass(frozen=True)
class SingleIntegratorGains(Gains):
    """``k`` (m,): one gain per landmark, ``u = sum_j k_j (y_j - x)``."""

    k: np.ndarray


def first_order(cell: CellSpec, frame, K_h, K_V, input_set: BoxSet,
                weights: dict[str, float], rho: float = 0.0, delta: float = 0.0,
                progress_rho: float | None = None, error_form: str = "norm") -> CellProblem:
    """FORMULATION 4a: ``xdot = u``, ``u(x) = Y k - (1^T k) x``, s = x, Q = the cell; with
    ``rho``/``delta`` > 0 every row is robust to those measurement/velocity errors (4d).
    ``progress_rho`` (default ``rho``): the landmark-error radius of the progress row alone;
    a value above ``rho`` keeps progress strictly positive under every error of radius
    ``rho``, the boundary included. ``error_form``: ``"norm"`` writes the errors' worst case
    in its closed form ``||w||_1 (rho ||k||_1 + delta)`` (one :class:`NormTerm`, ``m``
    epigraph variables), ``"factors"`` as one box factor per landmark and one for the
    velocity error (the generic dualizer; the same rows, several times larger: the tests
    cross-check the two)."""
    if cell.is_region:
        prob = goal_region(cell, frame, K_h, K_V, input_set, weights)
        if rho == 0 and delta == 0:
            return prob
        return with_errors(prob, rho, delta, None, error_form)
    (c_h,), (c_V,) = K_h, K_V
    Y = cell.landmarks.T  # (2, m)
    m = Y.shape[1]
    bf = list(cell.barrier_faces)
    nb = len(bf)
    lay = Layout.of(k=m, beta=1, S_l=1, S_b=nb)
    n = lay.size
    kb = lay.blocks["k"]
    # the rows, in this order: progress, CLF, a barrier per barrier face, the input rows;
    # row k's term in u is w_k . u(x) = (Y^T w_k) . k - (1^T k) (w_k . x)
    W = np.vstack([cell.n, cell.n, cell.A[bf].reshape(-1, 2), input_set.A])  # (K, 2)
    K = len(W)
    C = np.zeros((K, 2, n))
    C[:, :, kb] = -W[:, :, None]
    D = np.zeros((K, n))
    D[:, kb] = np.matmul(Y.T[None], W[:, :, None])[:, :, 0]  # Y^T w_k, row by row as a product
    c0 = np.zeros((K, 2))
    c0[1] = c_V * cell.n
    c0[2:2 + nb] = c_h * cell.A[bf].reshape(-1, 2)
    d0 = np.concatenate([[0.0, c_V * cell.v0], -c_h * cell.b[bf], -input_set.b]).astype(float)
    C_mask = np.zeros((K, 2, n), dtype=bool)
    C_mask[:, :, kb] = True  # the landmarks and normals: structural in every cell
    D_mask = C_mask[:, 0, :] | (D != 0)
    own = [lay.index("beta"), lay.index("S_l")] + [lay.index("S_b", j) for j in range(nb)]
    D[np.arange(len(own)), own] = -1.0  # each row's own slack enters as - S
    D_mask[np.arange(len(own)), own] = True
    family = ["progress", "clf"] + ["barrier"] * nb + ["input"] * len(input_set.A)
    index = [None, None] + bf + list(range(len(input_set.A)))
    Q = Polytope(cell.A, cell.b, cell.vertices)
    lb, ub = slack_bounds(lay, ("beta", "S_l", "S_b"))
    rset = RobustSet(Q, C, c0, D, d0, family, index, C_mask, D_mask)
    prob = CellProblem(cell, Frame.coerce(frame), 1, lay, lb, ub, cost_vector(lay, weights),
                       [rset], ("k",), ("beta", "S_l", "S_b"),
                       {"K_h": list(K_h), "K_V": list(K_V)}, W)
    if rho == 0 and delta == 0 and not progress_rho:
        return prob
    return with_errors(prob, rho, delta, progress_rho, error_form)


def goal_region(cell: CellSpec, frame, K_h, K_V, input_set: BoxSet,
                weights: dict[str, float]) -> CellProblem:
    """FORMULATION 4e: the goal region's LP. Its law ``u = Y k - (1^T k) x`` holds the
    goal ``g`` as its equilibrium, ``Y k = (1^T k) g`` (two equalities, each as a pair of
    rows that no error reaches), so that ``u = (1^T k) (g - x)`` and every coordinate of
    ``x - g`` decays at the rate ``1^T k``; the rate row ``c_V - 1^T k <= S_l`` asks for at
    least the map's CLF rate ``K_V``. The barrier rows of every face and the input rows are
    those of an exit cell (4a), robust to errors like them (4d). No progress row: the region
    has no exit."""
    (c_h,), (c_V,) = K_h, K_V
    Y = cell.landmarks.T  # (2, m)
    m = Y.shape[1]
    g = np.asarray(cell.goal_point, dtype=float)
    bf = list(cell.barrier_faces)
    nb = len(bf)
    lay = Layout.of(k=m, S_l=1, S_b=nb)
    n = lay.size
    kb = lay.blocks["k"]
    ne = 4  # the equilibrium's two equalities, as pairs of rows
    W = np.vstack([np.zeros((ne + 1, 2)), cell.A[bf].reshape(-1, 2), input_set.A])  # (K, 2)
    K = len(W)
    C = np.zeros((K, 2, n))
    C[ne + 1:, :, kb] = -W[ne + 1:, :, None]
    D = np.zeros((K, n))
    D[ne + 1:, kb] = np.matmul(Y.T[None], W[ne + 1:, :, None])[:, :, 0]
    for c in range(2):  # +-(Y k - (1^T k) g)_c <= 0
        D[2 * c, kb] = Y[c] - g[c]
        D[2 * c + 1, kb] = -(Y[c] - g[c])
    D[ne, kb] = -1.0  # c_V - 1^T k <= S_l
    c0 = np.zeros((K, 2))
    c0[ne + 1:ne + 1 + nb] = c_h * cell.A[bf].reshape(-1, 2)
    d0 = np.concatenate([np.zeros(ne), [c_V], -c_h * cell.b[bf], -input_set.b]).astype(float)
    C_mask = np.zeros((K, 2, n), dtype=bool)
    C_mask[ne + 1:, :, kb] = True
    D_mask = np.zeros((K, n), dtype=bool)
    D_mask[:, kb] = True
    own = [lay.index("S_l")] + [lay.index("S_b", j) for j in range(nb)]
    D[ne + np.arange(len(own)), own] = -1.0
    D_mask[ne + np.arange(len(own)), own] = True
    family = ["equilibrium"] * ne + ["clf"] + ["barrier"] * nb + ["input"] * len(input_set.A)
    index = [0, 0, 1, 1, None] + bf + list(range(len(input_set.A)))
    Q = Polytope(cell.A, cell.b, cell.vertices)
    lb, ub = slack_bounds(lay, ("S_l", "S_b"))
    rset = RobustSet(Q, C, c0, D, d0, family, index, C_mask, D_mask)
    return CellProblem(cell, Frame.coerce(frame), 1, lay, lb, ub, cost_vector(lay, weights),
                       [rset], ("k",), ("S_l", "S_b"), {"K_h": list(K_h), "K_V": list(K_V)}, W)


def with_errors(prob: CellProblem, rho: float, delta: float, progress_rho: float | None = None,
                error_form: str = "norm") -> CellProblem:
    """:func:`first_order`'s problem ``prob`` (built without errors) robust to landmark errors
    of radius ``rho`` (``progress_rho`` for the progress row, row 0) and velocity errors of
    radius ``delta`` (FORMULATION 4d)."""
    (rset,) = prob.sets
    W, kb = prob.u_dirs, prob.layout.blocks["k"]
    row_rho = np.full(rset.K, float(rho))
    row_rho[0] = rho if progress_rho is None else float(progress_rho)
    errors, norm = (), None
    if error_form == "factors":
        cols = [np.array([[kb.start + j, -1], [-1, kb.start + j]])
                for j in range(kb.stop - kb.start)]
        errors = error_factors(W, prob.layout.size, cols, row_rho, delta)
    else:
        norm = norm_term(W, np.arange(kb.start, kb.stop), row_rho, delta)
    return replace(prob, sets=[replace(rset, errors=errors, norm=norm)], rho=float(rho),
                   delta=float(delta))


class SingleIntegrator(Model):
    """``xdot = u``, ``z = x``."""

    key = "single_integrator"
    order = 1
    name = "single integrator"
    state_dim = 2
    velocity = None
    parts = ("x",)
    state_labels = ("x (map units)", "y (map units)")
    input_rows = slice(0, 2)
    design_gain_names = ("K_h", "K_V")
    gain_keys = ("k",)
    designs = ("paper", "margin")
    default_design = "margin"
    gain_lengths = {"K_h": 1, "K_V": 1}
    uses_bounds = ("input_bound",)
    needs_bounds = {"input_bound": " (without it the LP is unbounded: the controller could be "
                                   "scaled up without limit)"}
    closed_form = True
    hands_off = False
    radii = True
    batched_rows = True
    input_is_velocity = True
    field_label = "velocity u(x)"
    input_unit = "map units / time"

    def stored_gains(self, block):
        return {"k": block("k")}

    def gains_to_map(self, stored, frame):
        """``k`` is a rate: ``k T`` in the frame."""
        return {"k": stored["k"] / frame.time}

    def gains(self, stored: Mapping) -> SingleIntegratorGains:
        return SingleIntegratorGains(np.asarray(stored["k"], dtype=float))

    def closed_loop(self, spec, gains: SingleIntegratorGains):
        """``M = -(1^T k) I``, ``c = Y k``."""
        k = gains.k
        return -k.sum() * np.eye(2), spec.landmarks.T @ k

    def law_input(self, gains: SingleIntegratorGains, landmarks, x, v=None):
        """``u = sum_j k_j (l_j - x)``, summed in landmark order."""
        k = gains.k
        u0 = u1 = None
        for j, lj in enumerate(landmarks):
            t0, t1 = k[j] * (lj[0] - x[0]), k[j] * (lj[1] - x[1])
            u0, u1 = (t0, t1) if u0 is None else (u0 + t0, u1 + t1)
        return u0, u1

    def velocity_set(self, dyn) -> None:
        return None

    def problem(self, cell, frame, design_gains, input_set, velocity_set, weights,
                **options) -> CellProblem:
        """:func:`first_order`; ``options``: ``rho``, ``delta``, ``progress_rho`` (4d)."""
        return first_order(cell, frame, design_gains["K_h"], design_gains["K_V"], input_set,
                           weights, **options)

    def with_errors(self, problem, rho, delta, progress_rho=None):
        return with_errors(problem, rho, delta, progress_rho)

    def characteristic_speed(self, input_bound, velocity_bound):
        return input_bound

    def start_state(self, x0, v0=None):
        return x0

    def velocity_of(self, z, zdot):
        return zdot[self.position]


SINGLE_INTEGRATOR = SingleIntegrator()
