"""Stored-gain regression: golden ``controllers.json`` per map, comparison and re-certification.

    python -m polyplan.regression regen [MAP ...]    (what `make regen-gains` runs)

Goldens live in ``tests/regression/<map name>/controllers.json``. They are the
``synthesize/controllers.json`` contract without timings. Regenerate them only when a
change of the synthesis is *meant* to change gains (a new tie-break, new default
weights, a new decomposition), and say why in the commit; ``make test`` compares every
map against them.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from . import artifacts
from .certify import check_controllers
from .config import MapConfig, load_map
from .models import model_for
from .synthesis.design import Controllers
from .tolerances import GAIN_ATOL, OBJECTIVE_ATOL, OBJECTIVE_RTOL, RADIUS_RTOL
from .vocab import OPTIMAL

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_DIR = ROOT / "tests" / "regression"
_TIMINGS = ("stats", "solve_time_s", "solver_time_s", "tiebreak_time_s")


def map_files() -> list[Path]:
    # maps/grids/ holds occupancy grids (map_server YAMLs and images), not maps
    return sorted(p for p in (ROOT / "maps").rglob("*.yaml") if "grids" not in p.parts)


def synthesize_map(cfg: MapConfig):
    """decompose -> plan -> synthesize, in memory, exactly as the pipeline computes them."""
    from .pipeline import compute

    v = compute(cfg, "synthesize")
    return v["decompose"], v["plan"], v["synthesize"]


def golden_json(ctrl: Controllers) -> dict:
    data = artifacts.controllers_to_json(ctrl)
    for key in _TIMINGS:
        data.pop(key, None)
        for c in data["cells"]:
            c.pop(key, None)
    return data


def golden_path(name: str) -> Path:
    return GOLDEN_DIR / name / "controllers.json"


def compare(golden: dict, current: dict) -> list[str]:
    """Readable differences: which cell, which quantity, old and new."""
    out = []
    if golden["order"] != current["order"]:
        return [f"order changed: {golden['order']} -> {current['order']}"]
    if golden["gains"] != current["gains"]:
        out.append(f"map gains changed: {golden['gains']} -> {current['gains']}")
    g_cells, c_cells = golden["cells"], current["cells"]
    if len(g_cells) != len(c_cells):
        return out + [f"number of cells changed: {len(g_cells)} -> {len(c_cells)}"]
    keys = model_for(golden["order"]).gain_keys
    for g, c in zip(g_cells, c_cells, strict=True):
        cid = g["id"]
        if g["status"] != c["status"]:
            out.append(f"cell {cid}: status {g['status']} -> {c['status']}")
        if not np.isclose(c["objective"], g["objective"], rtol=OBJECTIVE_RTOL, atol=OBJECTIVE_ATOL):
            out.append(f"cell {cid}: objective {g['objective']!r} -> {c['objective']!r}")
        for key in ("rho_max", "rho_design", "delta_max", "delta_design"):
            a, b = g.get(key), c.get(key)
            if (a is None) != (b is None) or (a is not None and not np.isclose(
                    b, a, rtol=RADIUS_RTOL, atol=OBJECTIVE_ATOL)):
                out.append(f"cell {cid}: {key} {a!r} -> {b!r}")
        for key in keys:
            a, b = np.asarray(g[key], dtype=float), np.asarray(c[key], dtype=float)
            if a.shape != b.shape:
                out.append(f"cell {cid}: {key} shape {a.shape} -> {b.shape}")
                continue
            diff = np.abs(a - b)
            if diff.max(initial=0.0) > GAIN_ATOL:
                i = np.unravel_index(np.argmax(diff), diff.shape)
                idx = ",".join(str(int(j)) for j in i)
                out.append(f"cell {cid}: {key}[{idx}] {a[i]!r} -> {b[i]!r} "
                           f"(largest of {int((diff > GAIN_ATOL).sum())} changed entries)")
    return out


def recertify(golden: dict, today: Controllers) -> list[str]:
    """Check the golden gains on today's cells (the whole check: every certificate and, for
    order 2, the handoffs; a handoff design's certified sets are today's, they are
    geometry); returns the failures of the cells that today's own design certifies."""
    gold = artifacts.controllers_from_json(golden)
    if len(gold.cells) != len(today.cells):
        return [f"number of cells changed: {len(gold.cells)} -> {len(today.cells)}"]
    out, cells = [], []
    for g, t in zip(gold.cells, today.cells, strict=True):
        if len(t.spec.landmarks) != len(g.spec.landmarks):
            out.append(f"cell {g.spec.id}: the number of landmarks changed")
            continue
        # golden gains and radii, today's cell (and its certified set)
        cells.append(dataclasses.replace(g, spec=t.spec, entry_set=t.entry_set))
    if out:
        return out
    mine = check_controllers(dataclasses.replace(gold, cells=cells))
    ref = check_controllers(today)
    for cert, now, g in zip(mine.certificates, ref.certificates, gold.cells, strict=True):
        if g.status == OPTIMAL and now.certified:
            out += [f"cell {cert.cell}: {f}" for f in cert.failures]
    return out


def regenerate(paths: list[Path]) -> None:
    from .pipeline import write_file_atomic

    for p in paths:
        cfg = load_map(p)
        _, _, ctrl = synthesize_map(cfg)
        dest = golden_path(cfg.name)
        write_file_atomic(dest, (json.dumps(golden_json(ctrl), indent=1) + "\n").encode())
        bad = len(ctrl.infeasible)
        print(f"{dest.relative_to(ROOT)}: {len(ctrl.cells)} cells"
              + (f", {bad} infeasible" if bad else ""))


def main(argv: list[str]) -> int:
    if not argv or argv[0] != "regen":
        print(__doc__.strip().splitlines()[2].strip())
        return 2
    paths = [Path(a) for a in argv[1:]] or map_files()
    regenerate(paths)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
