"""The second-order handoff condition (FORMULATION 5b), checked exactly.

The ECBF rows ``hddot + k1 hdot + k0 h >= 0`` of a cell prove ``h >= 0`` only for states
that enter the cell inside its set ``E = {h_i >= 0, psi_i >= 0}``, with
``psi_i = hdot_i + p1 h_i`` and ``-p1, -p2`` the (real) roots of ``s^2 + k1 s + k0``.
While the robot is in cell ``j``, ``psi_i^j >= 0`` is invariant (``psidot + p2 psi >= 0``).
So the states with which it can leave ``j`` through its exit face ``e`` lie in

    L_j = {(x, v) : x on e, v in W, a_e . v >= 0, psi_i^j(x, v) >= 0 for j's barrier faces i}

and the design is sound only if ``L_j`` lies in the next cell's ``E``: ``h^next >= 0`` holds
on the shared face, and for every barrier face ``i`` of the next cell
``min over L_j of psi_i^next >= 0``. That minimum is a 3-variable LP (the position along the
face and the velocity), solved here with SciPy's HiGHS: it shares no code with synthesis.

``p1`` is the larger root magnitude (either root gives an invariant set; the larger one
gives the larger ``E``). Ids of the faces are the next cell's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from .geometry.polygon import fmt_point
from .tolerances import HANDOFF_TOL
from .vocab import EXIT


def psi_rate(K_h) -> float:
    """``p1``: the larger magnitude of the real roots of ``s^2 + k1 s + k0``."""
    k0, k1 = (float(v) for v in K_h)
    disc = k1 * k1 - 4.0 * k0
    return float(0.5 * (k1 + np.sqrt(max(disc, 0.0))))


@dataclass(frozen=True)
class Handoff:
    """The worst entry into one barrier face's ``psi >= 0`` of the next cell."""

    cell: int  # the cell being left
    next_cell: int
    face: int  # barrier face of the next cell
    value: float  # min over L_j of psi_face^next (>= -tol: holds)
    x: list[float]  # where: position on the exit face
    v: list[float]  # and velocity
    tol: float

    @property
    def holds(self) -> bool:
        return self.value >= -self.tol

    def line(self) -> str:
        return (f"handoff to cell {self.next_cell} fails: leaving through its exit face at "
                f"{fmt_point(self.x)} with velocity {fmt_point(self.v)}, the robot enters cell "
                f"{self.next_cell} outside its certified set (psi of face {self.face} = "
                f"{self.value:.3g} < 0): it may cross that face; slow down near this corner")


def entry_states(spec, W_A, W_b, p1: float):
    """The LP data of ``L_j`` in the variables ``z = (s, vx, vy)``, ``x = p + s (q - p)``:
    returns ``(p, q, A_ub, b_ub, bounds)``."""
    e = spec.exit_face
    d = len(spec.vertices)
    p, q = spec.vertices[e], spec.vertices[(e + 1) % d]
    rows, rhs = [], []
    for a, b in zip(W_A, W_b, strict=True):  # v in W
        rows.append([0.0, a[0], a[1]])
        rhs.append(b)
    ae = spec.A[e]
    rows.append([0.0, -ae[0], -ae[1]])  # moving out: a_e . v >= 0
    rhs.append(0.0)
    for i in spec.barrier_faces:  # psi_i^j = -a.v + p1 (b - a.p - s a.(q - p)) >= 0
        a = spec.A[i]
        rows.append([p1 * float(a @ (q - p)), a[0], a[1]])
        rhs.append(p1 * float(spec.b[i] - a @ p))
    return p, q, np.array(rows), np.array(rhs), [(0.0, 1.0), (None, None), (None, None)]


def check_handoffs(ctrl) -> dict[int, list[Handoff]]:
    """Every order-2 exit cell's handoffs to its next cell, keyed by the cell left."""
    if ctrl.order != 2:
        return {}
    p1 = psi_rate(ctrl.gains["K_h"])
    vel = ctrl.velocity_set
    vmax = float(np.abs(vel.vertices).max())
    by_id = {c.spec.id: c.spec for c in ctrl.cells}
    out: dict[int, list[Handoff]] = {}
    for c in ctrl.cells:
        s = c.spec
        if s.mode != EXIT or s.next_cell is None:
            continue
        nxt = by_id[s.next_cell]
        p, q, A_ub, b_ub, bounds = entry_states(s, vel.A, vel.b, p1)
        diam = float(np.max(np.ptp(s.vertices, axis=0)))
        tol = float(HANDOFF_TOL * (1.0 + vmax + p1 * diam))
        res = []
        for i in nxt.barrier_faces:
            a, b = nxt.A[i], nxt.b[i]
            # psi_i^next(s, v) = -a.v + p1 (b - a.p) - p1 s a.(q - p)
            c_obj = np.array([-p1 * float(a @ (q - p)), -a[0], -a[1]])
            const = p1 * float(b - a @ p)
            lp = linprog(c_obj, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
            if lp.status == 2:  # L_j empty: nothing can leave this way
                continue
            if lp.status != 0:
                raise RuntimeError(f"cell {s.id}: handoff LP failed ({lp.message})")
            sv = lp.x
            x = p + sv[0] * (q - p)
            res.append(Handoff(s.id, nxt.id, i, float(lp.fun + const), x.tolist(),
                               sv[1:].tolist(), tol))
        out[s.id] = res
    return out


def entry_margin(spec, x, v, p1: float) -> tuple[float, int | None]:
    """``min_i psi_i(x, v)`` over the cell's barrier faces and the face reaching it: the
    state ``(x, v)`` (x in the cell) is in the certified set ``E`` iff it is ``>= 0``."""
    x, v = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
    faces = list(spec.barrier_faces)
    psi = [-(spec.A[i] @ v) + p1 * (spec.b[i] - spec.A[i] @ x) for i in faces]
    j = int(np.argmin(psi))
    return float(psi[j]), faces[j]


def into_entry_set(spec, x, v, p1: float) -> np.ndarray:
    """``v`` scaled by the largest ``s`` in [0, 1] with ``(x, s v)`` in ``E`` (``psi`` is
    affine in ``v`` and ``psi(x, 0) = p1 h(x) >= 0``, so ``s = 0`` always qualifies)."""
    v = np.asarray(v, dtype=float)
    s = 1.0
    for i in spec.barrier_faces:
        a = spec.A[i]
        h = float(spec.b[i] - a @ x)
        av = float(a @ v)
        if av > 0:
            s = min(s, max(p1 * h, 0.0) / av)
    return s * v
