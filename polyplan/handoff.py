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

**Cells with a certified set** (:class:`~polyplan.entry_set.EntrySet`, the handoff design):
``E_j`` is the design's own polytope over ``s = (x, v)``, kept by the cell's rows except
through its exit row (checked by the certificate). The states that leave ``j`` are then

    L_j = E_j ∩ {x on e: V_j(x) = 0, moving out: n . v <= 0}

(``n`` the inward normal of the exit face), and the handoff holds when ``L_j ⊂ E_next``:
for every row ``r`` of ``E_next``, ``max over L_j of G_r . s - h_r <= tol``, one 4-variable
LP each (HiGHS). A cell without a certified set next to one with a set stands for its
``E`` above (its faces, ``W`` and ``psi`` rows), so mixed designs are checked too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from .entry_set import EntrySet
from .frame import Frame
from .geometry.polygon import fmt_point
from .poles import psi_roots
from .tolerances import CHECK_LP_OPTIONS, HANDOFF_TOL
from .vocab import EXIT


def psi_rate(K_h) -> float:
    """``p1``: the larger magnitude of the real roots of ``s^2 + k1 s + k0``."""
    return psi_roots(K_h)[0]


def describe_row(kind: str, row: int, source, rate: float | None = None) -> str:
    """One row of a certified set in words: ``psi row 13 of face 1 of cell 6, rate 0.2``
    (a carried wall without a face id: ``wall row 11 carried from cell 15``)."""
    if source is None:
        src = ""
    elif source[1] < 0:
        src = f" carried from cell {source[0]}"
    else:
        src = f" of face {source[1]} of cell {source[0]}"
    r = "" if rate is None or np.isnan(rate) else f", rate {rate:.3g}"
    return f"{kind} row {row}{src}{r}"


@dataclass(frozen=True)
class Handoff:
    """The worst entry into one barrier face's ``psi >= 0`` of the next cell, or (cells with
    certified sets) into one row ``g_r >= 0`` of the next cell's set."""

    cell: int  # the cell being left
    next_cell: int
    face: int | None  # barrier face of the next cell (None: a row of no face of it)
    value: float  # min over L_j of psi_face^next, or of g_r / |G_r| (>= -tol: holds)
    x: list[float]  # where: position on the exit face
    v: list[float]  # and velocity
    tol: float
    row: int | None = None  # certified sets: the row of the next cell's set
    kind: str | None = None  # ... its kind (face, exit, velocity, psi, wall)
    source: tuple[int, int] | None = None  # ... the (cell, face) it was written for

    @property
    def holds(self) -> bool:
        return self.value >= -self.tol

    def what(self) -> str:
        """The row of the next cell's set, in words."""
        if self.kind == "empty":
            return "no leaving state"
        if self.row is None:
            return f"psi of face {self.face}"
        return describe_row(self.kind, self.row, self.source)

    def line(self) -> str:
        if self.kind == "empty":
            return (f"handoff to cell {self.next_cell} fails: no state of the cell's certified "
                    "set lies on the exit face moving out, although the CLF says the robot gets "
                    "there: the set and the exit face disagree numerically")
        if self.row is None:  # no certified sets: the paper's design
            return (f"handoff to cell {self.next_cell} fails: leaving through its exit face at "
                    f"{fmt_point(self.x)} with velocity {fmt_point(self.v)}, the robot enters "
                    f"cell {self.next_cell} outside its certified set, too fast towards its "
                    f"face {self.face} for that distance (psi = {self.value:.3g} < 0): it may "
                    f"cross that face; the speed near {fmt_point(self.x)} must be lower: "
                    "synthesis.design: handoff (the default) limits it there, or lower "
                    "dynamics.velocity_bound")
        if not np.isfinite(self.value):
            return (f"handoff to cell {self.next_cell} fails: the states leaving through the "
                    "exit face are unbounded (the cell's certified set is not bounded)")
        return (f"handoff to cell {self.next_cell} fails: leaving through its exit face at "
                f"{fmt_point(self.x)} with velocity {fmt_point(self.v)}, the robot enters cell "
                f"{self.next_cell} outside its certified set ({self.what()} violated by "
                f"{-self.value:.3g}): the next cell's set does not hold that state (a smaller "
                f"speed near {fmt_point(self.x)} would be: lower dynamics.velocity_bound or "
                "gains.K_V)")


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


