"""Certificates (FORMULATION 5) and pole checks (FORMULATION 6).

The certificate evaluates every constraint of FORMULATION 4, with its slack set to zero,
at every vertex of the cell (first order) or of cell x velocity box (second order),
straight from the formulas for ``u``, ``V`` and ``h_i``. A second-order cell that carries a
certified state set ``E`` (:class:`~polyplan.entry_set.EntrySet`, FORMULATION 5b) is
evaluated at the vertices of ``E`` instead (:mod:`polyplan.polytope`), with one more row
per kept row of ``E`` (``gdot_r + c_r g_r >= 0``: the family ``invariance``), and ``E`` is
checked to lie in the cell and the velocity set (LPs). It shares no code with the LP:
it is what says "certified", for synthesized, stored or deformed controllers alike.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from .cellspec import CellSpec
from .errors import ConfigError
from .frame import Frame, unit_of
from .gcpause import freeze_inherited, paused
from .geometry.polygon import fmt_point
from .handoff import describe_row
from .models import DOUBLE_INTEGRATOR, SINGLE_INTEGRATOR, UNICYCLE
from .poles import (  # noqa: F401 - the gain-pole rules, also used from here
    check_gains,
    fmt_poles,
    gain_poles,
    real_pole_alternative,
    transversal_matrix,
    transversal_poles,
)
from .polytope import vertices as polytope_vertices
from .structure import structure_failures  # noqa: F401 - the check stage's, also from here
from .tolerances import CHECK_LP_OPTIONS, EQUILIBRIUM_TOL, EXIT_ROW_TOL, GEOM_TOL, cert_tol
from .vocab import EXIT, GOAL, MARGIN

# ----------------------------------------------------------------------- poles (6)


def closed_loop_poles(A: np.ndarray) -> np.ndarray:
    import control  # imports matplotlib: only where closed-loop poles are checked

    n = A.shape[0]
    sys = control.ss(A, np.zeros((n, 1)), np.eye(n), np.zeros((n, 1)))
    return np.sort_complex(np.asarray(sys.poles(), dtype=complex))


# ------------------------------------------------------------------ certificate (5)


@dataclass
class Margin:
    family: str  # progress | clf | barrier | input | velocity | invariance
    index: int | None  # face (barrier) or row (input, velocity, invariance: row of E)
    margin: float  # -(max over vertices of the constraint value), slack = 0
    vertex: list[float]  # where the worst value is reached (x, or x then v)
    tol: float
    sensitivity: float = 0.0  # growth of the constraint per unit landmark error (inf-norm)
    velocity_sensitivity: float = 0.0  # growth per unit velocity error (inf-norm): ||w||_1
    detail: str = ""  # what the row is, when its name does not say (invariance rows)

    def robust_margin(self, rho: float, delta: float) -> float:
        """The margin under the worst landmark errors of radius ``rho`` and velocity error of
        radius ``delta`` (FORMULATION 4d): the constraint is affine in both errors."""
        return self.margin - rho * self.sensitivity - delta * self.velocity_sensitivity

    @property
    def holds(self) -> bool:
        return self.margin >= -self.tol

    @property
    def measurement_margin(self) -> float:
        """Largest r such that the constraint still holds for every landmark measurement
        error |delta y_j|_inf <= r: the margin divided by the dual norm of its dependence
        on the landmarks (the constraint is affine in them)."""
        if self.margin <= 0:
            return 0.0
        return self.margin / self.sensitivity if self.sensitivity > 0 else float("inf")

    @property
    def name(self) -> str:
        return self.family if self.index is None else f"{self.family}[{self.index}]"


@dataclass
class Certificate:
    cell: int
    mode: str
    margins: list[Margin]
    poles: np.ndarray  # closed loop of the cell (FORMULATION 6)
    equilibrium: list[float] | None  # closed-loop equilibrium position (goal cells)
    failures: list[str] = field(default_factory=list)
    rho: float = 0.0  # the design's landmark-error radius the certificate also covers (4d)
    delta: float = 0.0  # the design's velocity-error radius
    handoff_failure: str | None = None  # order 2: the worst failed handoff (also in failures)
    region: bool = False  # a goal region's (FORMULATION 4e): never split by refinement

    @property
    def rows_certified(self) -> bool:
        """The cell's own rows hold (order 2: for states that enter it in its set E),
        whatever its handoff to the next cell."""
        return all(f == self.handoff_failure for f in self.failures)

    @property
    def robust_margin(self) -> float | None:
        """The smallest margin under the worst errors at the design radii (None if the
        certificate covers no errors)."""
        if self.rho == 0 and self.delta == 0:
            return None
        return min(m.robust_margin(self.rho, self.delta) for m in self.margins)

    @property
    def certified(self) -> bool:
        return not self.failures

    def worst(self, family: str) -> float | None:
        ms = [m.margin for m in self.margins if m.family == family]
        return min(ms) if ms else None

    def worsts(self) -> dict[str, float]:
        """:meth:`worst` of every family that has a margin, in one pass over the margins (the
        check's JSON and summary read five families of every cell): the same values,
        ``min``'s first smallest included."""
        out: dict[str, float] = {}
        for m in self.margins:
            w = out.get(m.family)
            if w is None or m.margin < w:
                out[m.family] = m.margin
        return out

    @property
    def measurement_margin(self) -> float:
        """The smallest landmark error that can break one of this cell's constraints. In a
        goal cell the progress and CLF margins are zero at the goal by construction (the
        field vanishes there whatever the errors), so they are left out."""
        ms = [m for m in self.margins
              if not (self.mode == GOAL and m.family in ("progress", "clf"))]
        if not ms:
            return float("inf")
        if self.delta == 0:
            return min(m.measurement_margin for m in ms)
        # at the design's velocity error: (margin - delta ||w||_1) / sensitivity
        return min(dataclasses.replace(m, margin=m.margin - self.delta * m.velocity_sensitivity)
                   .measurement_margin for m in ms)


def _margin(family, index, values, mags, points, sensitivity=0.0, frame: Frame | None = None,
            velocity_sensitivity=0.0, detail="") -> Margin:
    """The margin of one constraint from its values and its terms' magnitudes ``mags`` at
    the ``points``, all in the cell's ``frame``; the margin, its tolerance and the vertex are
    reported in map units."""
    frame = frame or Frame(np.zeros(2))
    j = int(np.argmax(values))
    u = frame.unit
    tol = cert_tol(float(np.max(mags))) * u
    where = frame.point_to_map(points[j])
    return Margin(family, index, float(-values[j] * u), where.tolist(), tol, float(sensitivity),
                  float(velocity_sensitivity), detail)


def _margins(family: list, index: list, values: np.ndarray, mags: np.ndarray, points, sensitivity,
             frame: Frame, velocity_sensitivity) -> list[Margin]:
    """:func:`_margin` of every row ``k`` of ``values`` and ``mags`` (K, number of points) at
    once."""
    j = np.argmax(values, axis=1)
    rows = np.arange(len(values))
    u = frame.unit
    worst = -values[rows, j] * u
    tols = cert_tol(np.max(mags, axis=1)) * u
    where = frame.point_to_map(np.array(points, dtype=float)[j])
    return [Margin(f, i, float(m), w, float(t), float(sv), float(vs))
            for f, i, m, w, t, sv, vs in zip(family, index, worst, where.tolist(), tols,
                                             sensitivity, velocity_sensitivity, strict=True)]


def _local(cell: CellSpec) -> tuple[CellSpec, Frame]:
    """The cell in its nondimensional frame (:mod:`polyplan.frame`: centred on the mean of
    its vertices, lengths in units of its diameter): the constraint values and the
    round-off tolerances built from their terms do not depend on the map's units or
    origin."""
    frame = Frame.of(cell.vertices)
    return cell.in_frame(frame), frame


def _finish(cert: Certificate, cell: CellSpec, strict_family: str,
            practical: bool = False) -> Certificate:
    for m in cert.margins:
        if not m.holds:
            cert.failures.append(_violated(m))
    if cert.rho > 0 or cert.delta > 0:
        for m in cert.margins:
            r = m.robust_margin(cert.rho, cert.delta)
            if m.holds and r < -m.tol:
                cert.failures.append(
                    f"{m.name} is violated by {-r:.3g} at {fmt_point(m.vertex[:2])} under the "
                    f"design's errors (landmark {cert.rho:.3g}, velocity {cert.delta:.3g})")
    if cell.mode == EXIT:
        what = "progress towards the exit" if strict_family == "progress" else "the CLF decrease"
        m = min((m for m in cert.margins if m.family == strict_family), key=lambda m: m.margin)
        robust = m.robust_margin(cert.rho, cert.delta)
        if m.holds and m.margin <= m.tol:
            cert.failures.append(
                f"{what} has no strict margin (margin {m.margin:.3g} at {fmt_point(m.vertex[:2])}): "
                "the exit face may never be reached")
        elif (cert.rho > 0 or cert.delta > 0) and robust >= -m.tol and robust <= m.tol:
            cert.failures.append(
                f"{what} has no strict margin under the design's errors (margin {robust:.3g} at "
                f"{fmt_point(m.vertex[:2])}): with the worst errors of the design radii the exit "
                "face may never be reached; use a margin_fraction below 1")
    else:
        if np.any(cert.poles.real >= 0):
            cert.failures.append(f"the closed loop is not Hurwitz: poles {fmt_poles(cert.poles)}")
        arrival = [m for m in cert.margins if m.family == "arrival"]
        if arrival and (cert.rho > 0 or cert.delta > 0):  # a goal region (4e): room in it
            m = min(arrival, key=lambda m: m.robust_margin(cert.rho, cert.delta))
            r = m.robust_margin(cert.rho, cert.delta)
            if -m.tol <= r <= m.tol:
                cert.failures.append(
                    f"the certified ball touches the goal region's face {m.index} (margin "
                    f"{r:.3g}): no room at the design radii; use a margin_fraction below 1")
        if practical:  # the caller judges where the equilibrium is
            return cert
        g = cell.goal
        if g is None:  # a stored goal cell with neither a goal vertex nor a goal
            cert.failures.append("the goal cell has no goal (no goal vertex, no goal point)")
            return cert
        diam = float(np.max(np.ptp(cell.vertices, axis=0)))
        if cert.equilibrium is None or not np.all(np.isfinite(cert.equilibrium)):
            cert.failures.append("the closed loop has no unique equilibrium")
        elif np.hypot(*(np.asarray(cert.equilibrium) - g)) > EQUILIBRIUM_TOL * diam:
            cert.failures.append(f"the equilibrium {fmt_point(cert.equilibrium)} is not at the goal "
                                 f"{fmt_point(g)}")
    return cert


def _violated(m: Margin) -> str:
    if not m.detail:
        return f"{m.name} is violated by {-m.margin:.3g} at {fmt_point(m.vertex[:2])}"
    return (f"{m.name} ({m.detail}) is violated by {-m.margin:.3g} at "
            f"{fmt_point(m.vertex[:2])} with velocity {fmt_point(m.vertex[2:])}")


def _drop_goal(cell: CellSpec, X: np.ndarray, practical: bool,
               tol: float = 0.0) -> np.ndarray | None:
    """Rows of the evaluation points that sit at the goal vertex (practical goal check;
    within ``tol``: the vertices of a certified set are computed)."""
    if not practical or cell.mode != GOAL or cell.is_region:
        return None
    return np.all(np.abs(X - cell.vertices[cell.goal_vertex]) <= tol, axis=1)


def _through_goal(cell: CellSpec) -> tuple[int, int]:
    """The two faces through the goal vertex: their barriers are tight at g by construction."""
    g = cell.goal_vertex
    return ((g - 1) % len(cell.vertices), g)


def _mask(values: np.ndarray, drop: np.ndarray | None, cell: CellSpec | None = None,
          face: int | None = None) -> np.ndarray:
    """``values`` without the points in ``drop``, for the barrier rows of the two faces
    through the goal only (every other row must still hold at the goal)."""
    if drop is None or cell is None or face not in _through_goal(cell):
        return values
    return np.where(drop, -np.inf, values)


def certify_first_order(cell: CellSpec, k, K_h, K_V, input_A, input_b, rho: float = 0.0,
                        delta: float = 0.0, practical: bool = False) -> Certificate:
    """FORMULATION 5 for ``xdot = u``, ``u(x) = Y k - (1^T k) x``, at the cell's vertices;
    with ``rho``/``delta`` > 0 also under the worst landmark/velocity errors of those radii
    (4d: a row with direction ``w`` grows by ``||w||_1 (rho ||k||_1 + delta)``).

    ``practical`` (deformed goal cells, whose equilibrium cannot stay exactly at a moved
    goal): the barrier and input rows at every vertex but the goal, and a Hurwitz closed
    loop; the caller judges where the equilibrium went."""
    k = np.asarray(k, dtype=float)
    (c_h,), (c_V,) = K_h, K_V
    glob = cell
    cell, frame = _local(cell)
    input_b = np.asarray(input_b, dtype=float) * frame.inverse  # speeds in the frame
    P = cell.vertices  # (d, 2)
    Yk = cell.landmarks.T @ k
    sk = float(k.sum())
    U = Yk[None, :] - sk * P  # u at each vertex
    Umag = np.abs(cell.landmarks.T)[None] @ np.abs(k) + abs(sk) * np.abs(P)
    V = P @ cell.n + cell.v0
    nu = U @ cell.n
    k1 = float(np.abs(k).sum())  # max over |delta_j|_inf <= 1 of w . sum_j k_j delta_j: k1 ||w||_1
    drop = _drop_goal(cell, P, practical)
    umag = Umag.sum(1)
    family, index, rows = [], [], []  # rows: (direction w, values, magnitudes) at the vertices
    if cell.is_region:  # 4e: the rate 1^T k >= c_V; no error reaches it
        ones = np.ones(len(P))
        family.append("clf")
        index.append(None)
        rows.append((np.zeros(2), (c_V - sk) * ones, (abs(c_V) + np.abs(k).sum()) * ones))
    elif drop is None:
        family += ["progress", "clf"]
        index += [None, None]
        rows += [(cell.n, nu, umag), (cell.n, nu + c_V * V, umag + c_V * np.abs(V))]
    bf = list(cell.barrier_faces)
    if bf:
        Ab = cell.A[bf]
        PA = np.matmul(P[None], Ab[:, :, None])[:, :, 0]  # (nb, d): P @ a, face by face
        H = cell.b[bf][:, None] - PA
        UA = np.matmul(U[None], Ab[:, :, None])[:, :, 0]
        for r, i in enumerate(bf):
            family.append("barrier")
            index.append(i)
            rows.append((Ab[r], _mask(UA[r] - c_h * H[r], drop, cell, i),
                         umag + c_h * np.abs(H[r])))
    for r, (a, bu) in enumerate(zip(input_A, input_b, strict=True)):
        family.append("input")
        index.append(r)
        rows.append((a, U @ a - bu, umag + abs(bu)))
    Wr = np.array([w for w, _, _ in rows], dtype=float).reshape(-1, 2)
    w1 = np.abs(Wr).sum(axis=1)  # ||w||_1: a unit velocity error's worst effect
    margins = _margins(family, index, np.array([v for _, v, _ in rows]).reshape(len(rows), -1),
                       np.array([m for _, _, m in rows]).reshape(len(rows), -1), P, k1 * w1,
                       frame, w1)
    A_cl = -sk * np.eye(2)
    eq = frame.point_to_map(Yk / sk).tolist() if abs(sk) > 1e-300 else None
    if cell.is_region and sk > 0:
        margins += _arrival_margins(cell, Yk / sk, sk, k1, frame)
    cert = Certificate(cell.id, cell.mode, margins, closed_loop_poles(A_cl),
                       eq if cell.mode == GOAL else None, rho=float(rho), delta=float(delta),
                       region=cell.is_region)
    return _finish(cert, glob, "progress", drop is not None or (practical and cell.is_region))


def _arrival_margins(cell: CellSpec, eq: np.ndarray, rate: float, k1: float,
                     frame: Frame) -> list[Margin]:
    """A goal region's arrival claim (FORMULATION 4e), one row per face ``i``: the inf-norm
    box about the goal that holds the equilibrium ``eq`` and, under errors ``(rho, delta)``,
    every state the trajectory settles to (``xdot = rate (eq - x) + e``, ``||e||_inf <=
    k1 rho + delta``: each coordinate settles within ``(k1 rho + delta) / rate`` of ``eq``)
    lies in the region: ``h_i(g) - ||a_i||_1 (||eq - g||_inf + (k1 rho + delta) / rate)
    >= 0``. Its margin is the value at no error; ``robust_margin`` subtracts the errors'
    part, as for every row."""
    g = cell.goal_point
    off = float(np.max(np.abs(eq - g)))
    out = []
    for i in range(len(cell.vertices)):
        a = cell.A[i]
        w1 = float(np.abs(a).sum())
        h = float(cell.b[i] - a @ g)
        values = np.array([[w1 * off - h]])
        mags = np.array([[abs(cell.b[i]) + w1 * (float(np.abs(g).max()) + abs(off))]])
        out += _margins(["arrival"], [i], values, mags, g[None], [w1 * k1 / rate], frame,
                        [w1 / rate])
    return out


def _plain(x, shape: tuple[int, ...]) -> bool:
    """A C-contiguous float64 array of ``shape``: the layout the stacked evaluator copies to
    (another layout could make numpy call BLAS differently, and round differently)."""
    return isinstance(x, np.ndarray) and x.dtype == np.float64 and x.shape == shape \
        and x.flags.c_contiguous


def stackable_first_order(cell: CellSpec, k: np.ndarray) -> tuple | None:
    """The group key of a cell for :func:`certify_first_order_many` (vertices, landmarks and
    barrier faces counted), or None when its arrays are not laid out as the stacked
    evaluator assumes (then :func:`certify_first_order` evaluates it)."""
    d, m = len(cell.vertices), len(cell.landmarks)
    if cell.is_region:  # its own rows (FORMULATION 4e): certify_first_order
        return None
    if not (_plain(cell.vertices, (d, 2)) and _plain(cell.A, (d, 2)) and _plain(cell.b, (d,))
            and _plain(cell.landmarks, (m, 2)) and _plain(cell.n, (2,))
            and _plain(k, (m,)) and d >= 1 and m >= 1):
        return None
    if not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) and -d <= i < d
               for i in cell.barrier_faces):
        return None  # (indexing decides what such a stored cell gives: the per-cell code's)
    return d, m, len(cell.barrier_faces)


