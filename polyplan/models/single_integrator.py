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
from dataclasses import dataclass

import numpy as np

from ..cellspec import CellSpec
from ..synthesis.problem import (
    BoxSet,
    CellProblem,
    Layout,
    Rows,
    cost_vector,
    error_factors,
    norm_term,
    slack_bounds,
    with_slack,
)
from ..synthesis.robust import Polytope
from .base import Gains, Model


@dataclass(frozen=True)
class SingleIntegratorGains(Gains):
    """``k`` (m,): one gain per landmark, ``u = sum_j k_j (y_j - x)``."""

    k: np.ndarray


def first_order(cell: CellSpec, offset, K_h, K_V, input_set: BoxSet,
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
    (c_h,), (c_V,) = K_h, K_V
    Y = cell.landmarks.T  # (2, m)
    m = Y.shape[1]
    nb = len(cell.barrier_faces)
    lay = Layout.of(k=m, beta=1, S_l=1, S_b=nb)
    n = lay.size
    kb = lay.blocks["k"]
    C_struct = np.zeros((2, n), dtype=bool)
    C_struct[:, kb] = True
    D_struct = np.zeros(n, dtype=bool)
    D_struct[kb] = True
    rows = Rows(n, 2, C_struct, D_struct)

    def u_dot(w):
        """w . u(x) = (Y^T w) . k - (1^T k) (w . x): its C (x-coefficients) and D parts."""
        C = np.zeros((2, n))
        C[:, kb] = -np.asarray(w)[:, None]
        D = np.zeros(n)
        D[kb] = Y.T @ w
        return C, D

    C, D = u_dot(cell.n)
    rows.add("progress", None, C, np.zeros(2), with_slack(D, lay, "beta"), 0.0, cell.n)
    rows.add("clf", None, C, c_V * cell.n, with_slack(D, lay, "S_l"), c_V * cell.v0, cell.n)
    for j, i in enumerate(cell.barrier_faces):
        a = cell.A[i]
        C, D = u_dot(a)
        rows.add("barrier", i, C, c_h * a, with_slack(D, lay, "S_b", j), -c_h * cell.b[i], a)
    for r, (a, bu) in enumerate(zip(input_set.A, input_set.b, strict=True)):
        C, D = u_dot(a)
        rows.add("input", r, C, np.zeros(2), D, -bu, a)
    Q = Polytope(cell.A, cell.b, cell.vertices)
    lb, ub = slack_bounds(lay, ("beta", "S_l", "S_b"))
    cols = [np.array([[kb.start + j, -1], [-1, kb.start + j]]) for j in range(m)]
    row_rho = np.full(len(rows.d0), float(rho))
    row_rho[0] = rho if progress_rho is None else float(progress_rho)  # row 0: progress
    if error_form == "factors":
        rset = rows.build(Q, error_factors(rows.u_dirs, n, cols, row_rho, delta))
    else:
        rset = rows.build(Q, norm=norm_term(rows.u_dirs, np.arange(kb.start, kb.stop), row_rho,
                                            delta))
    return CellProblem(cell, np.asarray(offset, float), 1, lay, lb, ub, cost_vector(lay, weights),
                       [rset], ("k",), ("beta", "S_l", "S_b"),
                       {"K_h": list(K_h), "K_V": list(K_V)}, rows.u_dirs, rho, delta)


class SingleIntegrator(Model):
    """``xdot = u``, ``z = x``."""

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
    closed_form = True
    hands_off = False
    radii = True
    input_is_velocity = True
    field_label = "velocity u(x)"
    input_unit = "map units / time"

    def stored_gains(self, block):
        return {"k": block("k")}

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

    def problem(self, cell, offset, design_gains, input_set, velocity_set, weights,
                **options) -> CellProblem:
        """:func:`first_order`; ``options``: ``rho``, ``delta``, ``progress_rho`` (4d)."""
        return first_order(cell, offset, design_gains["K_h"], design_gains["K_V"], input_set,
                           weights, **options)

    def characteristic_speed(self, input_bound, velocity_bound):
        return input_bound

    def start_state(self, x0, v0=None):
        return x0

    def velocity_of(self, z, zdot):
        return zdot[self.position]


SINGLE_INTEGRATOR = SingleIntegrator()
