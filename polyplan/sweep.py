"""`polyplan sweep`: a grid of settings over one or more maps, one pipeline run per point,
executed by Dask (a ``LocalCluster`` by default, or a running scheduler), one table.

Part of the pipeline layer (it reads sweep files and writes artifacts). A point is a map
with some keys of its spec replaced (``gains.K_V``, ``synthesis.margin_fraction``,
``decomposition.method``, ...); every point is validated before anything runs, then each
runs the sweep's stages with :func:`polyplan.pipeline.run` under
``OUT/<sweep>/<map>-<i>/`` (cached like any run). The results form ``sweep.csv`` and
``sweep.md`` (certified fraction, the smallest design radius ``rho_design`` of the exit
cells, mean arrival time and path length, synthesis time) and ``sweep.png``: robustness
against arrival time with the Pareto front; the sweep suggests the front point closest to
the ideal one (largest radius, shortest time, both normalized over the front).

Tasks are pure functions of their point (the same map, settings and stages give the same
artifacts), so a task that a lost worker was running is simply run again elsewhere: the
table has exactly one row per point, whatever happened to the workers. With a remote
scheduler the workers must see ``--out`` at the same absolute path (a shared file system)
and have the same polyplan installed.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .cluster import connect, task_delay
from .config import (
    List,
    MapConfig,
    MapSpec,
    Str,
    _clip,
    _Strict,
    check_design,
    is_name,
    load_map,
    load_model,
    read_model,
)
from .errors import ConfigError, PolyplanError
from .pipeline import (
    STAGES,
    RunContext,
    inside,
    locked,
    os_error,
    run,
    stage_order,
    write_file_atomic,
)
from .vocab import GOAL, OPTIMAL

#: At most this many points in one sweep (a few short --grid options multiply quickly).
MAX_POINTS = 10_000

#: The stages a point runs unless the sweep file says otherwise (simulate: arrival times).
DEFAULT_STAGES = ["decompose", "plan", "synthesize", "check", "refine", "simulate"]
#: Top-level sections a grid key may change (everything but the geometry and the objective).
GRID_SECTIONS = ("gains", "synthesis", "decomposition", "dynamics", "simulation", "figures")

METRICS = ["cells", "certified_fraction", "min_rho_design", "arrived", "mean_arrival_time",
           "mean_path_length", "synthesis_s", "error"]


class SweepSpec(_Strict):
    """A sweep file: the maps (relative to the file), the grid, optionally the stages."""

    description: Str | None = None
    name: Str | None = None
    maps: List(Str) = []
    stages: List(Str) | None = None
    grid: dict[str, List(Any)] = {}


@dataclass(frozen=True)
class Point:
    """One pipeline run of the sweep: a map with the grid's settings in place."""

    id: str  # <map>-<i>, the folder OUT/<sweep>/<id>/
    map: str
    settings: tuple[tuple[str, Any], ...]
    cfg: MapConfig


@dataclass(frozen=True)
class Task:
    """What a worker gets: everything it needs, nothing it has to look up."""

    point: Point
    out: str  # absolute: OUT/<sweep>/<point id>
    stages: tuple[str, ...]
    force: bool


# ----------------------------------------------------------------------- the grid


