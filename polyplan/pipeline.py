"""The stage registry, artifacts, manifests, caching and atomic writes.

This is the only module that reads or writes files. A stage is described by a
:class:`Stage`: which config sections and upstream stages its result depends on, a
pure ``compute`` function on typed values, and how to turn the value into artifact files
and back. ``artifacts/<map>/<stage>/manifest.json`` records the hash of those inputs; a
stage whose hash is unchanged is skipped (``force`` reruns it). A stage's folder is
written under a temporary name and renamed into place, so an interrupted run never
leaves a half-written result behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import platform
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Annotated, Any

from pydantic import BeforeValidator

from . import __version__, artifacts
from .config import MapConfig, Str, _clip, _list, _Strict, read_model
from .errors import ConfigError, DesignError, PipelineError
from .geometry.decompose import decompose
from .memo import once, take_reused
from .planning import make_plan
from .vocab import GOAL, MARGIN, OPTIMAL, STABILIZE


class _Lazy:
    """A module imported on first use: a stage command imports only what its stages need
    (``polyplan decompose`` loads no solver, ``validate`` not even the figures)."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr: str):
        import importlib

        return getattr(importlib.import_module(self._name, __package__), attr)


def _lazy(module: str, name: str):
    def call(*args, **kwargs):
        return getattr(_Lazy(module), name)(*args, **kwargs)

    call.__name__ = name
    return call


plots, summaries = _Lazy(".plots"), _Lazy(".summaries")
check_controllers = _lazy(".certify", "check_controllers")
run_deformations = _lazy(".deformation", "run_deformations")
refine = _lazy(".refine", "refine")
report_md = _lazy(".report", "report_md")
cell_loop = _lazy(".simulate", "cell_loop")
design_parallel = _lazy(".synthesis.parallel", "design_parallel")
run_simulations = _lazy(".trajectories", "run_simulations")

#: Bump when a stage's output for the same inputs changes (invalidates caches).
ARTIFACT_SCHEMA = 2

_PACKAGES = ("numpy", "shapely", "scipy", "networkx", "pydantic", "matplotlib", "casadi",
             "control", "click", "pyyaml")


@dataclass
class RunContext:
    """What a run passes to every stage besides its inputs: a progress wrapper
    ``progress(iterable, length, label)`` and flags that change verdicts, not results."""

    progress: Callable[[Any, int, str], Any] = lambda it, n, label: it
    allow_infeasible: bool = False
    keep_going: bool = False  # a failed verdict is reported but does not stop the run
    #: the refine stage follows (and is on): synthesize's and check's failures are its input,
    #: and its verdict is the one that counts
    refining: bool = False
    verbose: bool = False  # echo the stages' summaries (Markdown tables) too
    jobs: int = 1  # processes for synthesize, check and jitter (results do not depend on it)


@dataclass(frozen=True)
class Stage:
    """One pipeline stage. ``compute(cfg, upstream, ctx)`` is pure; ``upstream`` maps the
    names in ``requires`` to their values. ``files`` turns the value into
    ``{filename: bytes}``; ``load`` reads the value back from the stage's folder when the
    stage is skipped. ``verdict`` raises :class:`DesignError` when the (written) result
    is a failure; ``summary`` is printed after the stage runs."""

    name: str
    requires: tuple[str, ...]
    sections: Callable[[MapConfig], str]  # canonical text of the inputs that matter
    compute: Callable[[MapConfig, dict[str, Any], RunContext], Any]
    files: Callable[[MapConfig, Any, dict[str, Any]], dict[str, bytes]]
    load: Callable[[Path], Any]
    counts: Callable[[Any], dict[str, Any]]
    help: str = ""
    verdict: Callable[[MapConfig, Any, RunContext], None] | None = None
    summary: Callable[[MapConfig, Any], str] | None = None
    publish: Callable[[MapConfig, Any, dict[str, Any]], dict[str, bytes]] | None = None


