"""Pipeline files (``pipelines/*.yaml``): which stages ``polyplan run --pipeline`` executes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import BeforeValidator

from ..config import Str, _clip, _list, _Strict, read_model
from ..errors import ConfigError
from . import registry


class PipelineSpec(_Strict):
    """``pipelines/*.yaml``: which stages ``polyplan run`` executes, in order."""

    description: Str | None = None
    stages: Annotated[list[Str], BeforeValidator(_list)]


def load_pipeline(path: str | Path) -> list[str]:
    path = Path(path)
    spec = read_model(path, PipelineSpec, "a 'stages' list")
    known = registry.STAGES
    if not spec.stages:
        raise ConfigError(f"the list is empty: name at least one stage (known: "
                          f"{', '.join(known)})", where=f"{path}: stages")
    for i, s in enumerate(spec.stages):
        if not isinstance(s, str) or s not in known:
            raise ConfigError(f"unknown stage {_clip(s)} (known: {', '.join(known)})",
                              where=f"{path}: stages[{i}]")
    return spec.stages
