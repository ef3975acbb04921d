"""A stage written as a user would add one (``docs/architecture.md``, "Adding a stage"):
this file plus its line in ``polyplan/pipeline/registry.py``'s ``STAGE_MODULES``
(``tests/test_stages.py`` adds the line). It counts the plan's goal cells per mode."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from polyplan.errors import DesignError
from polyplan.pipeline.stage import Stage, json_bytes, read_json


@dataclass(frozen=True)
class Settings:
    name: str
    at_least: int  # the verdict fails with fewer goal cells (from the map's simulation.laps)

    @classmethod
    def from_map(cls, cfg) -> Settings:
        return cls(cfg.name, cfg.spec.simulation.laps)


def compute(s: Settings, up, ctx) -> dict:
    modes = [c.mode for c in up["plan"].cells]
    return {m: modes.count(m) for m in sorted(set(modes))}


def verdict(s: Settings, value: dict, ctx) -> None:
    if value.get("goal", 0) < s.at_least:
        raise DesignError(f"only {value.get('goal', 0)} goal cells", where=s.name)


STAGE = Stage(
    name="modes",
    requires=("plan",),
    settings=Settings.from_map,
    compute=compute,
    files=lambda s, value, up: {"modes.json": json_bytes(value)},
    load=lambda folder: read_json(Path(folder) / "modes.json"),
    counts=lambda value: {"modes": len(value)},
    verdict=verdict,
    help="count the plan's cells per mode",
)