STAGES: dict[str, Stage] = {}


def register(stage: Stage) -> Stage:
    for r in stage.requires:
        if r not in STAGES:
            raise ValueError(f"stage {stage.name} requires unknown stage {r}")
    STAGES[stage.name] = stage
    return stage


def _json_bytes(data) -> bytes:
    return artifacts.json_bytes(data)


def _read_json(path: Path):
    return json.loads(path.read_text(encoding="utf-8"))


# ------------------------------------------------------------------------ the stages


def _user_cells(cfg: MapConfig):
    cells = cfg.spec.decomposition.cells
    if cells is None:
        return None
    return [(f"decomposition.cells[{i}]", c) for i, c in enumerate(cells)]


def _goal(cfg: MapConfig):
    return cfg.objective.goal if cfg.objective.kind == STABILIZE else None


def _figure(cfg: MapConfig, stem: str, draw) -> dict[str, bytes]:
    """``{stem.<format>: bytes}`` for the map's ``figures`` formats (PNG always: the report
    embeds it); a figure that fails is a warning, never a failed run (plots.figure_files)."""
    fig = cfg.spec.figures
    formats = ["png"] + [f for f in fig.format if f != "png"]
    return plots.figure_files(stem, draw, formats, fig.dpi, where=cfg.name)


register(Stage(
    name="decompose",
    requires=(),
    sections=lambda cfg: cfg.environment_json() + cfg.section_json("decomposition", "figures")
    + json.dumps(_goal(cfg)),
    compute=lambda cfg, up, ctx: once(decompose, cfg.environment,  # as validated (memo.py)
                                      cfg.spec.decomposition.method, _goal(cfg), _user_cells(cfg),
                                      cfg.spec.decomposition.min_angle,
                                      cfg.spec.decomposition.max_cell_diameter),
    files=lambda cfg, dec, up: {
        "cells.json": _json_bytes(artifacts.decomposition_to_json(dec, cfg.environment)),
        "summary.md": summaries.decomposition_summary(cfg.name, cfg.environment, dec).encode(),
        **_figure(cfg, "cells", lambda: plots.cells_figure(cfg.environment, dec, cfg.name)),
    },
    load=lambda d: artifacts.decomposition_from_json(_read_json(d / "cells.json")),
    counts=lambda dec: {"cells": len(dec.cells), "vertices": len(dec.vertices),
                        "shared_faces": len(dec.adjacency)},
    summary=lambda cfg, dec: summaries.decomposition_summary(cfg.name, cfg.environment, dec),
    help="partition the free space into strictly convex, conforming cells",
))

register(Stage(
    name="plan",
    requires=("decompose",),
    sections=lambda cfg: cfg.section_json("objective", "figures"),
    compute=lambda cfg, up, ctx: once(make_plan, up["decompose"], cfg.environment, cfg.objective),
    files=lambda cfg, plan, up: {
        "plan.json": _json_bytes(artifacts.plan_to_json(plan, up["decompose"])),
        **_figure(cfg, "plan", lambda: plots.plan_figure(cfg.environment, up["decompose"], plan,
                                                         cfg.name)),
    },
    load=lambda d: artifacts.plan_from_json(_read_json(d / "plan.json")),
    counts=lambda plan: {"cells": len(plan.cells),
                         "goal_cells": sum(p.mode == GOAL for p in plan.cells),
                         "cycle_cells": len(plan.cycle or ())},
    help="choose one exit face per cell (towards the goal, or around the patrol cycle)",
))


def _synth_verdict(cfg: MapConfig, ctrl, ctx: RunContext) -> None:
    bad = ctrl.infeasible
    if bad and not ctx.allow_infeasible and not ctx.refining:
        first = bad[0].violations[0]["message"] if bad[0].violations else (
            f"cell {bad[0].spec.id}: the solver finds the LP infeasible, but no constraint "
            "fails measurably at the cell's vertices (numerically ill-posed: gains, bounds "
            "and map size of very different magnitudes)")
        raise DesignError(f"{len(bad)} of {len(ctrl.cells)} cells are infeasible (see "
                          f"synthesize/summary.md); first: {first}; --allow-infeasible "
                          "continues anyway", where=cfg.name)


