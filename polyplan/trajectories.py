"""The simulate stage (pure): starts, one exact trajectory each, metrics (FORMULATION 7).

Starts are the map's ``simulation.starts`` plus ``random_starts`` points drawn uniformly
in the free space (seeded; second order: with a random velocity in the velocity set when
``random_velocity``; the unicycle: with a random heading). Each trajectory follows the
switched closed loop exactly (:mod:`polyplan.simulate`); the metrics say whether it is safe
and arrives (or patrols). The unicycle's look-ahead point is that trajectory; its heading
follows it exactly (``Model.body``), and its body's clearance to the walls is reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry.decompose import Decomposition
from .handoff import entry_margin, entry_row, into_entry_set, psi_rate
from .perturb import ErrorPath, ErrorSettings, error_settings
from .planning import Plan, locate_cell
from .simulate import CellLoop, Trajectory, cell_loop, sample_segments, segment_loop, simulate
from .tolerances import START_TOL


@dataclass
class Metrics:
    reached: bool
    time: float
    path_length: float
    cells: list[int]
    follows_plan: bool  # every cell change went through that cell's exit face, as planned
    min_barrier: float  # smallest barrier value h_i seen (>= -tol: safe)
    max_input: float  # largest |u_i|
    max_speed: float  # largest |v_i| (first order: = max_input)
    laps: int = 0
    lap_period: float | None = None
    lap_distances: list[float] = field(default_factory=list)  # |p_k - p_{k-1}| on the lap face
    #: the unicycle: the smallest distance from the body disc to the walls (>= 0: safe)
    min_clearance: float | None = None


@dataclass
class Body:
    """The unicycle's body along a trajectory of its look-ahead point ``p``: the start
    ``[x, y, th]`` (axle and heading), and at every sample the heading, the axle and the
    clearance: the distance from the body disc (``robot.radius`` about the axle) to the
    map's walls and obstacles as drawn (negative: it overlaps them)."""

    start: list[float]
    th: np.ndarray  # (N,)
    axle: np.ndarray  # (N, 2)
    clearance: np.ndarray  # (N,)
    max_v: float = 0.0  # the largest |v| and |omega| at the samples
    max_omega: float = 0.0


@dataclass
class Run:
    trajectory: Trajectory
    metrics: Metrics
    t: np.ndarray  # samples for plots
    z: np.ndarray
    cell: np.ndarray
    body: Body | None = None  # the unicycle

    def __repr__(self) -> str:
        tr, m = self.trajectory, self.metrics
        return (f"Run({tr.status}: {tr.message}; cells {m.cells}, path length "
                f"{m.path_length:.6g}, min barrier {m.min_barrier:.3g}, {len(self.t)} samples)")


@dataclass
class Simulation:
    map: str
    order: int
    objective: str
    goal: list[float] | None
    input_bound: float | None
    velocity_bound: float | None
    time_limit: float
    arrival_tol: float
    lap_cell: int | None
    runs: list[Run]
    #: a robot model that is not an integrator chain (``Controllers.dynamics``: the unicycle)
    dynamics: dict | None = None
    #: simulated errors (``simulation.landmark_error`` / ``velocity_error``): what the
    #: trajectories share (``ErrorSettings.to_json``); None without errors
    errors: dict | None = None

    @property
    def failed(self) -> list[Run]:
        """Design failures: runs from certified starts that do not arrive (or patrol)."""
        return [r for r in self.runs if not r.trajectory.ok and r.trajectory.certified_start]

    @property
    def outside(self) -> list[Run]:
        """Order 2: runs whose start is outside its cell's certified set (FORMULATION 5b)."""
        return [r for r in self.runs if not r.trajectory.certified_start]