def certify_first_order_many(cells: list[CellSpec], ks: list[np.ndarray], K_h, K_V, input_A,
                             input_b, rhos: list[float], deltas: list[float]) -> list[Certificate]:
    """:func:`certify_first_order` (not practical) of cells of one shape (one key of
    :func:`stackable_first_order`), on stacked arrays: the same certificates, number for
    number, as the cell-by-cell evaluator, in about a third of its time (the poles apart).

    Why the numbers are the same: every step is the per-cell step on a stack: elementwise
    operations round alike whatever the shape; the reductions (the mean of the vertices, the
    sums of two terms or of the gains, max, argmax) run along the same axis in the same
    order; and every product goes through ``np.matmul`` with the per-cell operands' shapes,
    strides and layout, so that numpy calls the same BLAS routine (gemv, or dot) once per
    cell, as the per-cell products do (a stacked ``(N, d, 2) @ (N, 2, 1)`` is a gemv per
    cell, like ``(d, 2) @ (2,)``). ``tests/test_certify_many.py`` compares the two, and the
    check stage's files are byte-identical either way. The poles are still python-control's,
    cell by cell, and :func:`_finish` judges every certificate as before."""
    (c_h,), (c_V,) = K_h, K_V
    N = len(cells)
    X = np.stack([c.vertices for c in cells])  # (N, d, 2)
    o = X.mean(axis=1)  # _local: the centre of the vertices, cell by cell
    unit = np.array([unit_of(x) for x in X])  # ... and the unit of each cell's frame
    f = 1.0 / unit
    P = (X - o[:, None, :]) * f[:, None, None]
    L = (np.stack([c.landmarks for c in cells]) - o[:, None, :]) * f[:, None, None]  # (N, m, 2)
    A = np.stack([c.A for c in cells])
    b = (np.stack([c.b for c in cells]) - np.matmul(A, o[:, :, None])[..., 0]) * f[:, None]
    n = np.stack([c.n for c in cells])
    v0 = (np.array([c.v0 for c in cells]) + np.matmul(n[:, None, :], o[:, :, None])[:, 0, 0]) * f
    bu = np.asarray(input_b, dtype=float)[None, :] * f[:, None]  # (N, rows): speeds in the frames
    k = np.stack(ks)  # (N, m)
    Lt = np.swapaxes(L, 1, 2)  # (N, 2, m): the layout of cell.landmarks.T
    Yk = np.matmul(Lt, k[:, :, None])[..., 0]  # (N, 2)
    sk = k.sum(axis=1)
    U = Yk[:, None, :] - sk[:, None, None] * P
    Umag = np.matmul(np.abs(Lt), np.abs(k)[:, :, None])[..., 0][:, None, :] \
        + np.abs(sk)[:, None, None] * np.abs(P)
    V = np.matmul(P, n[:, :, None])[..., 0] + v0[:, None]
    nu = np.matmul(U, n[:, :, None])[..., 0]
    k1 = np.abs(k).sum(axis=1)
    umag = Umag.sum(axis=2)  # (N, d)
    values = [nu, nu + c_V * V]
    mags = [umag, umag + c_V * np.abs(V)]
    W = [n, n]
    bf = np.array([c.barrier_faces for c in cells], dtype=int).reshape(N, len(cells[0].barrier_faces))
    if bf.shape[1]:
        rows = np.arange(N)[:, None]
        Ab = A[rows, bf]  # (N, nb, 2)
        PA = np.matmul(P[:, None], Ab[..., None])[..., 0]  # (N, nb, d): P @ a, face by face
        H = b[rows, bf][..., None] - PA
        UA = np.matmul(U[:, None], Ab[..., None])[..., 0]
        for r in range(bf.shape[1]):
            values.append(UA[:, r] - c_h * H[:, r])
            mags.append(umag + c_h * np.abs(H[:, r]))
            W.append(Ab[:, r])
    for r, a in enumerate(input_A):
        values.append(U @ a - bu[:, r, None])
        mags.append(umag + np.abs(bu[:, r, None]))
        W.append(np.broadcast_to(a, (N, 2)))
    vals = np.stack(values, axis=1)  # (N, K, d)
    mag = np.stack(mags, axis=1)
    w1 = np.abs(np.stack(W, axis=1)).sum(axis=2)  # (N, K): ||w||_1
    sens = k1[:, None] * w1
    # _margins, for every cell at once
    j = np.argmax(vals, axis=2)
    worst = -np.take_along_axis(vals, j[..., None], axis=2)[..., 0] * unit[:, None]
    tols = cert_tol(np.max(mag, axis=2)) * unit[:, None]
    # (N, K, 2), map coordinates
    where = np.take_along_axis(P, j[..., None], axis=1) * unit[:, None, None] + o[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        eq = Yk / sk[:, None] * unit[:, None] + o  # goal cells' equilibrium, where sk != 0
    family = ["progress", "clf"] + ["barrier"] * bf.shape[1] + ["input"] * len(input_b)
    out = []
    for c in range(N):
        cell = cells[c]
        index = [None, None] + bf[c].tolist() + list(range(len(input_b)))
        margins = [Margin(f, i, float(mg), w, float(t), float(sv), float(vs))
                   for f, i, mg, w, t, sv, vs in zip(family, index, worst[c], where[c].tolist(),
                                                     tols[c], sens[c], w1[c], strict=True)]
        s = float(sk[c])
        equilibrium = eq[c].tolist() if cell.mode == GOAL and abs(s) > 1e-300 else None
        cert = Certificate(cell.id, cell.mode, margins, closed_loop_poles(-s * np.eye(2)),
                           equilibrium, rho=float(rhos[c]), delta=float(deltas[c]))
        out.append(_finish(cert, cell, "progress", False))
    return out


def row_label(es, r: int) -> str:
    """``psi row 13 of face 1 of cell 6, rate 0.2``: one row of a certified set."""
    return describe_row(es.kind[r], r, es.source[r], float(es.rate[r]))




def _rate_failures(cell: CellSpec, es, h_local: np.ndarray) -> list[str]:
    """Every row of ``E`` must have a finite rate ``>= 0`` (it is kept), except the exit row
    of an exit cell, which must really be the exit face ``a_e . x <= b_e`` (the one way out
    of ``E``): checked from the numbers, not from the row's kind."""
    out = []
    for r in range(len(es.h)):
        c = es.rate[r]
        if np.isnan(c):
            g = es.G[r]
            nx = float(np.linalg.norm(g[:2]))
            if cell.mode == EXIT and nx > 0 and np.abs(g[2:]).max() <= EXIT_ROW_TOL * nx:
                e = cell.exit_face
                ok = np.abs(g[:2] / nx - cell.A[e]).max() <= EXIT_ROW_TOL \
                    and abs(h_local[r] / nx - cell.b[e]) <= EXIT_ROW_TOL * (1 + abs(cell.b[e]))
            else:
                ok = False
            if not ok:
                out.append(f"the certified set's {row_label(es, r)} has no rate but is not the "
                           "cell's exit face: the set may be left through it")
        elif not np.isfinite(c) or c < 0:
            out.append(f"the certified set's {row_label(es, r)} has a rate {c:.3g}: a kept row "
                       "needs a finite rate >= 0")
    return out


def _lp_max(c, G, h):
    """``max c . s`` over ``{G s <= h}``: ``(value, argmax)``; ``(inf, None)`` if unbounded."""
    lp = linprog(-np.asarray(c, float), A_ub=G, b_ub=h, bounds=[(None, None)] * G.shape[1],
                 method="highs", options=CHECK_LP_OPTIONS)
    if lp.status == 3:
        return float("inf"), None
    if lp.status != 0:
        raise RuntimeError(f"certified-set LP failed ({lp.message})")
    return float(-lp.fun), lp.x


def _containment_failures(cell: CellSpec, G, h, vel_A, vel_b, frame: Frame) -> list[str]:
    """``E`` must lie in the cell (every face) and in the velocity set (every row): one LP
    per row, not the kinds of ``E``'s rows (all in the cell's frame)."""
    out = []
    rows = [("face", i, np.concatenate([a, [0.0, 0.0]]), b) for i, (a, b) in
            enumerate(zip(cell.A, cell.b, strict=True))]
    rows += [("velocity", j, np.concatenate([[0.0, 0.0], a]), b) for j, (a, b) in
             enumerate(zip(vel_A, vel_b, strict=True))]
    for what, i, c, b in rows:
        val, at = _lp_max(c, G, h)
        tol = cert_tol(abs(b) + (abs(val) if np.isfinite(val) else 0.0))
        if not np.isfinite(val):
            out.append(f"the certified set E is unbounded (along {what} row {i}): "
                       "it is not inside the cell and the velocity set")
        elif val - b > tol:
            where = "the cell (face" if what == "face" else "the velocity set (row"
            at = frame.point_to_map(at)
            out.append(f"the certified set E is not inside {where} {i} exceeded by "
                       f"{frame.size_to_map(val - b):.3g} at {fmt_point(at[:2])} with velocity "
                       f"{fmt_point(at[2:])})")
    return out


def _entry_points(cell: CellSpec, es, vel_A, vel_b, frame: Frame, failures: list[str]):
    """The vertices of ``E`` (in the cell's frame, like ``cell`` and the velocity set), or
    None when ``E`` is empty, has no interior or is unbounded (``failures`` says which);
    containment and rate failures are appended too."""
    G, h = es.in_frame(frame)
    failures += _rate_failures(cell, es, h)
    enum = polytope_vertices(G, h)
    if enum.status == "empty":
        failures.append("the certified set E is empty: no state is certified")
        return None
    if enum.status == "flat":
        failures.append(f"the certified set E has no interior (Chebyshev radius "
                        f"{enum.radius:.3g}): no open set of states is certified")
        return None
    if enum.status == "unbounded":
        failures.append("the certified set E is unbounded: it is not inside the cell and the "
                        "velocity set")
        return None
    if not enum.ok:
        failures.append("the vertices of the certified set E could not be enumerated")
        return None
    failures += _containment_failures(cell, G, h, vel_A, vel_b, frame)
    return enum.points


def certify_second_order(cell: CellSpec, K1, K2, K_h, K_V, K_vel, input_A, input_b,
                         vel_A, vel_b, vel_vertices, practical: bool = False,
                         entry_set=None, rho: float = 0.0, delta: float = 0.0) -> Certificate:
    """FORMULATION 5 for ``xddot = u``, ``u = sum_j K1_j (y_j - x) + K2 v``, at the vertices
    of cell x velocity set (``practical``: as in :func:`certify_first_order`).

    With a certified set ``E`` (``entry_set``, FORMULATION 5b): at the vertices of ``E``
    instead, plus for every kept row ``r`` of ``E`` the row ``gdot_r + c_r g_r >= 0``
    (family ``invariance``, index ``r``); ``E`` must be non-empty with an interior, lie in
    the cell and the velocity set, have a rate ``>= 0`` on every row but the exit face, and
    an exit cell's ``K_V`` must have real poles (the ECLF's finite-time exit).

    With ``rho``/``delta`` > 0 (the margin design, FORMULATION 4f) every row with a u-term
    (ECLF, ECBF, velocity, input, and the psi and velocity rows of ``E``) must also hold under
    the worst landmark errors ``|delta_j|_inf <= rho`` and acceleration error
    ``|d|_inf <= delta``: its value grows by exactly ``rho sum_j ||K1_j^T w||_1 + delta
    ||w||_1`` (each margin's ``sensitivity`` and ``velocity_sensitivity``), and the ECLF
    must stay strictly negative under them; the h rows of ``E`` have no u-term."""
    K1 = np.asarray(K1, dtype=float)
    K2 = np.asarray(K2, dtype=float)
    k0, k1 = K_h
    c0, c1 = K_V
    (c_w,) = K_vel
    glob = cell
    cell, frame = _local(cell)
    f = frame.inverse  # the bounds (speeds, accelerations) in the frame
    if input_A is not None:
        input_b = np.asarray(input_b, dtype=float) * f
    vel_b = np.asarray(vel_b, dtype=float) * f
    vel_vertices = np.asarray(vel_vertices, dtype=float) * f
    m = len(cell.landmarks)
    Kbar = sum(K1[:, 2 * j:2 * j + 2] for j in range(m))
    const = K1 @ cell.landmarks.ravel()
    A_cl = np.block([[np.zeros((2, 2)), np.eye(2)], [-Kbar, K2]])
    eq = None
    if cell.mode == GOAL:
        try:
            eq = frame.point_to_map(np.linalg.solve(Kbar, const)).tolist()
        except np.linalg.LinAlgError:
            eq = None
    early: list[str] = []
    if entry_set is None:
        Xv = np.repeat(cell.vertices, len(vel_vertices), axis=0)
        Vv = np.tile(np.asarray(vel_vertices, dtype=float), (len(cell.vertices), 1))
        pts = np.hstack([Xv, Vv])
    else:
        if cell.mode == EXIT:
            try:
                check_gains({"K_V": list(K_V)})
            except ConfigError as err:
                early.append(f"{err.where}: {err.detail}")
        pts = _entry_points(cell, entry_set, vel_A, vel_b, frame, early)
        if pts is None:  # nothing to evaluate: the set itself fails
            return Certificate(cell.id, cell.mode, [], closed_loop_poles(A_cl), eq, early)
        Xv, Vv = pts[:, :2], pts[:, 2:]
    U = const[None, :] - Xv @ Kbar.T + Vv @ K2.T
    Uabs = (np.abs(K1) @ np.abs(cell.landmarks.ravel()))[None, :] + np.abs(Xv) @ np.abs(Kbar).T \
        + np.abs(Vv) @ np.abs(K2).T
    um = Uabs.sum(1)
    n = cell.n
    Vf = Xv @ n + cell.v0
    blocks = [K1[:, 2 * j:2 * j + 2] for j in range(m)]

    def sens(w):  # max over |delta_j|_inf <= 1 of w . sum_j K1_j delta_j
        return float(sum(np.abs(B.T @ w).sum() for B in blocks))

    robust = rho > 0 or delta > 0

    def vsens(w):  # max over |d|_inf <= 1 of w . d (reported when the design has errors)
        return float(np.abs(w).sum()) if robust else 0.0

    diam = float(np.max(np.ptp(cell.vertices, axis=0)))
    drop = _drop_goal(cell, Xv, practical, 0.0 if entry_set is None else GEOM_TOL * diam)
    margins = []
    if drop is None:
        margins.append(_margin("clf", None, U @ n + c1 * (Vv @ n) + c0 * Vf,
                               um + c1 * np.abs(Vv @ n) + c0 * np.abs(Vf), pts, sens(n), frame,
                               vsens(n)))
    for i in cell.barrier_faces:
        a = cell.A[i]
        h = cell.b[i] - Xv @ a
        margins.append(_margin("barrier", i, _mask(U @ a + k1 * (Vv @ a) - k0 * h, drop, cell, i),
                               um + k1 * np.abs(Vv @ a) + k0 * np.abs(h), pts, sens(a), frame,
                               vsens(a)))
    for j, (a, bw) in enumerate(zip(vel_A, vel_b, strict=True)):
        hw = bw - Vv @ a
        margins.append(_margin("velocity", j, U @ a - c_w * hw, um + c_w * np.abs(hw), pts,
                               sens(a), frame, vsens(a)))
    if input_A is not None:
        for r, (a, bu) in enumerate(zip(input_A, input_b, strict=True)):
            margins.append(_margin("input", r, U @ a - bu, um + abs(bu), pts, sens(a), frame,
                                   vsens(a)))
    if entry_set is not None:
        margins += _invariance_margins(entry_set, frame, pts, U, Uabs, sens, drop, cell, vsens)
    cert = Certificate(cell.id, cell.mode, margins, closed_loop_poles(A_cl), eq, early,
                       rho=float(rho), delta=float(delta))
    return _finish(cert, glob, "clf", drop is not None)


def _invariance_margins(es, frame: Frame, pts, U, Uabs, sens, drop, cell,
                        vsens=lambda w: 0.0) -> list[Margin]:
    """For every kept row ``g_r = h_r - G_r . s`` of ``E`` (unit-scaled): the row
    ``-(gdot_r + c_r g_r) = G_r^x . v + G_r^v . u - c_r g_r <= 0`` at the points ``pts``
    (``xdot = v``, ``vdot = u``). At a practical goal cell the points at the goal are left
    out for the rows through it (they are tight there by construction)."""
    G, h = es.in_frame(frame)
    out = []
    V = pts[:, 2:]
    for r in np.flatnonzero(es.kept):
        nr = float(np.linalg.norm(G[r]))
        if nr <= 1e-300:
            continue
        g, hr, c = G[r] / nr, h[r] / nr, float(es.rate[r])
        gval = hr - pts @ g
        val = V @ g[:2] + U @ g[2:] - c * gval
        mags = np.abs(V) @ np.abs(g[:2]) + Uabs @ np.abs(g[2:]) \
            + c * (abs(hr) + np.abs(pts) @ np.abs(g))
        if drop is not None:
            val = np.where(drop & (np.abs(gval) <= cert_tol(mags)), -np.inf, val)
        out.append(_margin("invariance", int(r), val, mags, pts, sens(g[2:]), frame,
                           vsens(g[2:]), detail=row_label(es, int(r))))
    return out


# ------------------------------------------------------------------- whole designs


@dataclass
class CheckReport:
    gain_poles: dict[str, np.ndarray]
    certificates: list[Certificate]
    statuses: list[str]  # synthesis status per cell
    handoffs: dict = field(default_factory=dict)  # order 2: cell -> [Handoff] (5b)
    #: handoff design: cell -> the speed limits its carried walls put near corners (5b)
    speed_limits: dict = field(default_factory=dict)
    #: the unicycle: its wheel limits at every u of the input box and every heading
    #: (:func:`wheel_limits`); None for other models
    wheel_limits: dict | None = None

    def __repr__(self) -> str:
        n = len(self.certificates)
        return f"CheckReport({n} cells, {n - len(self.failed)} certified)"

    @property
    def failed(self) -> list[Certificate]:
        return [c for c in self.certificates if not c.certified]


def _single_integrator(ctrl, cell, practical: bool) -> Certificate:
    g, inp = ctrl.gains, ctrl.input_set
    k = SINGLE_INTEGRATOR.gains(cell.gains).k
    return certify_first_order(cell.spec, k, g["K_h"], g["K_V"], inp.A, inp.b,
                               cell.rho_design, cell.delta_design, practical)


def _double_integrator(ctrl, cell, practical: bool) -> Certificate:
    g, inp, vel = ctrl.gains, ctrl.input_set, ctrl.velocity_set
    gains = DOUBLE_INTEGRATOR.gains(cell.gains)
    return certify_second_order(cell.spec, gains.K1, gains.K2, g["K_h"], g["K_V"], g["K_vel"],
                                None if inp is None else inp.A, None if inp is None else inp.b,
                                vel.A, vel.b, vel.vertices, practical,
                                getattr(cell, "entry_set", None), cell.rho_design,
                                cell.delta_design)


#: The certificate evaluator of each robot model (:mod:`polyplan.models`): registered here,
#: not in the model, so that the certificate shares no code with the LP.
#: The unicycle's look-ahead point ``p`` is the single integrator (FORMULATION 10): its
#: certificate is the single integrator's, and certified means safe for ``p`` (the heading
#: needs none); its input box is checked against the wheel limits by :func:`wheel_limits`.
CERTIFICATES = {SINGLE_INTEGRATOR: _single_integrator, DOUBLE_INTEGRATOR: _double_integrator,
                UNICYCLE: _single_integrator}


def _single_integrator_many(ctrl, cells: list) -> list[Certificate]:
    """:func:`_single_integrator` of every cell of ``cells`` (not practical), the cells of
    one shape stacked (:func:`certify_first_order_many`), the others one by one."""
    g, inp = ctrl.gains, ctrl.input_set
    ks = [np.asarray(SINGLE_INTEGRATOR.gains(c.gains).k, dtype=float) for c in cells]
    out: list[Certificate | None] = [None] * len(cells)
    groups: dict[tuple, list[int]] = {}
    for i, (c, k) in enumerate(zip(cells, ks, strict=True)):
        key = stackable_first_order(c.spec, k)
        if key is None:
            out[i] = _single_integrator(ctrl, c, False)
        else:
            groups.setdefault(key, []).append(i)
    for members in groups.values():
        certs = certify_first_order_many(
            [cells[i].spec for i in members], [ks[i] for i in members], g["K_h"], g["K_V"],
            inp.A, inp.b, [cells[i].rho_design for i in members],
            [cells[i].delta_design for i in members])
        for i, cert in zip(members, certs, strict=True):
            out[i] = cert
    return out


#: Models whose cells' certificates are also evaluated stacked (the same certificates as
#: their :data:`CERTIFICATES` evaluator, cell for cell): ``fn(ctrl, cells)``.
STACKED_CERTIFICATES = {SINGLE_INTEGRATOR: _single_integrator_many,
                        UNICYCLE: _single_integrator_many}


def wheel_limits(ctrl) -> dict | None:
    """The unicycle (FORMULATION 10): the largest ``|v|`` and ``|omega|`` over the stored
    input box ``|u_i| <= ub`` and every heading, written again from the formulas: ``v`` and
    ``l omega`` are the components of ``u`` rotated by ``-th``, so their largest size is the
    box's largest Euclidean norm, ``sqrt(2) ub`` at a corner; None for other models."""
    dyn = ctrl.dynamics
    if not dyn or dyn.get("model") != UNICYCLE.key:
        return None
    corners = np.asarray(ctrl.input_set.vertices, dtype=float)
    reach = float(np.hypot(corners[:, 0], corners[:, 1]).max())
    lookahead, v_max, omega_max = dyn["lookahead"], dyn["v_max"], dyn["omega_max"]
    speed, turn = reach, reach / lookahead
    holds = bool(speed - v_max <= cert_tol(v_max) and turn - omega_max <= cert_tol(omega_max))
    return {"model": UNICYCLE.key, "input_bound": float(np.abs(corners).max()),
            "lookahead": lookahead, "v_max": v_max, "omega_max": omega_max,
            "max_speed": speed, "max_turn_rate": turn, "holds": holds,
            "rule": "input_bound = min(v_max, lookahead * omega_max) / sqrt(2): at every u of "
                    "the box and every heading |v| <= sqrt(2) input_bound <= v_max and "
                    "|omega| <= sqrt(2) input_bound / lookahead <= omega_max"}


def certify_many(ctrl, cells: list) -> list[Certificate]:
    """:func:`certify_cell` (not practical) of every cell of ``cells``, in order: stacked
    where the model has a stacked evaluator."""
    many = STACKED_CERTIFICATES.get(ctrl.model)
    if many is not None:
        return many(ctrl, cells)
    return [certify_cell(ctrl, c) for c in cells]


def certify_cell(ctrl, cell, practical: bool = False) -> Certificate:
    """The certificate of one stored controller (``ctrl``: a Controllers value), covering
    the design's error radii (FORMULATION 4d), by its model's evaluator. ``practical``:
    see :func:`certify_first_order` (goal cells of deformed maps)."""
    return CERTIFICATES[ctrl.model](ctrl, cell, practical)


#: Below this many cells the check runs serially whatever ``jobs`` says.
PARALLEL_MIN_CELLS = 512

_CTRL = None  # the Controllers being checked, in a worker process


def _init_worker(ctrl) -> None:
    global _CTRL
    freeze_inherited()
    _CTRL = ctrl


def _certify_block(cells: range) -> list[Certificate]:
    with paused():
        return certify_many(_CTRL, [_CTRL.cells[i] for i in cells])


def certify_cells(ctrl, jobs: int = 1) -> list[Certificate]:
    """Every cell's certificate, on ``jobs`` processes for large maps (the same
    certificates, in cell order, whatever ``jobs`` is: each is a function of its cell).

    A model whose cells are evaluated stacked (:data:`STACKED_CERTIFICATES`: first order) is
    evaluated in this process whatever ``jobs`` is: unpickling a worker's certificates costs
    the parent about half of what computing them stacked does (6,408-cell hall: 0.25 s of
    CPU against 0.6 s), so two workers saved little on an idle machine and lost on a busy one.

    python-control is imported here, once: forked workers inherit it instead of importing it
    each (0.4 s to 1.2 s of a worker's time: it imports ``scipy.signal`` and matplotlib).
    The collector is paused while the certificates are built and unpickled
    (:mod:`polyplan.gcpause`)."""
    import control  # noqa: F401 - see closed_loop_poles

    n = len(ctrl.cells)
    with paused():
        if jobs <= 1 or n < PARALLEL_MIN_CELLS or ctrl.model in STACKED_CERTIFICATES:
            return certify_many(ctrl, list(ctrl.cells))
        from .executor import TASKS_PER_WORKER, run_tasks, split

        blocks = split(n, jobs * TASKS_PER_WORKER)
        done = run_tasks(_certify_block, blocks, jobs, _init_worker, (ctrl,), label="check",
                         who="a check worker")
        return [c for block in done for c in block]


def check_controllers(ctrl, jobs: int = 1) -> CheckReport:
    """The check stage (pure): gain poles, the certificate of every cell (on ``jobs``
    processes for large maps) and, for order 2, the handoff of every exit cell to its next
    cell (FORMULATION 5b): a cell whose leaving states may enter the next cell outside its
    certified set is not certified."""
    from .handoff import check_handoffs

    certs = certify_cells(ctrl, jobs)
    try:  # the stored gains, too, must have stable (order 2: real) transversal poles
        check_gains(ctrl.gains)
    except ConfigError as err:
        line = f"{err.where}: {err.detail}"
        for cert in certs:
            if line not in cert.failures:  # a certified set's exit cell says it already
                cert.failures.append(line)
    for cert, c in zip(certs, ctrl.cells, strict=True):
        radii = (c.rho_design, c.delta_design)
        if not all(isinstance(r, (int, float)) and np.isfinite(r) and r >= 0 for r in radii):
            cert.failures.append(f"the stored cell is inconsistent: its design radii "
                                 f"rho_design {c.rho_design}, delta_design {c.delta_design} are "
                                 "not finite numbers >= 0")
        # (not "== 0": a hand-edited NaN or negative radius skips _finish's robust rows)
        elif c.design == MARGIN and c.spec.mode == EXIT \
                and not (c.rho_design > 0 or c.delta_design > 0):
            cert.failures.append("the margin design left this exit cell no room for errors "
                                 f"(largest landmark-error radius {c.rho_max})")
        elif c.design == MARGIN and c.spec.is_region \
                and not (c.rho_design > 0 or c.delta_design > 0):  # FORMULATION 4e: room too
            cert.failures.append(
                "the margin design left the goal region no room for errors (largest "
                f"landmark-error radius {c.rho_max}): give objective.goal_radius a smaller "
                "value, lower gains.K_V or raise the input bound")
    by_cell = {cert.cell: cert for cert in certs}
    for cid, lines in structure_failures(ctrl).items():
        by_cell[cid].failures.extend(lines)
    handoffs = check_handoffs(ctrl)
    for cert in certs:
        bad = [h for h in handoffs.get(cert.cell, []) if not h.holds]
        if bad:
            cert.handoff_failure = min(bad, key=lambda h: h.value).line()
            cert.failures.append(cert.handoff_failure)
    limits = {}
    carried = [c for c in ctrl.cells if c.entry_set is not None and c.entry_set.carried]
    if carried:  # the handoff design's walls (5b)
        from .handoff import psi_rate

        p1 = psi_rate(ctrl.gains["K_h"])
        limits = {c.spec.id: c.entry_set.speed_limits(c.spec.vertices, p1) for c in carried}
    wheels = wheel_limits(ctrl)
    if wheels is not None and not wheels["holds"]:
        line = (f"the input box gives |v| up to {wheels['max_speed']:.6g} (v_max "
                f"{wheels['v_max']:.6g}) and |omega| up to {wheels['max_turn_rate']:.6g} "
                f"(omega_max {wheels['omega_max']:.6g})")
        for cert in certs:
            cert.failures.append(line)
    return CheckReport(_control_gain_poles(ctrl.gains, certs), certs,
                       [c.status for c in ctrl.cells], handoffs, limits, wheels)


def _control_gain_poles(gains, certs) -> dict[str, np.ndarray]:
    """The gains' transversal poles (FORMULATION 6) by python-control, as the check reports
    them; validation and synthesis computed them with numpy alone (``poles.py``), and the
    two must agree (else every cell says so, and none is certified)."""
    ours = gain_poles(gains)
    out = {}
    for name, K in gains.items():
        if K is None:
            continue
        out[name] = closed_loop_poles(transversal_matrix(K))
        if not (len(out[name]) == len(ours[name]) and np.allclose(
                out[name], ours[name], rtol=0.0, atol=1e-9 * (1.0 + np.abs(ours[name]).max()))):
            line = (f"gains.{name}: python-control's transversal poles {fmt_poles(out[name])} "
                    f"differ from the ones the design checked {fmt_poles(ours[name])}")
            for cert in certs:
                cert.failures.append(line)
    return out