def _radius_figure(cfg: MapConfig, ctrl, up: dict) -> dict[str, bytes]:
    """With certified sets (the handoff design): the speed certified in every direction
    (``start_speed``, 5b). Else, for a model with radii (first order): the map coloured by
    each cell's design radius (margin design) or its largest radius (paper design),
    FORMULATION 4d; goal cells have 0."""
    if any(c.entry_set is not None for c in ctrl.cells):
        return _figure(cfg, "start_speed", lambda: plots.start_speed_figure(
            cfg.environment, up["decompose"], ctrl, cfg.name))
    if not ctrl.model.radii:
        return {}
    import numpy as np

    margin = ctrl.design == MARGIN
    vals = np.array([np.nan if c.status != OPTIMAL else
                     (c.rho_design if margin else (c.rho_max or 0.0)) for c in ctrl.cells])
    label = ("rho_design (landmark error tolerated, map units)" if margin
             else "rho* (largest landmark error any gains could tolerate, map units)")
    return _figure(cfg, "rho_design", lambda: plots.value_map_figure(
        cfg.environment, up["decompose"], vals, label, cfg.name))


def _design(cfg: MapConfig, up: dict, ctx: RunContext):
    try:
        return design_parallel(cfg.name, up["decompose"], up["plan"], cfg.spec, ctx.jobs,
                               progress=ctx.progress)
    except DesignError as err:  # a solver failure: name the map
        raise err.located(cfg.name) from None


register(Stage(
    name="synthesize",
    requires=("decompose", "plan"),
    sections=lambda cfg: cfg.section_json("dynamics", "gains", "synthesis", "figures"),
    compute=lambda cfg, up, ctx: _design(cfg, up, ctx),
    files=lambda cfg, ctrl, up: {
        "controllers.json": _json_bytes(artifacts.controllers_to_json(ctrl)),
        "summary.md": summaries.synthesis_summary(ctrl).encode(),
        **_radius_figure(cfg, ctrl, up),
    },
    load=lambda d: artifacts.controllers_from_json(_read_json(d / "controllers.json")),
    counts=lambda ctrl: {"cells": len(ctrl.cells),
                         "optimal": sum(c.status == OPTIMAL for c in ctrl.cells),
                         "infeasible": len(ctrl.infeasible)},
    help="solve the robust LP of every cell (CasADi conic, HiGHS) and break ties",
    verdict=_synth_verdict,
    summary=lambda cfg, ctrl: summaries.synthesis_summary(ctrl),
))


def _uncertified(rep, ctx: RunContext) -> list:
    """The certificates that fail the run (``--allow-infeasible`` excuses infeasible cells)."""
    return [c for c, st in zip(rep.certificates, rep.statuses, strict=True)
            if not c.certified and not (ctx.allow_infeasible and st != OPTIMAL)]


def _check_verdict(cfg: MapConfig, rep, ctx: RunContext) -> None:
    failed = _uncertified(rep, ctx)
    if failed and not ctx.refining:
        c = failed[0]
        raise DesignError(f"{len(failed)} cell(s) not certified (see check/summary.md); cell "
                          f"{c.cell}: {c.failures[0]}", where=cfg.name)


register(Stage(
    name="check",
    requires=("synthesize",),
    sections=lambda cfg: "",
    compute=lambda cfg, up, ctx: check_controllers(up["synthesize"], ctx.jobs),
    files=lambda cfg, rep, up: {
        "check.json": _json_bytes(artifacts.check_to_json(cfg.name, rep)),
        "summary.md": summaries.check_summary(cfg.name, rep).encode(),
    },
    load=lambda d: artifacts.check_from_json(_read_json(d / "check.json")),
    counts=lambda rep: {"cells": len(rep.certificates),
                        "certified": len(rep.certificates) - len(rep.failed)},
    help="certify every cell at the vertices (independent of the LP) and report poles",
    verdict=_check_verdict,
    summary=lambda cfg, rep: summaries.check_summary(cfg.name, rep),
))


