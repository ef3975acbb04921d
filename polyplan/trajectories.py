"""The simulate stage (pure): starts, one exact trajectory each, metrics (FORMULATION 7).

Starts are the map's ``simulation.starts`` plus ``random_starts`` points drawn uniformly
in the free space (seeded; second order: with a random velocity in the velocity set when
``random_velocity``). Each trajectory follows the switched closed loop exactly
(:mod:`polyplan.simulate`); the metrics say whether it is safe and arrives (or patrols).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry.decompose import Decomposition
from .handoff import entry_margin, into_entry_set, psi_rate
from .planning import Plan, locate_cell
from .simulate import CellLoop, Trajectory, cell_loop, sample, simulate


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


@dataclass
class Run:
    trajectory: Trajectory
    metrics: Metrics
    t: np.ndarray  # samples for plots
    z: np.ndarray
    cell: np.ndarray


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


def _metrics(traj: Trajectory, loops: list[CellLoop], plan: Plan, t, z, cells) -> Metrics:
    order = loops[0].order
    # barrier values: exact at the segment ends (first order: monotone), plus the samples
    hmin = np.inf
    umax = vmax = 0.0
    for k in range(len(t)):
        spec = loops[cells[k]].spec
        h = spec.b - spec.A @ z[k, :2]
        bf = list(spec.barrier_faces)
        hmin = min(hmin, float(h[bf].min()))
        u = loops[cells[k]].field(z[k])[-2:]
        umax = max(umax, float(np.abs(u).max()))
        vmax = max(vmax, float(np.abs(z[k, 2:]).max()) if order == 2 else float(np.abs(u).max()))
    length = float(np.sum(np.hypot(*np.diff(z[:, :2], axis=0).T))) if len(t) > 1 else 0.0
    seq = traj.cells
    follows = all(plan.cells[a].next_cell == b for a, b in zip(seq, seq[1:], strict=False)) \
        and all(s.end in ("exit", "arrived", "time") for s in traj.segments)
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


def run_simulations(name: str, dec: Decomposition, plan: Plan, ctrl, spec, scale: float,
                    progress=lambda it, n, label: it) -> Simulation:
    sim, dyn = spec.simulation, spec.dynamics
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    goal = None if dec.goal_vertex is None else dec.vertices[dec.goal_vertex]
    vchar = dyn.input_bound if dyn.order == 1 else dyn.velocity_bound
    time_limit = sim.time_limit or 50.0 * scale / vchar
    arrival_tol = sim.arrival_tol or 1e-3 * scale
    rng = np.random.default_rng(sim.seed)
    p1 = psi_rate(ctrl.gains["K_h"]) if dyn.order == 2 else 0.0
    starts = [np.array(s, dtype=float) for s in sim.starts]
    vels = [np.array(sim.start_velocity, dtype=float)] * len(starts)
    if sim.random_starts:
        pts = random_points(dec, sim.random_starts, rng)
        starts += list(pts)
        if sim.random_velocity:
            # uniform in the velocity box, then scaled into the start cell's certified set
            vb = dyn.velocity_bound
            raw = rng.uniform(-vb, vb, size=(sim.random_starts, 2))
            for x, v in zip(pts, raw, strict=True):
                cell = ctrl.cells[locate_cell(dec, x, 1e-9 * scale)].spec
                vels.append(into_entry_set(cell, x, v, p1))
        else:
            vels += [np.array(sim.start_velocity, dtype=float)] * sim.random_starts
    lap_cell = plan.cycle[0] if plan.cycle else None
    runs = []
    tol = 1e-9 * scale
    for x0, v0 in progress(list(zip(starts, vels, strict=True)), len(starts), "simulate"):
        c0 = locate_cell(dec, x0, tol)
        z0 = x0 if dyn.order == 1 else np.concatenate([x0, v0])
        traj = simulate(loops, c0, z0, goal=goal, arrival_tol=arrival_tol,
                        time_limit=time_limit, scale=scale, lap_cell=lap_cell,
                        laps_wanted=sim.laps if lap_cell is not None else 0)
        if dyn.order == 2:
            psi, face = entry_margin(ctrl.cells[c0].spec, x0, v0, p1)
            if psi < -1e-9 * (1.0 + p1 * scale + dyn.velocity_bound):
                traj.certified_start = False
                traj.message = (f"start ({x0[0]:.6g}, {x0[1]:.6g}) with velocity ({v0[0]:.3g}, "
                                f"{v0[1]:.3g}) is outside the certified set of cell {c0} (psi of "
                                f"face {face} = {psi:.3g} < 0): not a design failure; "
                                + (traj.message or traj.status))
        end = traj.segments[-1].t1 if traj.segments else 0.0
        dt = max(end, 1e-12) / sim.samples
        t, z, cells = sample(traj, loops, dt)
        runs.append(Run(traj, _metrics(traj, loops, plan, t, z, cells), t, z, cells))
    return Simulation(name, dyn.order, plan.objective,
                      None if goal is None else goal.tolist(), dyn.input_bound,
                      dyn.velocity_bound, time_limit, arrival_tol, lap_cell, runs)
