"""The report stage: ``OUT/<map>/report.md``, every table and figure of the run in one
file (also when a verdict stops the run: what failed, and what ran)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..pipeline.stage import MapView, RunContext, Stage
from .refine import final

if TYPE_CHECKING:
    from ..config import DynamicsSpec, MapConfig, ObjectiveSpec
    from ..errors import DesignError
    from ..geometry.polygon import Environment


@dataclass(frozen=True)
class Settings(MapView):
    """Passed as the map of :func:`~polyplan.report.report_md` (which reads these)."""

    name: str
    path: Path  # the map file, as given
    environment: Environment
    objective: ObjectiveSpec
    dynamics: DynamicsSpec

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        return cls(cfg.name, cfg.path, cfg.environment, cfg.objective, cfg.spec.dynamics)


def _report(s: Settings, up: dict[str, Any], prefix: str) -> bytes:
    from ..report import report_md

    dec, plan, ctrl, check = final(up)
    return report_md(s, dec, plan, ctrl, check, up["simulate"], prefix, up.get("deform"),
                     up["refine"]).encode()


def compute(s: Settings, up: dict[str, Any], ctx: RunContext) -> bytes:
    return _report(s, up, "")


def files(s: Settings, value: bytes, up: dict[str, Any]) -> dict[str, bytes]:
    return {"report.md": _report(s, up, "../")}


def load(folder: Path) -> bytes:
    return (folder.parent / "report.md").read_bytes()


def on_failure(s: Settings, err: DesignError, values: dict[str, Any],
               present: set[str]) -> dict[str, bytes]:
    """A failed design still gets its ``report.md``: what failed, and the summaries and
    figures of the stages that ran (only files that exist are linked)."""
    from ..report import failure_report_md

    return {"report.md": failure_report_md(s, err, values, present).encode()}


STAGE = Stage(
    name="report",
    requires=("refine", "simulate", "deform"),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=lambda value: {"bytes": len(value)},
    publish=lambda s, value, up: {"report.md": value},
    on_failure=on_failure,
    help="write OUT/<map>/report.md: every table and figure of the run in one file",
    command="""Run every stage of MAP and write OUT/<map>/report.md (all results, one file).""",
)