def _refine(cfg: MapConfig, up: dict, ctx: RunContext):
    d = cfg.spec.decomposition
    size = d.min_cell_size if d.min_cell_size is not None else 1e-3 * cfg.environment.scale
    try:
        return refine(cfg.name, cfg.environment, cfg.objective, cfg.spec, up["decompose"],
                      up["plan"], up["synthesize"], up["check"], enabled=d.refine,
                      max_rounds=d.max_rounds, min_cell_size=size, max_cells=d.max_cells,
                      progress=_relabel(ctx.progress, "refine"))
    except DesignError as err:
        raise err.located(cfg.name) from None


def _relabel(progress, label: str):
    return lambda it, n, _label: progress(it, n, label)


def _refine_verdict(cfg: MapConfig, ref, ctx: RunContext) -> None:
    failed = _uncertified(ref.check, ctx)
    if failed:
        why = dict(ref.unresolved)
        c = failed[0]
        after = (f" after {ref.rounds} refinement round(s) ({ref.stopped})" if ref.enabled
                 else " (decomposition.refine is off)")
        raise DesignError(f"{len(failed)} of {len(ref.controllers.cells)} cell(s) not certified{after} "
                          f"(see refine/summary.md); first: {why.get(c.cell, c.cell)}",
                          where=cfg.name)


def _refine_files(cfg: MapConfig, ref, up) -> dict[str, bytes]:
    dec = ref.decomposition
    files = {
        "refinement.json": _json_bytes(artifacts.refinement_to_json(ref)),
        "cells.json": _json_bytes(artifacts.decomposition_to_json(dec, cfg.environment)),
        "plan.json": _json_bytes(artifacts.plan_to_json(ref.plan, dec)),
        "controllers.json": _json_bytes(artifacts.controllers_to_json(ref.controllers)),
        "check.json": _json_bytes(artifacts.check_to_json(cfg.name, ref.check)),
        "summary.md": summaries.refine_summary(cfg.name, ref).encode(),
    }
    if ref.rounds:
        files.update(_figure(cfg, "cells", lambda: plots.refinement_figure(
            cfg.environment, up["decompose"], ref, cfg.name)))
        files.update(_radius_figure(cfg, ref.controllers, {"decompose": dec}))
    return files


def _load_refine(d: Path):
    dec = artifacts.decomposition_from_json(_read_json(d / "cells.json"))
    return artifacts.refinement_from(
        _read_json(d / "refinement.json"), dec,
        artifacts.plan_from_json(_read_json(d / "plan.json")),
        artifacts.controllers_from_json(_read_json(d / "controllers.json")),
        artifacts.check_from_json(_read_json(d / "check.json")))


register(Stage(
    name="refine",
    requires=("decompose", "plan", "synthesize", "check"),
    sections=lambda cfg: cfg.section_json("decomposition", "figures"),
    compute=lambda cfg, up, ctx: _refine(cfg, up, ctx),
    files=_refine_files,
    load=_load_refine,
    counts=lambda ref: {"rounds": ref.rounds, "cells_before": ref.cells_before,
                        "cells": len(ref.decomposition.cells),
                        "certified": len(ref.check.certificates) - len(ref.check.failed)},
    help="split the cells that are infeasible or not certified; redo only the touched cells",
    verdict=_refine_verdict,
    summary=lambda cfg, ref: summaries.refine_summary(cfg.name, ref),
))


def _sim_verdict(cfg: MapConfig, sim, ctx: RunContext) -> None:
    bad = sim.failed
    if bad:
        raise DesignError(f"{len(bad)} of {len(sim.runs)} trajectories fail (see "
                          f"simulate/summary.md); first: {bad[0].trajectory.message}",
                          where=cfg.name)