def random_points(dec: Decomposition, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniformly distributed in the union of the cells."""
    tris = []
    for c in range(len(dec.cells)):
        p = dec.cell_vertices(c)
        for k in range(1, len(p) - 1):
            tris.append((p[0], p[k], p[k + 1]))
    tris = np.array(tris)
    e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    pick = rng.choice(len(tris), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    t = tris[pick]
    return t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])


def _metrics(traj: Trajectory, loops: list[CellLoop], plan: Plan, t, z, cells,
             seg_index=None) -> Metrics:
    model = loops[0].model
    # barrier values: exact at the segment ends (closed-form models: monotone), plus the samples
    hmin = np.inf
    umax = vmax = 0.0
    for k in range(len(t)):
        spec = loops[cells[k]].spec
        h = spec.b - spec.A @ z[k, :2]
        bf = list(spec.barrier_faces)
        hmin = min(hmin, float(h[bf].min()))
        loop = loops[cells[k]] if seg_index is None else \
            segment_loop(traj.segments[seg_index[k]], loops)  # the perturbed loop under errors
        zdot = loop.field(z[k])
        umax = max(umax, float(np.abs(zdot[model.input_rows]).max()))
        vmax = max(vmax, float(np.abs(model.velocity_of(z[k], zdot)).max()))
    length = float(np.sum(np.hypot(*np.diff(z[:, :2], axis=0).T))) if len(t) > 1 else 0.0
    seq = traj.cells
    follows = all(plan.cells[a].next_cell == b for a, b in zip(seq, seq[1:], strict=False)) \
        and all(s.end in ("exit", "arrived", "time", "error") for s in traj.segments)
    laps = traj.laps
    period = None
    dists = []
    if len(laps) >= 2:
        times = [lp[0] for lp in laps]
        period = float(np.mean(np.diff(times[-3:]))) if len(times) >= 2 else None
        dists = [float(np.hypot(*(np.subtract(laps[i][1], laps[i - 1][1]))))
                 for i in range(1, len(laps))]
    return Metrics(traj.status == "arrived", traj.time, length, seq, follows, hmin, umax, vmax,
                   max(len(laps) - 1, 0), period, dists)


@dataclass(frozen=True)
class SimSettings:
    """What every trajectory of a map shares: the goal, the time limit, the arrival
    tolerance, the lap cell and how many laps a patrol must complete."""

    goal: np.ndarray | None
    time_limit: float
    arrival_tol: float
    scale: float
    lap_cell: int | None
    laps: int
    samples: int
    p1: float = 0.0  # models that hand off: the rate of the certified set's psi = hdot + p1 h (5b)
    velocity_bound: float = 0.0
    dynamics: object = None  # models with a body (the unicycle): the map's dynamics
    walls: object = None  # ... the map's free space as drawn (a shapely Polygon)
    body_radius: float = 0.0  # ... robot.radius


def sim_settings(dec: Decomposition, plan: Plan, spec, scale: float, env=None) -> SimSettings:
    """The map's simulation settings (``simulation`` section, with its defaults); ``env``
    (the map's cleaned :class:`~polyplan.geometry.polygon.Environment`) is needed by a
    model with a body (the unicycle: its clearance is measured to ``env.original``)."""
    sim, dyn = spec.simulation, spec.dynamics
    model = dyn.robot
    goal = dec.goal
    vchar = model.characteristic_speed(dyn.input_bound, dyn.velocity_bound)
    lap_cell = plan.cycle[0] if plan.cycle else None
    return SimSettings(goal, sim.time_limit or 50.0 * scale / vchar,
                       sim.arrival_tol or 1e-3 * scale, scale, lap_cell,
                       sim.laps if lap_cell is not None else 0, sim.samples,
                       psi_rate(spec.gains.K_h) if model.hands_off else 0.0,
                       dyn.velocity_bound or 0.0, *_body_settings(model, dyn, env))


def _body_settings(model, dyn, env) -> tuple:
    if not model.has_body:
        return (None, None, 0.0)
    if env is None or env.original is None:
        raise ValueError(f"the {model.name}'s simulation needs the map's environment")
    return (dyn, env.original, max(env.radius - model.erosion(dyn), 0.0))


def _clearance(walls, radius: float, points: np.ndarray) -> np.ndarray:
    """Signed distance from discs of ``radius`` about ``points`` to the walls of ``walls``
    (a Polygon): the distance of the centre to the rings minus the radius, negative when
    the centre is outside the free space."""
    import shapely

    rings = shapely.union_all([walls.exterior, *walls.interiors])
    pts = np.asarray(points, dtype=float)
    dist = shapely.distance(rings, shapely.points(pts))
    inside = shapely.contains_xy(walls, pts[:, 0], pts[:, 1]) | (dist == 0)
    return np.where(inside, dist, -dist) - radius


def simulate_start(dec: Decomposition, plan: Plan, loops: list[CellLoop], st: SimSettings,
                   x0, v0=None, start_cell: int | None = None, start=None,
                   errors=None) -> Run:
    """One exact trajectory from ``x0`` (second order: with velocity ``v0``), sampled, with
    its metrics. ``start_cell`` defaults to the lowest-id cell containing ``x0``. A model
    with a body (the unicycle): ``x0`` is its controlled point and ``start`` the
    ``simulation.starts`` entry it comes from (``[x, y, th]``). ``errors``: the
    trajectory's simulated errors (:class:`polyplan.perturb.ErrorPath`), recorded in
    ``Trajectory.errors``."""
    x0 = np.asarray(x0, dtype=float)
    c0 = locate_cell(dec, x0, 1e-9 * st.scale) if start_cell is None else start_cell
    model = loops[0].model if st.dynamics is None else st.dynamics.robot
    z0 = model.start_state(x0, v0)
    traj = simulate(loops, c0, z0, goal=st.goal, arrival_tol=st.arrival_tol,
                    time_limit=st.time_limit, scale=st.scale, lap_cell=st.lap_cell,
                    laps_wanted=st.laps, errors=errors)
    if errors is not None:
        last = traj.segments[-1] if traj.segments else None
        goal_cell = None if last is None or last.cell not in errors.settings.balls else last.cell
        traj.errors = errors.to_json(traj.time, goal_cell)
    if model.hands_off and c0 is not None:  # FORMULATION 5b: is the start in E?
        es = loops[c0].entry_set
        v = z0[model.velocity]
        psi, row = entry_margin(loops[c0].spec, x0, v, st.p1, es, loops[c0].vel_A,
                                loops[c0].vel_b)
        if psi < -START_TOL * (st.p1 * st.scale + st.velocity_bound):  # no floor: any units
            traj.certified_start = False
            traj.message = (f"start ({x0[0]:.6g}, {x0[1]:.6g}) with velocity ({v[0]:.3g}, "
                            f"{v[1]:.3g}) is outside the certified set of cell {c0} "
                            f"({entry_row(loops[c0].spec, row, es)} = {psi:.3g} < 0): not a "
                            "design failure; " + (traj.message or traj.status))
    end = traj.segments[-1].t1 if traj.segments else 0.0
    dt = max(end, 1e-12) / st.samples
    t, z, cells, seg_index = sample_segments(traj, loops, dt)
    metrics = _metrics(traj, loops, plan, t, z, cells, None if errors is None else seg_index)
    body = None
    if st.dynamics is not None:
        if start is None:
            raise ValueError(f"a simulation of the {model.name} needs its start "
                             f"[{', '.join(model.start_values)}]")
        fields = [segment_loop(s, loops).field for s in traj.segments]
        th, ax = model.body(traj.segments, fields, seg_index, z, start, st.dynamics)
        clear = _clearance(st.walls, st.body_radius, ax)
        U = np.array([fields[k](zk)[:2] for k, zk in zip(seg_index, z, strict=True)])
        v, w = model.wheels(U[:, 0], U[:, 1], th, st.dynamics)
        body = Body(list(map(float, start)), th, ax, clear, float(np.abs(v).max()),
                    float(np.abs(w).max()))
        metrics.min_clearance = float(clear.min())
        if traj.ok and metrics.min_clearance < -1e-9 * st.scale:  # the walls' round-off
            k = int(np.argmin(clear))
            traj.status = "failed"
            traj.message = (f"the body's clearance is {metrics.min_clearance:.3g} < 0 at t = "
                            f"{t[k]:.6g} (axle ({ax[k, 0]:.6g}, {ax[k, 1]:.6g}), heading "
                            f"{th[k]:.6g})")
    return Run(traj, metrics, t, z, cells, body)


def run_simulations(name: str, dec: Decomposition, plan: Plan, ctrl, spec, scale: float,
                    progress=lambda it, n, label: it, env=None) -> Simulation:
    sim, dyn = spec.simulation, spec.dynamics
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    st = sim_settings(dec, plan, spec, scale, env)
    rng = np.random.default_rng(sim.seed)
    p1 = st.p1
    model = dyn.robot
    given = [np.array(s, dtype=float) for s in sim.starts]
    starts = [model.start_point(s, dyn)[0] for s in given]  # the controlled points
    vels = [np.array(sim.start_velocity, dtype=float)] * len(starts)
    if sim.random_starts:
        pts = random_points(dec, sim.random_starts, rng)
        starts += list(pts)
        if sim.random_velocity:
            # uniform in the velocity box, then scaled into the start cell's certified set
            vb = dyn.velocity_bound
            raw = rng.uniform(-vb, vb, size=(sim.random_starts, 2))
            for x, v in zip(pts, raw, strict=True):
                cell = ctrl.cells[locate_cell(dec, x, 1e-9 * scale)]
                vin = into_entry_set(cell.spec, x, v, p1, cell.entry_set)
                # no velocity puts x in the cell's certified set: start at rest, reported as
                # outside the set (not a design failure)
                vels.append(np.zeros(2) if vin is None else vin)
        else:
            vels += [np.array(sim.start_velocity, dtype=float)] * sim.random_starts
        given += model.random_starts(pts, rng, dyn)  # the unicycle: a random heading each
    errs = map_errors(ctrl, sim, st.time_limit)
    paths = [None] * len(starts) if errs is None else \
        [ErrorPath(errs, i) for i in range(len(starts))]
    runs = [simulate_start(dec, plan, loops, st, x0, v0, start=s0, errors=ep)
            for x0, v0, s0, ep in progress(list(zip(starts, vels, given, paths, strict=True)),
                                           len(starts), "simulate")]
    return Simulation(name, dyn.order, plan.objective,
                      None if st.goal is None else st.goal.tolist(), dyn.input_bound,
                      dyn.velocity_bound, st.time_limit, st.arrival_tol, st.lap_cell, runs,
                      ctrl.dynamics, None if errs is None else errs.to_json())


def map_errors(ctrl, sim, time_limit: float) -> ErrorSettings | None:
    """The simulated errors the map's ``simulation`` section asks for (None: none), with
    ``error_dwell`` defaulting to ``time_limit / 50``."""
    if not sim.with_errors:
        return None
    return error_settings(ctrl, sim.landmark_error, sim.velocity_error, sim.error_model,
                          sim.seed, sim.error_dwell or time_limit / 50.0)
