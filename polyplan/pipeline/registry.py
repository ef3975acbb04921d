"""The stage registry: one line per stage in :data:`STAGE_MODULES`, ordered by the
``requires`` graph (not by the list), and the stages a run executes.

A stage is the module ``polyplan/stages/<name>.py`` and its ``STAGE``
(:class:`~polyplan.pipeline.stage.Stage`); listing it below is all the pipeline, the CLI
(``polyplan <stage>``, ``polyplan stages``, ``run --until``), pipeline files and the cache
need.
"""

from __future__ import annotations

import heapq
import importlib
from collections.abc import Iterable

from ..errors import PipelineError
from .stage import Stage

#: The stages, one module each (relative to ``polyplan``); the order here does not matter.
STAGE_MODULES: tuple[str, ...] = (
    ".stages.decompose",
    ".stages.plan",
    ".stages.synthesize",
    ".stages.check",
    ".stages.refine",
    ".stages.simulate",
    ".stages.deform",
    ".stages.report",
)


def topological(stages: Iterable[Stage]) -> list[Stage]:
    """The stages in an order where each comes after the stages it requires; among stages
    that could go next, the first by name (so the order depends on the graph only, not on
    the order given). A duplicate name, an unknown requirement or a cycle is an error."""
    by_name: dict[str, Stage] = {}
    for s in stages:
        if s.name in by_name:
            raise ValueError(f"two stages are named {s.name}")
        by_name[s.name] = s
    for s in by_name.values():
        for r in s.requires:
            if r not in by_name:
                raise ValueError(f"stage {s.name} requires unknown stage {r}")
    waiting = {n: set(s.requires) for n, s in by_name.items()}
    ready = [n for n, req in waiting.items() if not req]
    heapq.heapify(ready)
    out: list[Stage] = []
    while ready:
        n = heapq.heappop(ready)
        out.append(by_name[n])
        del waiting[n]
        for m, req in waiting.items():
            if n in req:
                req.discard(n)
                if not req:
                    heapq.heappush(ready, m)
    if waiting:
        raise ValueError(f"the stages {', '.join(sorted(waiting))} require each other "
                         "(a cycle)")
    return out


def build(modules: Iterable[str] = STAGE_MODULES) -> dict[str, Stage]:
    """``{name: stage}`` in run order, from the ``STAGE`` of each module (a name relative to
    ``polyplan``, like ``.stages.plan``, or absolute)."""
    stages = []
    for m in modules:
        module = importlib.import_module(m, "polyplan" if m.startswith(".") else None)
        stage = getattr(module, "STAGE", None)
        if not isinstance(stage, Stage):
            raise ValueError(f"{module.__name__} defines no STAGE (a pipeline Stage)")
        stages.append(stage)
    return {s.name: s for s in topological(stages)}


#: Every stage, in run order.
STAGES: dict[str, Stage] = build()


def stage_order(selected: list[str] | None, until: str | None) -> list[str]:
    """The selected stages plus everything they need, in run order, cut at ``until``."""
    names = list(STAGES)
    if until is not None and until not in STAGES:
        raise PipelineError(f"unknown stage '{until}' (known: {', '.join(names)})",
                            where="--until")
    wanted = set(selected if selected is not None else names)
    if until is not None:
        wanted = {s for s in wanted if names.index(s) <= names.index(until)} | {until}
    closure = set()
    stack = list(wanted)
    while stack:
        s = stack.pop()
        if s not in closure:
            closure.add(s)
            stack.extend(STAGES[s].requires)
    return [s for s in names if s in closure]