def _final(up: dict):
    """The design the later stages use: the refine stage's decomposition, plan, controllers
    and check."""
    ref = up["refine"]
    return ref.decomposition, ref.plan, ref.controllers, ref.check


def _sim_files(cfg: MapConfig, sim, up) -> dict[str, bytes]:
    dec, plan, ctrl, _ = _final(up)
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    env = cfg.environment
    return {
        "summary.json": _json_bytes(artifacts.simulation_to_json(sim)),
        "summary.md": summaries.simulation_summary(sim).encode(),
        "trajectories.npz": artifacts.trajectories_npz(sim),
        **_figure(cfg, "trajectories",
                  lambda: plots.trajectories_figure(env, dec, plan, sim, cfg.name)),
        **_figure(cfg, "vector_field", lambda: plots.vector_field_figure(env, dec, ctrl, loops)),
        **_figure(cfg, "states", lambda: plots.states_figure(sim)),
    }


def _load_sim(d: Path):
    import numpy as np

    with np.load(d / "trajectories.npz") as npz:
        return artifacts.simulation_from(_read_json(d / "summary.json"), dict(npz))


register(Stage(
    name="simulate",
    requires=("refine",),
    sections=lambda cfg: cfg.section_json("simulation", "figures"),
    compute=lambda cfg, up, ctx: run_simulations(cfg.name, *_final(up)[:3], cfg.spec,
                                                 cfg.environment.scale, ctx.progress),
    files=_sim_files,
    load=_load_sim,
    counts=lambda sim: {"trajectories": len(sim.runs), "ok": len(sim.runs) - len(sim.failed)},
    help="simulate the switched closed loop exactly from every start; metrics and figures",
    verdict=_sim_verdict,
    summary=lambda cfg, sim: summaries.simulation_summary(sim),
))


def _deform_files(cfg: MapConfig, rep, up) -> dict[str, bytes]:
    dec, plan, _, _ = _final(up)
    sim = up["simulate"]
    files = {"deform.json": _json_bytes(artifacts.deform_to_json(rep)),
             "summary.md": summaries.deform_summary(rep).encode()}
    for d in rep.results:
        if d.kind == "jitter":
            files.update(_figure(cfg, d.name, lambda d=d: plots.jitter_figure(d, cfg.name)))
            continue
        last = d.variants[-1]
        files.update(_figure(cfg, d.name, lambda last=last: plots.deformation_figure(
            cfg.environment, dec, plan, sim, last, f"{cfg.name}: {last.label}")))
        if len(d.variants) > 1:
            files.update(_figure(cfg, f"{d.name}-sweep",
                                 lambda d=d: plots.sweep_figure(d, cfg.name)))
    return files


register(Stage(
    name="deform",
    requires=("refine", "simulate"),
    sections=lambda cfg: cfg.section_json("deformations", "simulation", "figures"),
    compute=lambda cfg, up, ctx: run_deformations(cfg, *_final(up)[:3], ctx.progress, ctx.jobs),
    files=_deform_files,
    load=lambda d: artifacts.LoadedDeform(_read_json(d / "deform.json"),
                                          (d / "summary.md").read_text(encoding="utf-8")),
    counts=lambda rep: {"deformations": len(artifacts.deform_names(rep))},
    help="reuse the stored gains on the map's deformations: certificates and simulations",
    summary=lambda cfg, rep: summaries.deform_summary(rep),
))


def _report(cfg: MapConfig, up: dict, prefix: str) -> bytes:
    deform = up.get("deform")
    dec, plan, ctrl, check = _final(up)
    return report_md(cfg, dec, plan, ctrl, check, up["simulate"], prefix, deform,
                     up["refine"]).encode()


