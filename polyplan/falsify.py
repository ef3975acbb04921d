"""Falsification: an exact simulation as a witness against the certificates.

For a designed map, random admissible starts (order 2: with random velocities in the start
cell's certified set, FORMULATION 5b; a start whose position admits no velocity in the set
is simulated at rest, counted in ``outside`` and covered by no certificate) are simulated
exactly. The certificates promise:

* a trajectory that starts in a cell's certified set, in a cell whose certificate holds,
  never crosses a barrier of that cell;
* it enters the next cell inside that cell's certified set when the handoff holds (which the
  certificate of the cell it leaves includes).

So a barrier crossing in cell ``c_i`` of a trajectory ``c_0, ..., c_i`` is a
**counterexample** when ``c_0 .. c_{i-1}`` are certified (their rows and handoffs) and the rows
of ``c_i`` hold. There must never be one. The counts also say how much of each trajectory the
certificates covered (its ``guaranteed`` segments).

Under errors (``errors="constant"`` or ``"piecewise"``, :mod:`polyplan.perturb`) every cell's
landmark and velocity errors are drawn at its design radii (``rho_design``,
``delta_design``), which its certificate covers (FORMULATION 4d, 5). A stabilization run whose
every segment the certificates cover and which does not enter its goal cell's certified ball
(``goal_offset_per_error * rho + goal_offset_per_velocity_error * delta``, plus the arrival
tolerance, in the inf-norm) by the time limit is **certified-but-not-arriving**
(``guaranteed_not_arriving``); there must never be one either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .certify import check_controllers
from .geometry.polygon import fmt_point
from .handoff import into_entry_set, psi_rate
from .perturb import ErrorPath, error_settings
from .planning import locate_cell
from .simulate import cell_loop, simulate
from .trajectories import random_points
from .vocab import OPTIMAL


@dataclass
class Falsification:
    cells: int
    certified: int  # cells certified (rows and handoff)
    trajectories: int
    crashes: int  # trajectories that cross a barrier, anywhere
    guaranteed_crashes: int  # of which where the certificates promised safety: must be 0
    guaranteed_segments: int  # segments covered by the certificates
    segments: int
    counterexamples: list[str] = field(default_factory=list)
    outside: int = 0  # velocity models: starts whose position admits no velocity in the cell's set
    not_arriving: int = 0  # stabilization runs that neither crash nor arrive, anywhere
    guaranteed_not_arriving: int = 0  # of which covered by the certificates: must be 0
    not_arriving_examples: list[str] = field(default_factory=list)
    errors: str | None = None  # the error model simulated at the design radii, or None

    @property
    def map_certified(self) -> bool:
        return self.certified == self.cells


def falsify(dec, plan, ctrl, starts: int, rng: np.random.Generator, scale: float,
            velocity_bound: float | None = None, time_limit: float | None = None,
            errors: str | None = None) -> Falsification:
    """Simulate ``starts`` random admissible starts exactly and count counterexamples;
    ``errors`` (``"constant"`` or ``"piecewise"``): under landmark and velocity errors at each
    cell's design radii, drawn after the starts from a seed taken from ``rng``."""
    rep = check_controllers(ctrl)
    certs = {c.cell: c for c in rep.certificates}
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    goal = dec.goal
    lap_cell = plan.cycle[0] if plan.cycle else None
    model = ctrl.model
    p1 = psi_rate(ctrl.gains["K_h"]) if model.hands_off else 0.0
    vchar = model.characteristic_speed(
        None if ctrl.input_set is None else float(ctrl.input_set.b[0]), velocity_bound)
    horizon = time_limit or 50.0 * scale / vchar
    out = Falsification(len(ctrl.cells), sum(c.certified for c in rep.certificates), 0, 0, 0,
                        0, 0, errors=errors)
    errs = None
    if errors is not None:
        errs = error_settings(ctrl, "design", "design", errors, int(rng.integers(2**62)),
                              horizon / 50.0)
    for i, x0 in enumerate(random_points(dec, starts, rng)):
        c0 = locate_cell(dec, x0, 1e-9 * scale)
        if c0 is None or ctrl.cells[c0].status != OPTIMAL:
            continue
        inside, v0 = True, None
        if model.velocity is not None:  # a random velocity, into the cell's set (5b)
            v = rng.uniform(-velocity_bound, velocity_bound, 2)
            cell = ctrl.cells[c0]
            vin = into_entry_set(cell.spec, x0, v, p1, cell.entry_set)
            inside = vin is not None  # else: outside the certified set, covered by nothing
            v0 = np.zeros(2) if vin is None else vin
        z0 = model.start_state(x0, v0)
        tr = simulate(loops, c0, z0, goal=goal, arrival_tol=1e-3 * scale, time_limit=horizon,
                      scale=scale, lap_cell=lap_cell, laps_wanted=1 if lap_cell is not None else 0,
                      errors=None if errs is None else ErrorPath(errs, i))
        out.trajectories += 1
        segs = tr.segments
        out.segments += len(segs)
        covered = 0
        out.outside += not inside
        for i, s in enumerate(segs if inside else []):
            if not all(certs[p.cell].certified for p in segs[:i]):
                break
            if not certs[s.cell].rows_certified:
                break
            covered = i + 1
        out.guaranteed_segments += covered
        crashed = bool(segs) and segs[-1].end in ("barrier", "velocity")
        if crashed:
            out.crashes += 1
            if covered == len(segs):
                out.guaranteed_crashes += 1
                out.counterexamples.append(tr.message)
        elif goal is not None and lap_cell is None and tr.status != "arrived":
            out.not_arriving += 1
            if inside and covered == len(segs):
                out.guaranteed_not_arriving += 1
                out.not_arriving_examples.append(
                    f"start {fmt_point(x0)}: {tr.message}" + (
                        "" if errs is None else f" (errors {errors}, seed {[*errs.seed_of(i)]})"))
    return out
