"""The deform stage: the stored gains on the map's deformations (certificates and
simulations of every variant)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..pipeline.stage import MapView, RunContext, Stage, figure, json_bytes, plots, read_json, summaries
from .refine import final

if TYPE_CHECKING:
    from ..config import (
        DeformationSpec,
        DynamicsSpec,
        FiguresSpec,
        GainsSpec,
        MapConfig,
        SimulationSpec,
        SynthesisSpec,
    )
    from ..deformation import DeformReport
    from ..geometry.polygon import Environment


@dataclass(frozen=True)
class Settings(MapView):
    """Passed as the map of :func:`~polyplan.deformation.run_deformations` (which reads
    ``name``, ``environment``, ``spec.deformations``, ``spec.simulation``, and designs and
    simulates with ``spec.dynamics``, ``gains``, ``synthesis``)."""

    name: str
    environment: Environment
    deformations: tuple[DeformationSpec, ...]
    simulation: SimulationSpec
    dynamics: DynamicsSpec
    gains: GainsSpec
    synthesis: SynthesisSpec
    figures: FiguresSpec

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        sp = cfg.spec
        return cls(cfg.name, cfg.environment, tuple(sp.deformations), sp.simulation,
                   sp.dynamics, sp.gains, sp.synthesis, sp.figures)


def compute(s: Settings, up: dict[str, Any], ctx: RunContext) -> DeformReport:
    from ..deformation import run_deformations

    dec, plan, ctrl, _ = final(up)
    return run_deformations(s, dec, plan, ctrl, ctx.progress, ctx.jobs, ctx.scheduler)


def files(s: Settings, rep, up: dict[str, Any]) -> dict[str, bytes]:
    from .. import artifacts

    dec, plan, _, _ = final(up)
    sim = up["simulate"]
    out = {"deform.json": json_bytes(artifacts.deform_to_json(rep)),
           "summary.md": summary(s, rep).encode()}
    for d in rep.results:
        if d.kind == "jitter":
            out.update(figure(s, d.name, lambda d=d: plots.jitter_figure(d, s.name)))
            continue
        last = d.variants[-1]
        out.update(figure(s, d.name, lambda last=last: plots.deformation_figure(
            s.environment, dec, plan, sim, last, f"{s.name}: {last.label}")))
        if len(d.variants) > 1:
            out.update(figure(s, f"{d.name}-sweep", lambda d=d: plots.sweep_figure(d, s.name)))
    return out


def load(folder: Path):
    """Not the full value: ``deform.json`` and the summary it wrote (what the report needs;
    ``artifacts.LoadedDeform``)."""
    from .. import artifacts

    return artifacts.LoadedDeform(read_json(folder / "deform.json"),
                                  (folder / "summary.md").read_text(encoding="utf-8"))


def counts(rep) -> dict[str, Any]:
    from .. import artifacts

    return {"deformations": len(artifacts.deform_names(rep))}


def summary(s: Settings, rep) -> str:
    return summaries.deform_summary(rep)


STAGE = Stage(
    name="deform",
    requires=("refine", "simulate"),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    summary=summary,
    help="reuse the stored gains on the map's deformations: certificates and simulations",
    command="""Reuse the stored gains on MAP's deformations (its `deformations:` list).

    Writes deform/deform.json, summary.md and a figure per deformation (original and
    deformed side by side, jitter statistics, sweeps).
    """,
)