def psi_entry_set(spec, W_A, W_b, p1: float, leaving: bool) -> EntrySet:
    """The set ``E`` of a cell without a certified set, as rows over ``s = (x, v)``:
    ``h_i >= 0`` and ``psi_i >= 0`` for its barrier faces; for the cell being left also the
    whole cell (its exit face) and the velocity set (``L_j`` of the module docstring)."""
    G, h, kind, src = [], [], [], []
    faces = range(len(spec.A)) if leaving else spec.barrier_faces
    for i in faces:
        a, b = spec.A[i], float(spec.b[i])
        G.append([a[0], a[1], 0.0, 0.0])
        h.append(b)
        kind.append("exit" if i == spec.exit_face and spec.mode == EXIT else "face")
        src.append((spec.id, int(i)))
    if leaving:
        for a, b in zip(W_A, W_b, strict=True):
            G.append([0.0, 0.0, a[0], a[1]])
            h.append(float(b))
            kind.append("velocity")
            src.append(None)
    for i in spec.barrier_faces:  # psi_i = -a.v + p1 (b - a.x) >= 0
        a, b = spec.A[i], float(spec.b[i])
        G.append([p1 * a[0], p1 * a[1], a[0], a[1]])
        h.append(p1 * b)
        kind.append("psi")
        src.append((spec.id, int(i)))
    rate = np.array([np.nan if k == "exit" else 0.0 for k in kind])  # rates: not used here
    return EntrySet(np.array(G, dtype=float).reshape(-1, 4), np.array(h, dtype=float), rate,
                    tuple(kind), tuple(src))


def _set_handoffs(spec, E, nxt, E_next, vmax: float) -> list[Handoff]:
    """``max over L = E ∩ {V = 0, n . v <= 0} of G_r . s - h_r`` for every row ``r`` of
    ``E_next`` (unit rows; both sets in the nondimensional frame of the cell being left,
    :mod:`polyplan.frame`; the values reported in map units)."""
    frame = Frame.of(spec.vertices)
    o, u = frame.origin, frame.unit
    loc = spec.in_frame(frame)
    vmax = vmax * frame.inverse
    G, h = E.in_frame(frame)
    Gn, hn = E_next.in_frame(frame)
    n = loc.n
    A_ub = np.vstack([G, [[0.0, 0.0, n[0], n[1]]]])  # moving out: Vdot = n . v <= 0
    b_ub = np.concatenate([h, [0.0]])
    A_eq = np.array([[n[0], n[1], 0.0, 0.0]])  # on the exit face: V = n . x + v0 = 0
    b_eq = np.array([-loc.v0])
    res = []
    for r in range(len(hn)):
        norm = float(np.linalg.norm(Gn[r]))
        if norm <= 1e-300:
            continue
        g, hr = Gn[r] / norm, hn[r] / norm
        lp = linprog(-g, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
                     bounds=[(None, None)] * 4, method="highs", options=CHECK_LP_OPTIONS)
        if lp.status == 2:
            # L_j empty: the exit face is never reached moving out. With kept rows and a
            # strict ECLF that cannot happen exactly, so it is a numerical inconsistency of
            # the set (an exit row a hair inside the face): not a handoff that holds
            return [Handoff(spec.id, nxt.id, None, float("-inf"), o.tolist(), [0.0, 0.0], 0.0,
                            None, "empty", None)]
        src = E_next.source[r]
        face = src[1] if src is not None and src[0] == nxt.id and src[1] >= 0 else None
        if lp.status == 3:  # unbounded (the certificate of the cell says why)
            res.append(Handoff(spec.id, nxt.id, face, float("-inf"), o.tolist(), [0.0, 0.0],
                               0.0, r, E_next.kind[r], src))
            continue
        if lp.status != 0:
            raise RuntimeError(f"cell {spec.id}: handoff LP failed ({lp.message})")
        z = lp.x
        value = float(hr - g @ z)  # min over L of g_r / |G_r|
        tol = float(HANDOFF_TOL * (abs(hr) + np.abs(g) @ np.abs(z) + vmax))
        zm = frame.point_to_map(z)
        res.append(Handoff(spec.id, nxt.id, face, value * u, zm[:2].tolist(), zm[2:].tolist(),
                           tol * u, r, E_next.kind[r], src))
    return res