register(Stage(
    name="report",
    requires=("refine", "simulate", "deform"),
    sections=lambda cfg: "",
    compute=lambda cfg, up, ctx: _report(cfg, up, ""),
    files=lambda cfg, value, up: {"report.md": _report(cfg, up, "../")},
    load=lambda d: (d.parent / "report.md").read_bytes(),
    counts=lambda value: {"bytes": len(value)},
    help="write OUT/<map>/report.md: every table and figure of the run in one file",
    publish=lambda cfg, value, up: {"report.md": value},
))


# ----------------------------------------------------------------------- pipeline file


class PipelineSpec(_Strict):
    """``pipelines/*.yaml``: which stages ``polyplan run`` executes, in order."""

    description: Str | None = None
    stages: Annotated[list[Str], BeforeValidator(_list)]


def load_pipeline(path: str | Path) -> list[str]:
    path = Path(path)
    spec = read_model(path, PipelineSpec, "a 'stages' list")
    if not spec.stages:
        raise ConfigError(f"the list is empty: name at least one stage (known: "
                          f"{', '.join(STAGES)})", where=f"{path}: stages")
    for i, s in enumerate(spec.stages):
        if not isinstance(s, str) or s not in STAGES:
            raise ConfigError(f"unknown stage {_clip(s)} (known: {', '.join(STAGES)})",
                              where=f"{path}: stages[{i}]")
    return spec.stages


def stage_order(selected: list[str] | None, until: str | None) -> list[str]:
    """The selected stages plus everything they need, in registry order, cut at ``until``."""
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


# --------------------------------------------------------------------------- running


def _refining(cfg: MapConfig, ctx: RunContext, order: list[str]) -> RunContext:
    from dataclasses import replace

    return replace(ctx, refining="refine" in order and cfg.spec.decomposition.refine)


def compute(cfg: MapConfig, until: str, ctx: RunContext | None = None) -> dict[str, Any]:
    """The values of the stages up to ``until``, computed in memory (no files, no cache)."""
    order = stage_order(None, until)
    ctx = _refining(cfg, ctx or RunContext(), order)
    values: dict[str, Any] = {}
    for name in order:
        stage = STAGES[name]
        values[name] = stage.compute(cfg, {r: values[r] for r in stage.requires}, ctx)
    return values


@dataclass
class StageReport:
    stage: str
    status: str  # "ran" | "skipped"
    folder: Path
    seconds: float
    counts: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        counts = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in self.counts.items())
        if self.status == "skipped":
            return (f"[{self.stage}] skipped: inputs unchanged ({counts}) -> {self.folder}/ "
                    "(--force reruns)")
        return f"[{self.stage}] ran in {self.seconds:.2f} s ({counts}) -> {self.folder}/"


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "polyplan": __version__}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = "not installed"
    try:
        import shapely

        out["geos"] = shapely.geos_version_string
    except Exception:  # noqa: BLE001 - informational only
        pass
    return out


def input_hash(cfg: MapConfig, stage: Stage, upstream_hashes: dict[str, str]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"stage": stage.name, "schema": ARTIFACT_SCHEMA,
                         "polyplan": __version__,
                         "upstream": [upstream_hashes[r] for r in stage.requires]}).encode())
    h.update(stage.sections(cfg).encode())
    return h.hexdigest()


#: Temporary and replaced names of this module's writes: ``.<name>.tmp-<pid>-<random>`` and
#: ``.<name>.old-<pid>-<random>``. Under the output folder's lock any such entry is left
#: over from a run that was killed, and is removed.
_SCRATCH = re.compile(r"\.(.+)\.(tmp|old)-\d+(-.*)?")
LOCK_NAME = ".lock"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _manifest_digest(manifest: dict) -> str:
    """SHA-256 of the manifest's own fields (all but this one): any edit is seen."""
    rest = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


