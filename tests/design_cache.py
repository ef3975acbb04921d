"""Designs of the maps in maps/, synthesized once per test session (polyplan.synthesize)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import polyplan

ROOT = Path(__file__).resolve().parent.parent
MAPS = sorted(p for p in (ROOT / "maps").glob("*.yaml"))
MAP_IDS = [p.stem for p in MAPS]


@cache
def design(path: str) -> polyplan.Design:
    return polyplan.synthesize(polyplan.load_map(path))
