"""Exact simulation of the switched closed loop (FORMULATION 7).

Inside a cell the closed loop is affine, ``zdot = M z + c`` (the robot model's
``closed_loop``, :mod:`polyplan.models`). A model whose loop is ``M = -s I`` (the single
integrator, ``z = x``, ``s = 1^T k``; ``Model.closed_form``) has a closed form, and every
face function ``h_i(t)`` is monotone, so its crossing time is a formula. Any other (the
double integrator, ``z = (x, v)``) is evaluated with the matrix exponential of the
augmented system ``w = (z, 1)``; a face crossing is the first root of ``f(t) = q . w(t)``,
found by safe stepping: from ``t_j`` a Taylor bound with a rigorous
bound on ``|f''|`` over the step gives an interval where ``f`` cannot vanish (advance
there) and, when ``f`` is decreasing, an interval by which it must have vanished. The
bracket shrinks like Newton's method onto the *first* root, so a crossing that leaves
and re-enters within a step cannot be missed. Nothing depends on a user time step; the
output sampling is only for plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import copysign, log, sqrt

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from .cellspec import CellSpec
from .entry_set import EntrySet
from .geometry.polygon import fmt_point
from .models import Model, model_for
from .tolerances import FACE_TOL, TIME_RTOL, VELOCITY_TOL
from .vocab import EXIT, GOAL

#: Zeno guard: this many cell changes within ``ZENO_WINDOW * time_limit`` is a failure.
ZENO_SWITCHES = 50
ZENO_WINDOW = 1e-9
MAX_SWITCHES = 100_000
MAX_STEPS = 200_000


@dataclass(frozen=True)
class CellLoop:
    """The closed loop of one cell: ``zdot = M z + c``, with its faces and exit."""

    spec: CellSpec
    M: np.ndarray
    c: np.ndarray
    order: int  # the robot model's (polyplan.models)
    vel_A: np.ndarray | None = None  # velocity box, models with a velocity
    vel_b: np.ndarray | None = None
    entry_set: EntrySet | None = None  # models that hand off: the cell's certified set (5b)

    @property
    def model(self) -> Model:
        return model_for(self.order)

    def field(self, z: np.ndarray) -> np.ndarray:
        return self.M @ z + self.c


def cell_loop(ctrl, cell) -> CellLoop:
    """Closed loop of a stored controller (FORMULATION 6): the model's ``(M, c)``, and the
    velocity box and certified set when the model has a velocity."""
    model = model_for(ctrl.order)
    M, c = model.closed_loop(cell.spec, model.gains(cell.gains))
    if model.velocity is None:
        return CellLoop(cell.spec, M, c, model.order)
    vel = ctrl.velocity_set
    return CellLoop(cell.spec, M, c, model.order, vel.A, vel.b, getattr(cell, "entry_set", None))


# --------------------------------------------------------------- exact propagation


class Propagator:
    """``z(t)`` of one cell from ``z0``, exactly."""

    def __init__(self, loop: CellLoop, z0: np.ndarray):
        self.loop, self.z0 = loop, np.asarray(z0, dtype=float)
        n = len(self.z0)
        Ma = np.zeros((n + 1, n + 1))
        Ma[:n, :n] = loop.M
        Ma[:n, n] = loop.c
        self.Ma = Ma
        self.w0 = np.append(self.z0, 1.0)
        self.closed_form = loop.model.closed_form  # M = -s I
        if self.closed_form:
            self.s = -loop.M[0, 0]
            self.u0 = loop.field(self.z0)
            # the equilibrium, where it is well defined (1^T k not ~0); only arrival uses it
            xs = loop.c / self.s if self.s != 0.0 else None
            ok = xs is not None and np.all(np.isfinite(xs)) and \
                np.linalg.norm(xs) < 1e9 * (1.0 + np.linalg.norm(self.z0))
            self.xstar = xs if ok else None
        else:
            # modal form w(t) = V e^{Lambda t} V^{-1} w0 when the eigenvectors are well
            # conditioned (a few microseconds per evaluation); expm otherwise
            self.modal = None
            lam, V = np.linalg.eig(Ma)
            if np.isfinite(lam).all() and np.linalg.cond(V) < 1e6:
                self.modal = (lam, V, np.linalg.solve(V, self.w0.astype(complex)))

    def phi(self, t: float) -> float:
        """``(1 - e^{-s t}) / s``, stable for ``s -> 0`` (then ``t``)."""
        if abs(self.s * t) < 1e-300:
            return t
        return -np.expm1(-self.s * t) / self.s

    def z(self, t: float) -> np.ndarray:
        if self.closed_form:
            return self.z0 + self.u0 * self.phi(t)  # = x* + (x0 - x*) e^{-s t}
        if self.modal is not None:
            lam, V, a = self.modal
            return (V @ (a * np.exp(lam * t))).real[:-1]
        return (expm(self.Ma * t) @ self.w0)[:-1]

    def w(self, t: float) -> np.ndarray:
        return np.append(self.z(t), 1.0)


def _lognorm(A: np.ndarray) -> float:
    """Largest eigenvalue of the symmetric part: ``|e^{A t}| <= e^{mu t}`` (2-norm)."""
    return float(np.linalg.eigvalsh(0.5 * (A + A.T)).max())


def _first_root_quadratic(a: float, b: float, c: float) -> float | None:
    """Smallest positive root of ``a + b t + c t^2 / 2`` (or None). The roots are formed
    without cancellation (``q = -(b + sign(b) sqrt(disc)) / 2``; roots ``a / q`` and
    ``2 q / c``): the small root matters most, as the time to a nearby crossing."""
    if c == 0.0:
        return -a / b if b < 0 else None
    disc = b * b - 2.0 * c * a
    if disc < 0:
        return None
    q = -0.5 * (b + copysign(sqrt(disc), b))
    roots = []
    if q != 0.0:
        roots += [a / q, 2.0 * q / c]
    else:  # b = 0 and disc = 0: a = 0, double root at 0
        roots += [0.0]
    pos = [r for r in roots if r > 0]
    return min(pos) if pos else None


def _first_roots(a, b, c) -> np.ndarray:
    """Row-wise smallest positive root of ``a + b t + c t^2 / 2`` (inf where none); plain
    floats, since numpy is slower than Python on arrays this small."""
    out = []
    for ai, bi, ci in zip(a.tolist(), b.tolist(), c.tolist(), strict=True):
        r = _first_root_quadratic(ai, bi, ci)
        out.append(np.inf if r is None else r)
    return np.array(out)


def first_crossing_linear(prop: Propagator, Q: np.ndarray, level: np.ndarray, horizon: float,
                          scale_t: float) -> tuple[float, int] | None:
    """First time in ``(0, horizon]`` where some ``f_i(t) = Q[i] . w(t)`` drops below
    ``level[i]`` (second order), with the index ``i``; None if none does.

    Taylor with remainder: over a span ``S`` from ``t``, ``f(t + s)`` lies between
    ``f + f1 s + (f2 -/+ C) s^2 / 2`` (f1, f2: first and second derivatives at t), with
    ``C = S max|f3|``. Since ``f3 = q_z M^2 zdot`` and ``zdot(t + s) = e^{M s} zdot(t)``,
    ``|f3| <= |q_z M^2| e^{mu s} |zdot(t)|``: the bound depends on velocities and
    accelerations only, not on where the cell is, and stays tight when the trajectory
    grazes a face. The lower quadratic says how far ``f`` surely stays positive; the upper
    one, when it reaches zero, by when ``f`` has surely vanished.
    """
    M = prop.loop.M
    n = M.shape[0]
    QM = Q @ prop.Ma
    QzM = Q[:, :n] @ M
    nQzM2 = np.linalg.norm(QzM @ M, axis=1)
    mu = max(_lognorm(M), 0.0)
    cap = (log(2.0) / mu) if mu > 0 else horizon
    xtol = TIME_RTOL * max(scale_t, 1.0)
    t = 0.0
    span = min(cap, horizon)
    lows = highs = None
    for _ in range(MAX_STEPS):
        if t >= horizon:
            return None
        w = prop.w(t)
        f = np.maximum(Q @ w - level, 0.0)  # at the start, grazing faces sit at (or a hair below) 0
        f1 = QM @ w
        zdot = M @ w[:n] + prop.loop.c
        f2 = QzM @ zdot
        nz = float(np.linalg.norm(zdot))
        span = min(cap, horizon - t, max(4.0 * span, xtol))
        for _retry in range(4):
            C = nQzM2 * nz * np.exp(mu * span) * span
            leaving = (f <= 0.0) & (f1 < 0)  # on the level and leaving now
            lows = np.where(leaving, 0.0, _first_roots(f, f1, f2 - C))
            highs = np.where(leaving, 0.0, _first_roots(f, f1, f2 + C))
            smallest = float(lows.min())
            if smallest >= span / 8 or span <= xtol:
                break
            span = max(2.0 * smallest, xtol)  # a shorter span gives a tighter remainder
        i_high = int(np.argmin(highs))
        first_other = float(np.min(lows, initial=np.inf, where=np.arange(len(lows)) != i_high))
        if (highs[i_high] <= span and highs[i_high] - lows[i_high] <= xtol
                and highs[i_high] <= first_other + xtol):
            return _refine(prop, Q[i_high], level[i_high], t + lows[i_high], t + highs[i_high]), i_high
        step = float(lows.min())
        t += span if step >= span else max(step, xtol * 1e-3)
    raise RuntimeError(f"crossing search did not converge (t = {t}, lows = {lows}, highs = {highs})")


def _refine(prop, q, lev, a, b) -> float:
    fa = q @ prop.w(a) - lev
    fb = q @ prop.w(b) - lev
    if fa > 0 and fb < 0:
        return brentq(lambda t: q @ prop.w(t) - lev, a, b, xtol=1e-15, rtol=4 * np.finfo(float).eps)
    return b


def first_crossing_first_order(prop: Propagator, A: np.ndarray, b: np.ndarray,
                               level: np.ndarray, horizon: float) -> tuple[float, int] | None:
    """Closed form: ``h_i(t) = h_i(0) - (a_i . u_0) (1 - e^{-s t}) / s`` is monotone in t,
    so it reaches ``level_i`` at ``t = -log1p(-s r) / s`` with ``r = h_i(0) / (a_i . u_0)``
    (``t = r`` when ``s = 0``), written so that ``1^T k -> 0`` (constant fields) is exact."""
    x0, u0, s = prop.z0, prop.u0, prop.s
    best = None
    for i, (a, bi) in enumerate(zip(A, b, strict=True)):
        h0 = bi - a @ x0 - level[i]
        rate = a @ u0  # h decreases at this rate at t = 0
        t = None
        if h0 < 0 or (h0 == 0 and rate > 0):
            t = 0.0  # already beyond it, or on it and leaving
        elif h0 > 0 and rate > 0:
            r = h0 / rate
            if s == 0.0:
                t = r
            elif 1.0 - s * r > 0:
                t = -np.log1p(-s * r) / s
        if t is not None and t <= horizon and (best is None or t < best[0]):
            best = (float(t), i)
    return best


# ----------------------------------------------------------------------- trajectories


@dataclass
class Segment:
    cell: int
    t0: float
    t1: float
    z0: np.ndarray
    z1: np.ndarray
    end: str  # "exit" | "arrived" | "time" | "barrier" | "velocity" | "error" (a redraw)
    #: simulated errors (polyplan.perturb): the segment's perturbed loop (else the cell's)
    loop: CellLoop | None = field(default=None, repr=False, compare=False)


@dataclass
class Trajectory:
    start: list[float]
    start_velocity: list[float] | None
    status: str  # "arrived" | "patrolling" | "failed"
    message: str
    segments: list[Segment] = field(default_factory=list)
    time: float = 0.0  # time to the goal (arrived) or simulated time
    laps: list[tuple[float, list[float]]] = field(default_factory=list)  # (time, point)
    certified_start: bool = True  # models that hand off: the start is in its cell's set E (5b)

    #: simulated errors: the draws, their seed and the goal ball (``ErrorPath.to_json``)
    errors: dict | None = None

    @property
    def cells(self) -> list[int]:
        """The cells visited, in order (a redraw of the errors is no visit)."""
        segs = self.segments
        return [s.cell for i, s in enumerate(segs) if i == 0 or segs[i - 1].end != "error"]

    @property
    def ok(self) -> bool:
        return self.status in ("arrived", "patrolling")


def _face_rows(loop: CellLoop, n: int):
    """Face functions as rows of ``f = Q w`` (w = (z, 1)): cell faces, then velocity rows
    (models with a velocity box)."""
    s = loop.spec
    rows, names = [], []
    for i, (a, bi) in enumerate(zip(s.A, s.b, strict=True)):
        q = np.zeros(n + 1)
        q[:2] = -a
        q[n] = bi
        rows.append(q)
        names.append(("face", i))
    if loop.vel_A is not None:
        for j, (a, bj) in enumerate(zip(loop.vel_A, loop.vel_b, strict=True)):
            q = np.zeros(n + 1)
            q[loop.model.velocity] = -a
            q[n] = bj
            rows.append(q)
            names.append(("velocity", j))
    return np.array(rows), names


def segment_loop(seg: Segment, loops: list[CellLoop]) -> CellLoop:
    """The closed loop a segment followed: its perturbed one under simulated errors."""
    return loops[seg.cell] if seg.loop is None else seg.loop


def simulate(loops: list[CellLoop], start_cell: int, z0: np.ndarray, *, goal=None,
             arrival_tol: float, time_limit: float, scale: float,
             lap_cell: int | None = None, laps_wanted: int = 0, errors=None) -> Trajectory:
    """Follow the switched closed loop from ``z0`` in ``start_cell``.

    ``errors`` (a :class:`polyplan.perturb.ErrorPath`): simulated landmark and velocity
    errors. Each piece's loop is the perturbed one, a redraw ends a segment (``end`` "error")
    and the trajectory goes on in the same cell; arrival is then the entry into the goal
    cell's certified ball (the inf-norm box of radius ``ball + arrival_tol`` about the goal)."""
    model = loops[0].model
    n = model.state_dim
    traj = Trajectory(list(map(float, z0[model.position])), model.start_velocity(z0), "failed",
                      "")
    z = np.asarray(z0, dtype=float)
    cell, t = start_cell, 0.0
    entry_face = None
    switch_times: list[float] = []
    face_tol = FACE_TOL * scale
    for _ in range(MAX_SWITCHES):
        t_end, seg_loop = time_limit, None
        if errors is None:
            loop = loops[cell]
        else:
            loop, t_switch = errors.at(loops, cell, t)
            seg_loop, t_end = loop, min(time_limit, t_switch)
        spec = loop.spec
        prop = Propagator(loop, z)
        horizon = t_end - t
        # arrival in a goal cell
        t_arr = None
        if spec.mode == GOAL and goal is not None:
            if errors is None:
                t_arr = _arrival_time(prop, goal, arrival_tol, horizon)
            else:
                t_arr = _arrival_time_box(prop, goal, errors.settings.ball(cell) + arrival_tol,
                                          horizon)
        Q, names = _face_rows(loop, n)
        level = np.full(len(Q), -face_tol)
        if loop.vel_b is not None:  # velocity rows: a tolerance in velocity units
            level[len(spec.b):] = -VELOCITY_TOL * float(np.max(loop.vel_b))
        if spec.mode == EXIT:
            level[spec.exit_face] = 0.0  # the exit face is crossed at exactly h = 0
        search = horizon if t_arr is None else t_arr
        if model.closed_form:
            hit = first_crossing_first_order(prop, spec.A, spec.b, level[:len(spec.b)], search)
        else:
            hit = first_crossing_linear(prop, Q, level, search, scale_t=max(search, 1.0))
        if t_arr is not None and (hit is None or t_arr <= hit[0]):
            z1 = prop.z(t_arr)
            traj.segments.append(Segment(cell, t, t + t_arr, z, z1, "arrived", seg_loop))
            traj.status, traj.time = "arrived", t + t_arr
            traj.message = f"arrived at t = {t + t_arr:.6g}"
            return traj
        if hit is None and t_end < time_limit:  # the errors are redrawn: same cell, new loop
            z1 = prop.z(horizon)
            traj.segments.append(Segment(cell, t, t_end, z, z1, "error", seg_loop))
            t, z = t_end, z1
            continue
        if hit is None:
            z1 = prop.z(horizon)
            traj.segments.append(Segment(cell, t, time_limit, z, z1, "time", seg_loop))
            traj.time = time_limit
            if lap_cell is not None and len(traj.laps) > max(laps_wanted, 1):
                traj.status = "patrolling"
                traj.message = f"{len(traj.laps) - 1} laps by t = {time_limit:.6g}"
            else:
                traj.message = (f"did not arrive by the time limit t = {time_limit:.6g} "
                                f"(in cell {cell} at {fmt_point(z1[:2])})")
            return traj
        dt, idx = hit
        z1 = prop.z(dt)
        kind, i = names[idx]
        t1 = t + dt
        traj.time = t1
        if kind == "velocity":
            traj.segments.append(Segment(cell, t, t1, z, z1, "velocity", seg_loop))
            traj.message = (f"start {fmt_point(traj.start)}: the velocity leaves the velocity "
                            f"set (row {i}) in cell {cell} at t = {t1:.6g}, "
                            f"{fmt_point(z1[:2])}")
            return traj
        if spec.mode == EXIT and i == spec.exit_face:
            traj.segments.append(Segment(cell, t, t1, z, z1, "exit", seg_loop))
            if lap_cell is not None and cell == lap_cell:
                traj.laps.append((t1, z1[:2].tolist()))
                if laps_wanted and len(traj.laps) > laps_wanted:
                    traj.status, traj.time = "patrolling", t1
                    traj.message = f"{len(traj.laps) - 1} laps by t = {t1:.6g}"
                    return traj
            switch_times.append(t1)
            if len(switch_times) >= ZENO_SWITCHES and \
                    switch_times[-1] - switch_times[-ZENO_SWITCHES] <= ZENO_WINDOW * time_limit:
                traj.message = (f"start {fmt_point(traj.start)}: Zeno behaviour: "
                                f"{ZENO_SWITCHES} cell changes within "
                                f"{switch_times[-1] - switch_times[-ZENO_SWITCHES]:.3g} time units "
                                f"near {fmt_point(z1[:2])} (t = {t1:.6g})")
                return traj
            nxt = spec.next_cell
            entry_face = _shared_face(loops[nxt].spec, spec, i)
            cell, t, z = nxt, t1, z1
            continue
        traj.segments.append(Segment(cell, t, t1, z, z1, "barrier", seg_loop))
        what = ("turns back through the face it entered by (chattering)"
                if i == entry_face else f"crosses barrier face {i}")
        traj.message = (f"start {fmt_point(traj.start)}: in cell {cell} the trajectory {what} "
                        f"at t = {t1:.6g}, {fmt_point(z1[:2])}")
        return traj
    traj.message = f"start {fmt_point(traj.start)}: more than {MAX_SWITCHES} cell changes"
    return traj