def split_values(text: str) -> list[str]:
    """``v1,v2,...`` split at the commas outside brackets: ``[0.06,0.5],[0.1,0.5]`` is two."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def parse_grid_option(text: str) -> tuple[str, list[Any]]:
    """``--grid KEY=V1,V2,...``: the key and its values (each read as YAML: numbers, lists,
    strings)."""
    where = f"--grid {_clip(text)}"
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise ConfigError("expected KEY=V1,V2,... (e.g. gains.K_V=0.01,0.02)", where=where)
    out = []
    for v in split_values(values):
        if not v:
            raise ConfigError("an empty value", where=f"--grid {key}")
        try:
            out.append(load_model(None, f"--grid {_clip(key)}", text=v))
        except ConfigError as err:
            raise ConfigError(f"cannot read the value {_clip(v)}: {_clip(err.detail)}",
                              where=f"--grid {_clip(key)}") from None
    return key, out


def _get(data: dict, parts: list[str]):
    cur = data
    for p in parts:
        if not isinstance(cur, dict) or p not in cur:
            raise KeyError(p)
        cur = cur[p]
    return cur


def _set(data: dict, parts: list[str], value) -> None:
    cur = data
    for p in parts[:-1]:
        cur = cur[p]
    cur[parts[-1]] = value


def _check_key(key: str, data: dict, where: str) -> list[str]:
    parts = key.split(".")
    if parts[0] not in GRID_SECTIONS or len(parts) < 2:
        raise ConfigError(f"unknown key {_clip(key)}: a grid key is SECTION.KEY with SECTION one "
                          f"of {', '.join(GRID_SECTIONS)} (e.g. gains.K_V)", where=where)
    try:
        _get(data, parts)
    except KeyError:
        section = _get(data, parts[:1])
        known = ", ".join(f"{parts[0]}.{k}" for k in section) if isinstance(section, dict) else ""
        raise ConfigError(f"unknown key {_clip(key)} (known: {known})", where=where) from None
    return parts


def _coerce(current, value):
    """A number for a key that holds a list of numbers (``gains.K_V=0.01``) means ``[0.01]``."""
    if isinstance(current, list) and isinstance(value, (int, float)) and not isinstance(value, bool):
        return [value]
    return value


def make_points(cfgs: list[MapConfig], grid: dict[str, tuple[list[Any], str]]) -> list[Point]:
    """Every combination of the grid's values on every map (the first key varies slowest),
    each validated as a map would be (schema, gains' poles, a plan exists). ``grid`` maps
    a key to (values, where it was given)."""
    size = len(cfgs) * math.prod(len(v) for v, _ in grid.values())
    if size > MAX_POINTS:
        raise ConfigError(f"the grid has {size:,} points; at most {MAX_POINTS:,} are run",
                          where=next(iter(grid.values()))[1] if grid else "sweep")
    points = []
    for cfg in cfgs:
        base = cfg.spec.model_dump(mode="json")
        keys = list(grid)
        parts = {k: _check_key(k, base, grid[k][1]) for k in keys}
        combos = itertools.product(*(grid[k][0] for k in keys)) if keys else [()]
        for i, combo in enumerate(combos):
            data = copy.deepcopy(base)
            settings = []
            for k, v in zip(keys, combo, strict=True):
                v = _coerce(_get(base, parts[k]), v)
                _set(data, parts[k], v)
                settings.append((k, v))
            where = grid[keys[0]][1] if keys else "sweep"
            label = ", ".join(f"{k}={_fmt(v)}" for k, v in settings)
            at = f"{where}: {cfg.name} with {label}"
            spec = load_model(MapSpec, at, data=data)
            try:
                check_design(spec, cfg.environment)
            except PolyplanError as err:
                raise err.located(at) from None
            points.append(Point(f"{cfg.name}-{i:03d}", cfg.name, tuple(settings),
                                MapConfig(cfg.path, cfg.name, spec, cfg.environment, cfg.name_note)))
    return points


def _fmt(v) -> str:
    return json.dumps(v, separators=(",", ":")) if not isinstance(v, str) else v


# --------------------------------------------------------------------- the sweep file


def load_sweep(path: Path) -> SweepSpec:
    spec = read_model(path, SweepSpec, "'maps' and 'grid'")
    if spec.name is not None and not is_name(spec.name):
        raise ConfigError(f"must be a safe name (it names the folder OUT/<name>/), got "
                          f"{_clip(spec.name)}", where=f"{path}: name")
    for i, s in enumerate(spec.stages or []):
        if s not in STAGES:
            raise ConfigError(f"unknown stage {_clip(s)} (known: {', '.join(STAGES)})",
                              where=f"{path}: stages[{i}]")
    for key, values in spec.grid.items():
        if not values:
            raise ConfigError("give at least one value", where=f"{path}: grid.{key}")
    return spec


@dataclass
class SweepPlan:
    name: str
    points: list[Point]
    stages: list[str]
    keys: list[str]


def plan_sweep(sweep_file: Path | None, maps: list[Path], grid_options: list[str],
               allow_geometry_outside: bool = False) -> SweepPlan:
    """Everything validated, nothing run or written: the points of the sweep."""
    spec = load_sweep(sweep_file) if sweep_file is not None else SweepSpec()
    grid: dict[str, tuple[list[Any], str]] = {
        k: (v, f"{sweep_file}: grid.{k}") for k, v in spec.grid.items()}
    for text in grid_options:  # the command line replaces a key of the file
        k, v = parse_grid_option(text)
        grid[k] = (v, f"--grid {k}")
    paths = list(maps)
    if not paths and sweep_file is not None:
        paths = [sweep_file.parent / m for m in spec.maps]
    if not paths:
        raise ConfigError("no map: give MAP arguments or 'maps:' in the sweep file",
                          where=str(sweep_file) if sweep_file else "polyplan sweep")
    cfgs = [load_map(p, allow_geometry_outside=allow_geometry_outside) for p in paths]
    names = [c.name for c in cfgs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"maps must have different names; repeated: {', '.join(dup)}",
                          where="polyplan sweep")
    name = spec.name or (sweep_file.stem if sweep_file is not None else "sweep")
    if not is_name(name):
        raise ConfigError(f"the sweep's folder name {_clip(name)} is not a safe name: give "
                          "'name:' in the sweep file", where=str(sweep_file))
    stages = list(spec.stages or DEFAULT_STAGES)
    return SweepPlan(name, make_points(cfgs, grid), stages, list(grid))


# ---------------------------------------------------------------------- one point


def run_point(task: Task) -> dict[str, Any]:
    """Run one point's pipeline (on a worker) and return its row of the table. A design
    that fails is a row (certified fraction below 1, the error named), never a lost task."""
    task_delay()
    p = task.point
    row: dict[str, Any] = {"point": p.id, "map": p.map, **{k: v for k, v in p.settings}}
    row.update({m: None for m in METRICS})
    ctx = RunContext(keep_going=True)  # jobs=1: the sweep's workers are the parallelism
    error = None
    try:
        run(p.cfg, out=task.out, stages=list(task.stages), force=task.force, echo=None, ctx=ctx)
    except PolyplanError as err:
        error = str(err)
    except Exception as err:  # noqa: BLE001 - a point that crashes is a row, not a lost sweep
        error = f"{type(err).__name__}: {_clip(str(err))}"
    row.update(_metrics(Path(task.out) / p.cfg.name, stage_order(list(task.stages), None)))
    row["error"] = error
    return row


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _metrics(folder: Path, ran: list[str]) -> dict[str, Any]:
    """The point's numbers from the artifacts of the stages this run ran or verified
    (``ran``; a folder left by an earlier sweep with other stages is never read): the
    final (refined) design when the refine stage ran, else the first one; synthesis time is
    the synthesize stage's."""
    out: dict[str, Any] = {}

    def _read(path: Path):
        return _read_json(path) if path.relative_to(folder).parts[0] in ran else None

    final = folder / "refine" if "refine" in ran else None
    ctrl = _read((final or folder / "synthesize") / "controllers.json")
    if ctrl is not None:
        cells = ctrl["cells"]
        out["cells"] = len(cells)
        exits = [c["rho_design"] for c in cells if c["mode"] != GOAL and c["status"] == OPTIMAL]
        out["min_rho_design"] = min(exits) if exits and len(exits) == sum(
            c["mode"] != GOAL for c in cells) else 0.0
        man = _read(folder / "synthesize" / "manifest.json") or {}
        out["synthesis_s"] = man.get("wall_time_s")
    chk = _read((final or folder / "check") / "check.json")
    if chk is not None:
        out["certified_fraction"] = chk["certified_cells"] / max(chk["cells_total"], 1)
    sim = _read(folder / "simulate" / "summary.json")
    if sim is not None and sim["trajectories"]:
        runs = sim["trajectories"]
        reached = [r for r in runs if r["reached"]]
        out["arrived"] = len(reached) / len(runs)
        if reached:
            out["mean_arrival_time"] = sum(r["time"] for r in reached) / len(reached)
        out["mean_path_length"] = sum(r["path_length"] for r in runs) / len(runs)
    return out


# ----------------------------------------------------------------------- execution


def execute(tasks: list[Task], jobs: int, scheduler: str | None, scratch: Path,
            on_done: Callable[[int, dict], None] = lambda i, row: None) -> list[dict]:
    """The rows of ``tasks``, in task order. ``scheduler``: the address of a running Dask
    scheduler; without it a ``LocalCluster`` of ``jobs`` single-threaded worker processes
    (``jobs`` 1 or a single task: in this process)."""
    rows: list[dict | None] = [None] * len(tasks)
    if scheduler is None and (jobs <= 1 or len(tasks) <= 1):
        for i, t in enumerate(tasks):
            rows[i] = run_point(t)
            on_done(i, rows[i])
        return rows  # type: ignore[return-value]
    from distributed import as_completed

    with connect(scheduler, min(jobs, len(tasks)), scratch) as client:
        digest = hashlib.sha256(repr([(t.point.id, t.point.settings, t.out, t.stages)
                                      for t in tasks]).encode()).hexdigest()[:12]
        futures = {client.submit(run_point, t, key=f"polyplan-sweep-{digest}-{i}",
                                 pure=False): i for i, t in enumerate(tasks)}
        for fut in as_completed(list(futures), loop=client.loop):
            i = futures[fut]
            try:
                rows[i] = fut.result()
            except Exception as err:  # noqa: BLE001 - e.g. KilledWorker: its workers kept dying
                rows[i] = _error_row(tasks[i], f"{type(err).__name__}: {_clip(str(err))}")
            on_done(i, rows[i])
    return rows  # type: ignore[return-value]


# --------------------------------------------------------------------------- results


def _error_row(task: Task, error: str) -> dict:
    p = task.point
    row: dict[str, Any] = {"point": p.id, "map": p.map, **{k: v for k, v in p.settings}}
    row.update({m: None for m in METRICS})
    row["error"] = error
    return row


def _finite(x) -> bool:
    return x is not None and math.isfinite(float(x))


def pareto(rows: list[dict]) -> tuple[list[int], int | None]:
    """Indices of the Pareto front (largest ``min_rho_design``, smallest mean arrival time)
    among the points that are fully certified and all arrive, and the suggested one: the
    front point closest to the ideal (both objectives normalized over the front)."""
    ok = [i for i, r in enumerate(rows) if r["error"] is None and r["certified_fraction"] == 1
          and r["arrived"] == 1 and _finite(r["min_rho_design"])
          and _finite(r["mean_arrival_time"])]
    front = []
    for i in ok:
        ri, ti = rows[i]["min_rho_design"], rows[i]["mean_arrival_time"]
        dominated = any(
            (rows[j]["min_rho_design"] >= ri and rows[j]["mean_arrival_time"] <= ti)
            and (rows[j]["min_rho_design"] > ri or rows[j]["mean_arrival_time"] < ti)
            for j in ok if j != i)
        if not dominated:
            front.append(i)
    if not front:
        return [], None
    rho = [rows[i]["min_rho_design"] for i in front]
    t = [rows[i]["mean_arrival_time"] for i in front]
    r_lo, r_hi, t_lo, t_hi = min(rho), max(rho), min(t), max(t)

    def distance(i):
        dr = 0.0 if r_hi == r_lo else (r_hi - rows[i]["min_rho_design"]) / (r_hi - r_lo)
        dt = 0.0 if t_hi == t_lo else (rows[i]["mean_arrival_time"] - t_lo) / (t_hi - t_lo)
        return math.hypot(dr, dt)

    return front, min(front, key=lambda i: (distance(i), i))


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return _fmt(v)


def table_csv(rows: list[dict], keys: list[str], front: list[int], best: int | None) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", "map", *keys, *METRICS, "pareto", "suggested"])
    for i, r in enumerate(rows):
        w.writerow([r["point"], r["map"], *(_cell(r.get(k)) for k in keys),
                    *(_cell(r[m]) for m in METRICS), "yes" if i in front else "",
                    "yes" if i == best else ""])
    return buf.getvalue()


def sweep_title(name: str, rows: list[dict], keys: list[str]) -> str:
    """'Parameter sweep of MAPS over KEYS', and the sweep's name unless it is the default
    'sweep' (which read "Sweep sweep")."""
    maps = list(dict.fromkeys(str(r.get("map")) for r in rows if r.get("map")))
    title = "Parameter sweep" + (f" of {', '.join(maps)}" if maps else "") + (
        f" over {', '.join(keys)}" if keys else "")
    return title + (f" (`{name}`)" if name and name != "sweep" else "")


def table_md(name: str, rows: list[dict], keys: list[str], front: list[int],
             best: int | None) -> str:
    head = ["point", *keys, "cells", "certified", "min rho_design", "arrived",
            "mean arrival time", "mean path length", "synthesis s", "Pareto"]
    lines = [f"# {sweep_title(name, rows, keys)}", "",
             f"{len(rows)} points. Pareto front: fully certified points "
             "that all arrive, largest min rho_design and shortest mean arrival time.", ""]
    if best is not None:
        b = rows[best]
        lines += ["**Suggested:** " + (f"{b['point']} (" + ", ".join(
            f"`{k}` = {_cell(b.get(k))}" for k in keys) + ")") + ": the Pareto point closest "
                  "to the ideal (largest radius, shortest time, normalized over the front).", ""]
    else:
        lines += ["No point is fully certified with every trajectory arriving: nothing to "
                  "suggest.", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def pct(v):
        return "" if v is None else f"{100 * v:.0f} %"

    for i, r in enumerate(rows):
        mark = "**suggested**" if i == best else "yes" if i in front else ""
        cells = [r["point"], *(f"`{_cell(r.get(k))}`" for k in keys), _cell(r["cells"]),
                 pct(r["certified_fraction"]), _cell(r["min_rho_design"]), pct(r["arrived"]),
                 _cell(r["mean_arrival_time"]), _cell(r["mean_path_length"]),
                 "" if r["synthesis_s"] is None else f"{r['synthesis_s']:.3f}", mark]
        lines.append("| " + " | ".join(cells) + " |")
    errors = [(r["point"], r["error"]) for r in rows if r["error"]]
    if errors:
        lines += ["", "Failed designs (their artifacts explain why):", ""]
        lines += [f"* {p}: {e}" for p, e in errors]
    return "\n".join(lines) + "\n"


@dataclass
class SweepResult:
    folder: Path
    rows: list[dict]
    front: list[int]
    best: int | None
    keys: list[str]


def run_sweep(plan: SweepPlan, out: str | Path = "artifacts", jobs: int = 1,
              scheduler: str | None = None, force: bool = False,
              echo: Callable[[str], None] | None = None,
              progress: Callable[[int], Any] | None = None) -> SweepResult:
    """Run every point (Dask), write ``OUT/<sweep>/sweep.csv``, ``sweep.md``, ``sweep.png``.
    ``progress(total)`` returns an object with ``update(done)`` and ``close()``."""
    from . import plots

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise os_error(err, str(out)) from None
    root = inside(out, out / plan.name)
    tasks = [Task(p, str(inside(out, root / p.id)), tuple(plan.stages), force)
             for p in plan.points]
    with locked(root, echo):
        scratch = root / ".dask"
        bar = progress(len(tasks)) if progress is not None else None
        done = [0]

        def on_done(i, row):
            done[0] += 1
            if bar is not None:
                bar.update(done[0])

        try:
            rows = execute(tasks, jobs, scheduler, scratch, on_done)
        finally:
            if bar is not None:
                bar.close()
            import shutil

            shutil.rmtree(scratch, ignore_errors=True)
        front, best = pareto(rows)
        files = {
            "sweep.csv": table_csv(rows, plan.keys, front, best).encode(),
            "sweep.md": table_md(plan.name, rows, plan.keys, front, best).encode(),
            **plots.figure_files("sweep", lambda: plots.pareto_figure(
                rows, front, best, sweep_title(plan.name, rows, plan.keys)),
                                 ("png",), where=plan.name),
        }
        try:
            for fname, data in files.items():
                write_file_atomic(inside(out, root / fname), data)
        except OSError as err:
            raise os_error(err, str(root)) from None
    return SweepResult(root, rows, front, best, plan.keys)