def _cache_problem(folder: Path, digest: str) -> tuple[bool, str | None]:
    """(usable, why not): the manifest records ``digest`` and every file, including the
    files the stage published at the top of the map's folder, still has the SHA-256 the
    manifest records. ``why`` is None when there is nothing to say (no manifest yet, or
    the inputs changed)."""
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        return False, None
    try:
        data = _read_json(manifest)
        if not isinstance(data, dict):
            raise ValueError("not an object")
    except (OSError, ValueError):
        return False, "manifest.json is damaged"
    if data.get("input_hash") != digest:
        return False, None
    if data.get("manifest_sha256") != _manifest_digest(data):
        return False, "manifest.json is damaged (it does not match its own hash)"
    hashes = data.get("sha256")
    if not isinstance(hashes, dict) or sorted(hashes) != sorted(data.get("files", [])):
        return False, "the manifest records no file hashes"
    published = data.get("published", {})
    if not isinstance(published, dict):
        return False, "manifest.json is damaged"
    for base, table in ((folder, hashes), (folder.parent, published)):
        for fname, want in table.items():
            path = base / str(fname)
            if Path(str(fname)).name != fname or not path.is_file() or path.is_symlink():
                return False, f"{path.name} is missing"
            try:
                if _sha256(path) != want:
                    return False, f"{path.name} does not match its manifest (edited or damaged)"
            except OSError as err:
                return False, f"cannot read {path.name} ({err.strerror})"
    return True, None


def _inside(base: Path, path: Path) -> Path:
    """``path``, resolved, after checking that it lies under ``base`` (resolved): a name
    or a planted symlink must never send a write elsewhere."""
    b, p = base.resolve(), path.resolve()
    if p != b and b not in p.parents:
        raise PipelineError(f"refusing to write to {path}: it resolves to {p}, outside {b}",
                            where=str(base))
    return p


def _os_error(err: OSError, what: str) -> PipelineError:
    where = err.filename if err.filename is not None else what
    return PipelineError(f"cannot write the artifacts: {err.strerror or err}", where=str(where))


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_file_atomic(path: Path, data: bytes) -> None:
    """Write one file under a fresh temporary name (created exclusively: a planted file or
    symlink is never followed), then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-{os.getpid()}-")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomic(folder: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` into ``folder`` as one unit: a fresh temporary sibling (created
    exclusively) is filled, then renamed into place; the folder it replaces is renamed
    away first and removed after."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    pid = os.getpid()
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.tmp-{pid}-"))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        for name, data in files.items():
            with open(tmp / name, "xb") as f:
                f.write(data)
        if folder.is_symlink() or folder.exists():
            old = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.old-{pid}-"))
            os.rename(folder, old)  # replaces the empty placeholder
            os.rename(tmp, folder)
            if old.is_symlink():
                old.unlink()
            else:
                shutil.rmtree(old)
        else:
            os.rename(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_scratch(root: Path) -> list[str]:
    """Remove temporary and replaced entries left by killed runs (call under the lock)."""
    removed = []
    with contextlib.suppress(OSError):
        for entry in root.iterdir():
            if _SCRATCH.fullmatch(entry.name):
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        entry.unlink()
                removed.append(entry.name)
    return removed


@contextlib.contextmanager
def locked(root: Path, echo: Callable[[str], None] | None = None):
    """Hold ``root/.lock`` (fcntl.flock, exclusive) while writing under ``root``: a second
    run on the same output folder waits for the first. Leftovers of killed runs are
    removed once the lock is held."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC,
                     0o644)
    except OSError as err:
        raise _os_error(err, str(root)) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if echo is not None:
                echo(f"waiting: another polyplan run is writing {root}/")
            fcntl.flock(fd, fcntl.LOCK_EX)
        remove_scratch(root)
        yield
    finally:
        os.close(fd)