def _shared_face(spec: CellSpec, prev: CellSpec, prev_face: int) -> int | None:
    a = prev.vertices[prev_face]
    b = prev.vertices[(prev_face + 1) % len(prev.vertices)]
    d = len(spec.vertices)
    for f in range(d):
        p, q = spec.vertices[f], spec.vertices[(f + 1) % d]
        if np.allclose(p, b) and np.allclose(q, a):
            return f
    return None


def _arrival_time(prop: Propagator, goal, tol: float, horizon: float) -> float | None:
    """First time the position is within ``tol`` of the goal."""
    g = np.asarray(goal, dtype=float)
    x0 = prop.z0[:2]
    if np.hypot(*(x0 - g)) <= tol:
        return 0.0
    if prop.closed_form:
        # x(t) = x* + d E with d = x0 - x*, E = e^{-s t} falling from 1: the distance to g is
        # tol where |e + d E|^2 = tol^2 (e = x* - g), a quadratic in E; the first entry is
        # at its larger root
        if prop.xstar is None or prop.s <= 0:
            return None
        d, e = x0 - prop.xstar, prop.xstar - g
        A2, B2, C2 = d @ d, 2.0 * (e @ d), e @ e - tol * tol
        disc = B2 * B2 - 4.0 * A2 * C2
        if A2 == 0.0 or disc < 0:
            return None
        E = (-B2 + sqrt(disc)) / (2.0 * A2)
        if not 0.0 < E <= 1.0:
            return None
        t = -log(E) / prop.s
        return t if t <= horizon else None
    # otherwise (the double integrator): zdot = (v, a) obeys zdot' = M zdot
    return _step_until_near(prop, lambda x: float(np.hypot(*(x - g))) - tol, 1e-6 * tol,
                            horizon)