def check_handoffs(ctrl, skip: set[int] | None = None) -> dict[int, list[Handoff]]:
    """Every exit cell's handoffs to its next cell, keyed by the cell left (models that hand
    off; none for the others). ``skip``: cells not to evaluate, neither as the cell left
    nor as the next cell (a deformation made them invalid)."""
    skip = skip or set()
    if not ctrl.model.hands_off:
        return {}
    p1 = psi_rate(ctrl.gains["K_h"])
    vel = ctrl.velocity_set
    vmax = float(np.abs(vel.vertices).max())
    by_id = {c.spec.id: c for c in ctrl.cells}
    out: dict[int, list[Handoff]] = {}
    for c in ctrl.cells:
        s = c.spec
        if s.mode != EXIT or s.next_cell is None or s.id in skip or s.next_cell in skip:
            continue
        nc = by_id[s.next_cell]
        nxt = nc.spec
        E, E_next = getattr(c, "entry_set", None), getattr(nc, "entry_set", None)
        if E is not None or E_next is not None:
            E = E if E is not None else psi_entry_set(s, vel.A, vel.b, p1, leaving=True)
            E_next = E_next if E_next is not None else \
                psi_entry_set(nxt, vel.A, vel.b, p1, leaving=False)
            out[s.id] = _set_handoffs(s, E, nxt, E_next, vmax)
            continue
        # in the nondimensional frame of the cell left (polyplan.frame), reported in map units
        frame = Frame.of(s.vertices)
        u, f = frame.unit, frame.inverse
        ls, ln = s.in_frame(frame), nxt.in_frame(frame)
        p, q, A_ub, b_ub, bounds = entry_states(ls, vel.A, vel.b * f, p1)
        diam = float(np.max(np.ptp(ls.vertices, axis=0)))
        tol = float(HANDOFF_TOL * (vmax * f + p1 * diam)) * u
        res = []
        for i in nxt.barrier_faces:
            a, b = ln.A[i], ln.b[i]
            # psi_i^next(s, v) = -a.v + p1 (b - a.p) - p1 s a.(q - p)
            c_obj = np.array([-p1 * float(a @ (q - p)), -a[0], -a[1]])
            const = p1 * float(b - a @ p)
            lp = linprog(c_obj, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs",
                         options=CHECK_LP_OPTIONS)
            if lp.status == 2:  # L_j empty: nothing can leave this way
                continue
            if lp.status != 0:
                raise RuntimeError(f"cell {s.id}: handoff LP failed ({lp.message})")
            sv = lp.x
            x = frame.point_to_map(p + sv[0] * (q - p))
            res.append(Handoff(s.id, nxt.id, i, float(lp.fun + const) * u, x.tolist(),
                               (sv[1:] * u).tolist(), tol))
        out[s.id] = res
    return out


def entry_margin(spec, x, v, p1: float, entry_set: EntrySet | None = None,
                 vel_A=None, vel_b=None) -> tuple[float, int | None]:
    """``min_i psi_i(x, v)`` over the cell's barrier faces and the face reaching it: the
    state ``(x, v)`` (x in the cell) is in the certified set ``E`` iff it is ``>= 0``. With
    the cell's certified set ``entry_set``: ``min_r g_r / |G_r|`` over its rows and the row
    reaching it (:meth:`EntrySet.margin`)."""
    if entry_set is not None:
        return entry_set.margin(x, v)
    x, v = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
    faces = list(spec.barrier_faces)
    psi = [-(spec.A[i] @ v) + p1 * (spec.b[i] - spec.A[i] @ x) for i in faces]
    if vel_A is not None:  # and v in the velocity set W: row j as -(j + 1)
        for j, (a, b) in enumerate(zip(vel_A, vel_b, strict=True)):
            psi.append(float(b - a @ v))
            faces.append(-(j + 1))
    j = int(np.argmin(psi))
    return float(psi[j]), faces[j]


def entry_row(spec, row: int | None, entry_set: EntrySet | None = None) -> str:
    """The row :func:`entry_margin` returned, in words."""
    if entry_set is None:
        return f"psi of face {row}" if row is None or row >= 0 else f"velocity row {-row - 1}"
    return describe_row(entry_set.kind[row], row, entry_set.source[row])


def into_entry_set(spec, x, v, p1: float, entry_set: EntrySet | None = None
                   ) -> np.ndarray | None:
    """``v`` scaled by the largest ``s`` in [0, 1] with ``(x, s v)`` in ``E`` (``psi`` is
    affine in ``v`` and ``psi(x, 0) = p1 h(x) >= 0``, so ``s = 0`` always qualifies). With
    the cell's certified set ``entry_set``: :meth:`EntrySet.velocity_into`, None when no
    velocity puts ``x`` in the set (the position is outside the set's positions)."""
    if entry_set is not None:
        return entry_set.velocity_into(x, v)
    v = np.asarray(v, dtype=float)
    s = 1.0
    for i in spec.barrier_faces:
        a = spec.A[i]
        h = float(spec.b[i] - a @ x)
        av = float(a @ v)
        if av > 0:
            s = min(s, max(p1 * h, 0.0) / av)
    return s * v