def run(cfg: MapConfig, out: str | Path = "artifacts", stages: list[str] | None = None,
        until: str | None = None, force: bool = False,
        echo: Callable[[str], None] | None = None,
        ctx: RunContext | None = None) -> list[StageReport]:
    """Run the stages for one validated map, skipping those whose inputs did not change
    and whose files still match their manifest (else they are recomputed, saying why).

    Every write lands under ``out``; the map's folder is locked for the run. A stage
    whose verdict fails (e.g. infeasible cells) has written its artifacts; the
    :class:`DesignError` is raised after them and the later stages do not run."""
    out = Path(out)
    root = out / cfg.name
    order = stage_order(stages, until)
    ctx = _refining(cfg, ctx or RunContext(), order)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _os_error(err, str(out)) from None
    _inside(out, root)
    if echo is not None and cfg.name_note:
        echo(f"note: {cfg.name_note}")
    with locked(root, echo):
        return _run_locked(cfg, out, root, order, force, echo, ctx)


def _run_locked(cfg, out: Path, root: Path, order: list[str], force: bool, echo, ctx):
    values: dict[str, Any] = {}
    hashes: dict[str, str] = {}
    reports = []
    for name in order:
        stage = STAGES[name]
        folder = root / name
        _inside(out, folder)
        digest = input_hash(cfg, stage, hashes)
        hashes[name] = digest
        up = {r: values[r] for r in stage.requires}
        cached, why = (False, None) if force else _cache_problem(folder, digest)
        if cached:
            try:
                values[name] = stage.load(folder)
            except Exception as err:  # noqa: BLE001 - any damage means: compute it again
                cached, why = False, f"cannot read the files back ({type(err).__name__})"
        if cached:
            rep = StageReport(name, "skipped", folder, 0.0, stage.counts(values[name]))
        else:
            if why and echo is not None:
                echo(f"[{name}] recomputing: {why}")
            t0 = time.perf_counter()
            take_reused()
            value = stage.compute(cfg, up, ctx)
            seconds = time.perf_counter() - t0 + take_reused()  # + validation's share
            files = stage.files(cfg, value, up)
            published = stage.publish(cfg, value, up) if stage.publish is not None else {}
            counts = stage.counts(value)
            manifest = {
                "stage": name, "map": cfg.name, "map_file": str(cfg.path),
                "input_hash": digest, "upstream": {r: hashes[r] for r in stage.requires},
                "wall_time_s": round(seconds, 6), "counts": counts,
                "files": sorted(files),
                "sha256": {f: hashlib.sha256(files[f]).hexdigest() for f in sorted(files)},
                "published": {f: hashlib.sha256(d).hexdigest() for f, d in published.items()},
                "packages": package_versions(),
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            }
            manifest["manifest_sha256"] = _manifest_digest(manifest)
            files["manifest.json"] = _json_bytes(manifest)
            try:
                for fname, data in published.items():  # files at the top of the map's folder
                    write_file_atomic(root / fname, data)
                write_atomic(folder, files)
            except OSError as err:
                raise _os_error(err, str(folder)) from None
            values[name] = value
            rep = StageReport(name, "ran", folder, seconds, counts)
        reports.append(rep)
        if echo is not None:
            echo(rep.line())
            if rep.status == "ran" and stage.summary is not None and ctx.verbose:
                echo(stage.summary(cfg, values[name]))
        if stage.verdict is not None:
            try:
                stage.verdict(cfg, values[name], ctx)
            except DesignError as err:
                if not ctx.keep_going:
                    if "report" in order:  # a failed design still gets its report.md
                        _failure_report(cfg, out, root, err, values)
                    raise
                if echo is not None:
                    echo(f"[{name}] {err} (continuing)")
    return reports


def _failure_report(cfg: MapConfig, out: Path, root: Path, err: DesignError,
                    values: dict[str, Any]) -> None:
    """``OUT/<map>/report.md`` for a run stopped by a failed verdict: what failed, and the
    summaries and figures of the stages that ran (only files that exist are linked)."""
    from .report import failure_report_md

    present = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
    text = failure_report_md(cfg, err, values, present)
    _inside(out, root / "report.md")
    try:
        write_file_atomic(root / "report.md", text.encode())
    except OSError as e:
        raise _os_error(e, str(root)) from None
