"""The double integrator ``xddot = u`` (FORMULATION 4b, 5b, 6): the state is ``(x, v)``.

Each cell's controller is ``u = sum_j K1_j (y_j - x) + K2 v`` (``K1_j``: columns ``2j,
2j+1`` of ``K1``), so the closed loop is ``zdot = [[0, I], [-Kbar, K2]] z + (0, K1 Ybar)``
with ``Kbar = sum_j K1_j``. The LP's rows (4b) are the ECLF, an ECBF per barrier face, a
velocity barrier per row of the velocity box and the optional acceleration box, for every
``(x, v)`` in cell x velocity box; the handoff design (5b) puts them over the cell's
certified set instead, with an ECBF row per wall carried from a later cell.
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
    Rows,
    cost_vector,
    error_factors,
    slack_bounds,
    with_slack,
)
from ..synthesis.robust import Polytope
from .base import Gains, Model


@dataclass(frozen=True)
class DoubleIntegratorGains(Gains):
    """``K1`` (2, 2m), the blocks ``K1_j``; ``K2`` (2, 2): ``u = sum_j K1_j (y_j - x) + K2 v``."""

    K1: np.ndarray
    K2: np.ndarray


def second_order(cell: CellSpec, frame, K_h, K_V, K_vel, input_set: BoxSet | None,
                 velocity_set: BoxSet, weights: dict[str, float], Q: Polytope | None = None,
                 walls: tuple = ()) -> CellProblem:
    """FORMULATION 4b: ``xddot = u``, ``u = sum_j K1_j (y_j - x) + K2 v``,
    s = (x, v), Q = cell x velocity set. The handoff design (5b) passes the cell's
    certified set as ``Q`` and its carried walls ``(a, b)`` (``h = b - a . x``): each gets
    the ECBF row of a face (family ``handoff``, slack ``S_h``, weighted like ``S_b``)."""
    k0, k1 = K_h
    c0, c1 = K_V
    (c_w,) = K_vel
    Ybar = cell.landmarks.ravel()  # (2m,)
    m = len(cell.landmarks)
    nb = len(cell.barrier_faces)
    nw = len(velocity_set.b)
    nh = len(walls)
    lay = Layout.of(K1=2 * 2 * m, K2=4, S_l=1, S_b=nb, S_w=nw, S_h=nh)
    n = lay.size
    k1s, k2s = lay.blocks["K1"], lay.blocks["K2"]
    C_struct = np.zeros((4, n), dtype=bool)
    C_struct[0:2, k1s] = True
    C_struct[2:4, k2s] = True
    D_struct = np.zeros(n, dtype=bool)
    D_struct[k1s] = True
    rows = Rows(n, 4, C_struct, D_struct)

    def u_dot(w):
        """w . u = w^T K1 Ybar - w^T Kbar x + w^T K2 v, with K1 and K2 stored row-major."""
        w = np.asarray(w, dtype=float)
        C = np.zeros((4, n))
        D = np.zeros(n)
        D[k1s] = np.outer(w, Ybar).ravel()
        K1c = np.zeros((2, 2, 2 * m))  # [x-coordinate c, row r, column]
        for c in range(2):
            K1c[c, :, c::2] = -w[:, None]
        C[0:2, k1s] = K1c.reshape(2, -1)
        K2c = np.zeros((2, 2, 2))
        for c in range(2):
            K2c[c, :, c] = w
        C[2:4, k2s] = K2c.reshape(2, -1)
        return C, D

    z2 = np.zeros(2)
    C, D = u_dot(cell.n)
    rows.add("clf", None, C, np.concatenate([c0 * cell.n, c1 * cell.n]), with_slack(D, lay, "S_l"),
             c0 * cell.v0, cell.n)
    for j, i in enumerate(cell.barrier_faces):
        a = cell.A[i]
        C, D = u_dot(a)
        rows.add("barrier", i, C, np.concatenate([k0 * a, k1 * a]), with_slack(D, lay, "S_b", j),
                 -k0 * cell.b[i], a)
    for j, (a, bw) in enumerate(zip(velocity_set.A, velocity_set.b, strict=True)):
        C, D = u_dot(a)
        rows.add("velocity", j, C, np.concatenate([z2, c_w * a]), with_slack(D, lay, "S_w", j),
                 -c_w * bw, a)
    for j, (a, bh) in enumerate(walls):
        a = np.asarray(a, dtype=float)
        C, D = u_dot(a)
        rows.add("handoff", j, C, np.concatenate([k0 * a, k1 * a]), with_slack(D, lay, "S_h", j),
                 -k0 * float(bh), a)
    if input_set is not None:
        for r, (a, bu) in enumerate(zip(input_set.A, input_set.b, strict=True)):
            C, D = u_dot(a)
            rows.add("input", r, C, np.zeros(4), D, -bu, a)
    if Q is None:
        Q = Polytope(cell.A, cell.b, cell.vertices).product(velocity_set.polytope())
    lb, ub = slack_bounds(lay, ("S_l", "S_b", "S_w", "S_h"))
    weights = dict(weights)
    if nh and "S_b" in weights:
        weights.setdefault("S_h", weights["S_b"])
    frame = Frame.coerce(frame)
    # the tie-break minimizes |K1|^2 + |K2|^2 in map units: K1 T^2 and K2 T in the frame
    T2 = frame.time * frame.time
    return CellProblem(cell, frame, 2, lay, lb, ub, cost_vector(lay, weights),
                       [rows.build(Q)], ("K1", "K2"), ("S_l", "S_b", "S_w", "S_h"),
                       {"K_h": list(K_h), "K_V": list(K_V), "K_vel": list(K_vel)}, rows.u_dirs,
                       {} if T2 == 1.0 else {"K1": 1.0 / T2, "K2": 1.0})


def landmark_columns(prob: CellProblem) -> list[np.ndarray]:
    """``cols[j][r, c]``: the index in theta of ``(K1_j)_{rc} = K1[r, 2j + c]`` (``K1``
    stored row-major, 2 x 2m)."""
    k1 = prob.layout.blocks["K1"]
    m2 = (k1.stop - k1.start) // 2
    return [np.array([[k1.start + r * m2 + 2 * j + c for c in range(2)] for r in range(2)])
            for j in range(m2 // 2)]


def with_errors(prob: CellProblem, rho: float, delta: float,
                progress_rho: float | None = None) -> CellProblem:
    """:func:`second_order`'s problem ``prob`` (built without errors) robust to landmark
    errors of radius ``rho`` (``progress_rho`` for the ECLF, row 0) and acceleration errors of
    radius ``delta`` (FORMULATION 4f): the executed input is ``u + sum_j K1_j delta_j + d``,
    so every row (all of them have a u-term: ECLF, ECBF, velocity, handoff, input) gains at
    worst ``rho sum_j ||K1_j^T w||_1 + delta ||w||_1``, written as one error factor (a box)
    per landmark and one for ``d`` (the dualizer's exact form). The h rows of the certified
    set are not LP rows (their rate is psi, free of u): untouched."""
    (rset,) = prob.sets
    row_rho = np.full(rset.K, float(rho))
    row_rho[0] = rho if progress_rho is None else float(progress_rho)
    errors = error_factors(prob.u_dirs, prob.layout.size, landmark_columns(prob), row_rho,
                           float(delta))
    return replace(prob, sets=[replace(rset, errors=errors)], rho=float(rho),
                   delta=float(delta))


class DoubleIntegrator(Model):
    """``xddot = u``, ``z = (x, v)``."""

    key = "double_integrator"
    order = 2
    name = "double integrator"
    state_dim = 4
    velocity = slice(2, 4)
    parts = ("x", "v")
    state_labels = ("x (map units)", "y (map units)", "v_x (map units / time)",
                    "v_y (map units / time)")
    input_rows = slice(2, 4)
    design_gain_names = ("K_h", "K_V", "K_vel")
    gain_keys = ("K1", "K2")
    designs = ("paper", "handoff", "margin")
    default_design = "handoff"
    gain_lengths = {"K_h": 2, "K_V": 2, "K_vel": 1}
    uses_bounds = ("input_bound", "velocity_bound")
    needs_bounds = {"velocity_bound": ""}
    closed_form = False
    hands_off = True
    # False: the paper and handoff designs report no radii (their goldens carry none); the
    # margin design (4f) computes them itself (synthesis/margins_order2.py)
    radii = False
    input_is_velocity = False
    field_label = "acceleration u(x, v = 0)"
    input_unit = "map units / time²"

    def stored_gains(self, block):
        return {"K1": block("K1").reshape(2, -1), "K2": block("K2").reshape(2, 2)}

    def gains_to_map(self, stored, frame):
        """``K1`` is a rate squared, ``K2`` a rate: ``K1 T^2``, ``K2 T`` in the frame."""
        T = frame.time
        return {"K1": stored["K1"] / (T * T), "K2": stored["K2"] / T}

    def gains(self, stored: Mapping) -> DoubleIntegratorGains:
        return DoubleIntegratorGains(np.asarray(stored["K1"], dtype=float),
                                     np.asarray(stored["K2"], dtype=float))

    def closed_loop(self, spec, gains: DoubleIntegratorGains):
        """``M = [[0, I], [-Kbar, K2]]``, ``c = (0, K1 Ybar)``."""
        K1, K2 = gains.K1, gains.K2
        m = len(spec.landmarks)
        Kbar = sum(K1[:, 2 * j:2 * j + 2] for j in range(m))
        M = np.block([[np.zeros((2, 2)), np.eye(2)], [-Kbar, K2]])
        c = np.concatenate([np.zeros(2), K1 @ spec.landmarks.ravel()])
        return M, c

    def law_input(self, gains: DoubleIntegratorGains, landmarks, x, v):
        """``u = sum_j K1_j (l_j - x) + K2 v``, summed in landmark order, ``K2 v`` last."""
        K1, K2 = gains.K1, gains.K2
        u0 = u1 = None
        for j, lj in enumerate(landmarks):
            d0, d1 = lj[0] - x[0], lj[1] - x[1]
            t0 = K1[0, 2 * j] * d0 + K1[0, 2 * j + 1] * d1
            t1 = K1[1, 2 * j] * d0 + K1[1, 2 * j + 1] * d1
            u0, u1 = (t0, t1) if u0 is None else (u0 + t0, u1 + t1)
        return (u0 + (K2[0, 0] * v[0] + K2[0, 1] * v[1]),
                u1 + (K2[1, 0] * v[0] + K2[1, 1] * v[1]))

    def velocity_set(self, dyn) -> BoxSet:
        return BoxSet.box(dyn.velocity_bound)

    def problem(self, cell, frame, design_gains, input_set, velocity_set, weights,
                **options) -> CellProblem:
        """:func:`second_order`; ``options``: ``Q`` (the certified set) and ``walls`` (5b)."""
        return second_order(cell, frame, design_gains["K_h"], design_gains["K_V"],
                            design_gains["K_vel"], input_set, velocity_set, weights, **options)

    def with_errors(self, problem, rho, delta, progress_rho=None):
        return with_errors(problem, rho, delta, progress_rho)

    def characteristic_speed(self, input_bound, velocity_bound):
        return velocity_bound

    def start_state(self, x0, v0=None):
        return np.concatenate([x0, np.asarray(v0, dtype=float)])

    def velocity_of(self, z, zdot):
        return z[self.velocity]


DOUBLE_INTEGRATOR = DoubleIntegrator()
