"""The check stage: every cell certified at the vertices (independent of the LP), poles."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import DesignError
from ..pipeline.stage import RunContext, Stage, json_bytes, read_json, summaries, wording
from ..vocab import OPTIMAL

if TYPE_CHECKING:
    from ..certify import CheckReport
    from ..config import MapConfig


@dataclass(frozen=True)
class Settings:
    name: str  # the certificates read only the stored controllers
    # the failure line's wording (not hashed): whether refinement would run
    # (decomposition.refine), whether the map asks for zero error radii
    # (synthesis.landmark_error and .velocity_error both 0: the margin design's "no room" is
    # then not refinement's), and the design (the fix of a failed handoff names it)
    refine: bool = wording(True)
    no_room_by_choice: bool = wording(False)
    design: str = wording("margin")  # synthesis.design, or the model's default

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        sp = cfg.spec
        syn = sp.synthesis
        return cls(cfg.name, sp.decomposition.refine,
                   syn.landmark_error == 0 and syn.velocity_error == 0,
                   syn.design_for(sp.dynamics.robot.key))


def compute(s: Settings, up: dict[str, Any], ctx: RunContext) -> CheckReport:
    from ..certify import check_controllers

    return check_controllers(up["synthesize"], ctx.jobs)


def files(s: Settings, rep: CheckReport, up: dict[str, Any]) -> dict[str, bytes]:
    """``check.json`` and ``summary.md``, built with the collector paused (some ten dicts a
    cell that are never cyclic garbage: :mod:`polyplan.gcpause`)."""
    from .. import artifacts
    from ..gcpause import paused

    with paused():
        return {
            "check.json": json_bytes(artifacts.check_to_json(s.name, rep)),
            "summary.md": summary(s, rep).encode(),
        }


def load(folder: Path) -> CheckReport:
    from .. import artifacts
    from ..gcpause import paused

    with paused():
        return artifacts.check_from_json(read_json(folder / "check.json"))


def counts(rep: CheckReport) -> dict[str, Any]:
    out = {"cells": len(rep.certificates), "certified": len(rep.certificates) - len(rep.failed)}
    w = rep.wheel_limits
    if w is not None:  # the unicycle: the line says how its input box was chosen
        key = "within the wheel limits" if w["holds"] else "EXCEEDING the wheel limits"
        out[key] = (f"|v| <= {w['max_speed']:.4g} and |omega| <= {w['max_turn_rate']:.4g} at "
                    f"every u of the box |u_i| <= {w['input_bound']:.4g} = min(v_max, l "
                    "omega_max)/sqrt(2):")
    return out


def summary(s: Settings, rep: CheckReport) -> str:
    return summaries.check_summary(s.name, rep)


def uncertified(rep: CheckReport, ctx: RunContext) -> list:
    """The certificates that fail the run (``--allow-infeasible`` excuses infeasible cells)."""
    return [c for c, st in zip(rep.certificates, rep.statuses, strict=True)
            if not c.certified and not (ctx.allow_infeasible and st != OPTIMAL)]


def verdict(s: Settings, rep: CheckReport, ctx: RunContext) -> None:
    failed = uncertified(rep, ctx)
    if failed and not ctx.refining:
        from ..refine import refine_hint

        c = failed[0]
        hint = refine_hint(s.design, rep, enabled=s.refine,
                           no_room_by_choice=s.no_room_by_choice)
        raise DesignError(f"{len(failed)} cell(s) not certified (see check/summary.md); cell "
                          f"{c.cell}: {c.failures[0]}; {hint}", where=s.name)


STAGE = Stage(
    name="check",
    requires=("synthesize",),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    summary=summary,
    verdict=verdict,
    help="certify every cell at the vertices (independent of the LP) and report poles",
    command="""Certify every cell's controller of MAP at the vertices, independently of the LP.

    Writes check/check.json (the margin of every constraint, the landmark measurement-error
    margins, closed-loop poles) and check/summary.md. Exits 1 if a cell is not certified.
    """,
)
