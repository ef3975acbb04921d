"""The simulate stage: the switched closed loop, exactly, from every start; metrics."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import DesignError
from ..pipeline.stage import (
    RunContext,
    Stage,
    figure,
    json_bytes,
    plots,
    read_json,
    summaries,
)
from .refine import final

if TYPE_CHECKING:
    from ..config import DynamicsSpec, FiguresSpec, GainsSpec, MapConfig, SimulationSpec
    from ..geometry.polygon import Environment
    from ..trajectories import Simulation


@dataclass(frozen=True)
class Settings:
    """Passed as the ``spec`` of :func:`~polyplan.trajectories.run_simulations` (which
    reads ``simulation``, ``dynamics`` and ``gains``)."""

    name: str
    environment: Environment  # its size scales the defaults; the figures' map
    simulation: SimulationSpec
    dynamics: DynamicsSpec
    gains: GainsSpec
    figures: FiguresSpec

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        sp = cfg.spec
        return cls(cfg.name, cfg.environment, sp.simulation, sp.dynamics, sp.gains, sp.figures)


def compute(s: Settings, up: dict[str, Any], ctx: RunContext) -> Simulation:
    from ..trajectories import run_simulations

    dec, plan, ctrl, _ = final(up)
    return run_simulations(s.name, dec, plan, ctrl, s, s.environment.scale, ctx.progress,
                           env=s.environment)


def files(s: Settings, sim: Simulation, up: dict[str, Any]) -> dict[str, bytes]:
    from .. import artifacts
    from ..simulate import cell_loop

    dec, plan, ctrl, _ = final(up)
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    env = s.environment
    return {
        "summary.json": json_bytes(artifacts.simulation_to_json(sim)),
        "summary.md": summary(s, sim).encode(),
        "trajectories.npz": artifacts.trajectories_npz(sim),
        **figure(s, "trajectories",
                 lambda: plots.trajectories_figure(env, dec, plan, sim, s.name,
                                                   _goal_ball(dec, ctrl))),
        **figure(s, "vector_field", lambda: plots.vector_field_figure(env, dec, ctrl, loops)),
        **figure(s, "states", lambda: plots.states_figure(sim, loops)),
    }


def _goal_ball(dec, ctrl) -> float | None:
    """A goal region's certified arrival radius (FORMULATION 4e), or None."""
    c = dec.goal_cell
    return None if c is None else ctrl.cells[c].goal_ball_radius


def load(folder: Path) -> Simulation:
    import numpy as np

    from .. import artifacts

    with np.load(folder / "trajectories.npz") as npz:
        return artifacts.simulation_from(read_json(folder / "summary.json"), dict(npz))


def counts(sim: Simulation) -> dict[str, Any]:
    return {"trajectories": len(sim.runs), "ok": len(sim.runs) - len(sim.failed)}


def summary(s: Settings, sim: Simulation) -> str:
    return summaries.simulation_summary(sim)


def verdict(s: Settings, sim: Simulation, ctx: RunContext) -> None:
    bad = sim.failed
    if bad:
        raise DesignError(f"{len(bad)} of {len(sim.runs)} trajectories fail (see "
                          f"simulate/summary.md); first: {bad[0].trajectory.message}",
                          where=s.name)


STAGE = Stage(
    name="simulate",
    requires=("refine",),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    summary=summary,
    verdict=verdict,
    help="simulate the switched closed loop exactly from every start; metrics and figures",
    command="""Simulate the switched closed loop of MAP exactly from every start.

    Writes simulate/summary.json and summary.md (metrics per trajectory),
    trajectories.npz and the figures trajectories.png, vector_field.png, states.png. Exits 1
    if a trajectory crosses a barrier, leaves the velocity set or does not arrive.
    """,
)