def _step_until_near(prop: Propagator, distance, eps: float, horizon: float) -> float | None:
    """The double integrator's arrival search: the first time ``distance(x) <= eps``
    (``distance``: a distance to a convex goal set, which changes no faster than the speed).
    Over a span ``S`` the speed is at most ``|zdot(t)| e^{mu S}``, so from distance ``d``
    the set cannot be reached sooner than ``d / (|zdot(t)| e^{mu S})``: stepping by that
    never steps over the arrival."""
    M = prop.loop.M
    mu = max(_lognorm(M), 0.0)
    cap = (log(2.0) / mu) if mu > 0 else horizon
    t = 0.0
    for _ in range(MAX_STEPS):
        z = prop.z(t)
        d = distance(z[:2])
        if d <= eps:
            return t
        speed = float(np.linalg.norm(M @ z + prop.loop.c)) * np.exp(mu * cap)
        if speed == 0.0:
            return None
        t += min(d / speed, cap)
        if t > horizon:
            return None
    return None


def _arrival_time_box(prop: Propagator, goal, radius: float, horizon: float) -> float | None:
    """First time the position is in the box ``||x - g||_inf <= radius`` (the certified goal
    ball under simulated errors)."""
    g = np.asarray(goal, dtype=float)
    x0 = prop.z0[:2]
    if np.max(np.abs(x0 - g)) <= radius:
        return 0.0
    if prop.closed_form:
        # x(t) = x* + d E, E = e^{-s t} falling from 1: each coordinate is in the box for E in
        # an interval; the first entry is at the largest E of their intersection
        if prop.xstar is None or prop.s <= 0:
            return None
        d, e = x0 - prop.xstar, prop.xstar - g
        lo, hi = 0.0, 1.0
        for di, ei in zip(d.tolist(), e.tolist(), strict=True):
            if di == 0.0:
                if abs(ei) > radius:
                    return None
                continue
            a, b = (-radius - ei) / di, (radius - ei) / di
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        if hi <= 0.0 or lo > hi:
            return None
        t = -log(hi) / prop.s
        return t if t <= horizon else None
    # the double integrator: the speed bound of _arrival_time, with the Euclidean distance
    # to the box (a convex set: it changes no faster than the speed)
    return _step_until_near(
        prop, lambda x: float(np.linalg.norm(np.maximum(np.abs(x - g) - radius, 0.0))),
        1e-6 * radius, horizon)


def sample(traj: Trajectory, loops: list[CellLoop], dt: float):
    """Points along the trajectory every ``dt`` (plus each segment's ends), for plots and
    metrics: ``(t, z, cell)`` arrays."""
    return sample_segments(traj, loops, dt)[:3]


def sample_segments(traj: Trajectory, loops: list[CellLoop], dt: float):
    """:func:`sample`, and the index of each sample's segment in ``traj.segments``."""
    ts, zs, cs, ks = [], [], [], []
    total = traj.segments[-1].t1 if traj.segments else 0.0
    dt = max(dt, total / 1e6, 1e-300)
    for k, seg in enumerate(traj.segments):
        prop = Propagator(segment_loop(seg, loops), seg.z0)
        n = max(2, int(np.ceil((seg.t1 - seg.t0) / dt)) + 1)
        for tau in np.linspace(0.0, seg.t1 - seg.t0, n):
            ts.append(seg.t0 + tau)
            zs.append(prop.z(tau))
            cs.append(seg.cell)
            ks.append(k)
    return (np.array(ts), np.array(zs).reshape(len(ts), -1), np.array(cs, dtype=int),
            np.array(ks, dtype=int))
