"""Running the stages: in memory (:func:`compute`) or with artifacts, manifests and the
cache under an output folder (:func:`run`). Generic: everything stage-specific is in the
stage's file (``polyplan/stages/``)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import DesignError
from ..memo import take_reused
from . import files as io
from . import registry
from .cache import cache_problem, input_hash, make_manifest
from .stage import RunContext, json_bytes
from .writer import Writers

if TYPE_CHECKING:
    from ..config import MapConfig


def _settings(cfg: MapConfig, order: list[str]) -> dict[str, Any]:
    """Every stage's settings, built from the map (all a stage sees of it)."""
    return {name: registry.STAGES[name].settings(cfg) for name in order}


def _context(ctx: RunContext | None, order: list[str], settings: dict[str, Any]) -> RunContext:
    """``ctx`` with ``refining`` set when a stage of the run takes over the verdicts."""
    takes = any(registry.STAGES[n].takes_verdicts is not None
                and registry.STAGES[n].takes_verdicts(settings[n]) for n in order)
    return dataclasses.replace(ctx or RunContext(), refining=takes)


def compute(cfg: MapConfig, until: str, ctx: RunContext | None = None) -> dict[str, Any]:
    """The values of the stages up to ``until``, computed in memory (no files, no cache)."""
    order = registry.stage_order(None, until)
    settings = _settings(cfg, order)
    ctx = _context(ctx, order, settings)
    values: dict[str, Any] = {}
    for name in order:
        stage = registry.STAGES[name]
        with ctx.heartbeat(f"[{name}]"):
            values[name] = stage.compute(settings[name],
                                         {r: values[r] for r in stage.requires}, ctx)
    return values


def input_hashes(cfg: MapConfig, until: str) -> dict[str, str]:
    """Every stage's input hash up to ``until``, as :func:`run` computes them and the
    stages' ``manifest.json`` record them (``input_hash``)."""
    order = registry.stage_order(None, until)
    settings = _settings(cfg, order)
    hashes: dict[str, str] = {}
    for name in order:
        hashes[name] = input_hash(registry.STAGES[name], settings[name], hashes)
    return hashes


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
    order = registry.stage_order(stages, until)
    settings = _settings(cfg, order)
    ctx = _context(ctx, order, settings)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise io.os_error(err, str(out)) from None
    io.inside(out, root)
    if echo is not None and cfg.name_note:
        echo(f"note: {cfg.name_note}")
    for note in cfg.environment.notes if echo is not None else ():
        echo(f"note: {note}")
    with io.locked(root, echo):
        return _run_locked(cfg, out, root, order, settings, force, echo, ctx)


def _write_stage(stage, cfg: MapConfig, s, value, up: dict[str, Any], root: Path,
                 folder: Path, digest: str, up_hashes: dict[str, str], seconds: float,
                 counts: dict[str, Any]) -> None:
    """Encode a stage's value and write its folder (and its files at the top of the map's
    folder) with its manifest: in the run's process, or in a child (``writer.py``)."""
    files = stage.files(s, value, up)
    published = stage.publish(s, value, up) if stage.publish is not None else {}
    manifest = make_manifest(stage.name, cfg.name, str(cfg.path), digest, up_hashes, seconds,
                             counts, files, published)
    files["manifest.json"] = json_bytes(manifest)
    try:
        for fname, data in published.items():  # files at the top of the map's folder
            io.write_file_atomic(root / fname, data)
        io.write_atomic(folder, files)
    except OSError as err:
        raise io.os_error(err, str(folder)) from None


def _run_locked(cfg: MapConfig, out: Path, root: Path, order: list[str],
                settings: dict[str, Any], force: bool, echo, ctx: RunContext):
    writers = Writers()
    try:
        reports = _run_stages(cfg, out, root, order, settings, force, echo, ctx, writers)
    except BaseException:
        with contextlib.suppress(Exception):  # the run's own error is the one to report
            writers.wait()
        raise
    with ctx.heartbeat("[writing the artifacts]"):
        writers.wait()
    return reports


def _run_stages(cfg: MapConfig, out: Path, root: Path, order: list[str],
                settings: dict[str, Any], force: bool, echo, ctx: RunContext,
                writers: Writers):
    values: dict[str, Any] = {}
    hashes: dict[str, str] = {}
    reports = []
    for name in order:
        with ctx.heartbeat(f"[{name}]"):  # a line now and then while the stage works
            rep = _run_stage(cfg, out, root, name, settings, force, echo, ctx, writers,
                             values, hashes)
        reports.append(rep)
        stage = registry.STAGES[name]
        s = settings[name]
        if echo is not None:
            echo(rep.line())
            if rep.status == "ran" and stage.summary is not None and ctx.verbose:
                echo(stage.summary(s, values[name]))
        if stage.verdict is not None:
            try:
                stage.verdict(s, values[name], ctx)
            except DesignError as err:
                if not ctx.keep_going:
                    writers.wait()  # the stages' files first: the report links them
                    _failure_files(out, root, err, values, order, settings)
                    raise
                if echo is not None:
                    echo(f"[{name}] {err} (continuing)")
    return reports


def _run_stage(cfg: MapConfig, out: Path, root: Path, name: str, settings: dict[str, Any],
               force: bool, echo, ctx: RunContext, writers: Writers,
               values: dict[str, Any], hashes: dict[str, str]) -> StageReport:
    """One stage of :func:`run`: read back from its folder when its inputs did not change
    and its files match their manifest, else computed and handed to the writers. Sets
    ``values[name]`` and ``hashes[name]``."""
    stage = registry.STAGES[name]
    s = settings[name]
    folder = root / name
    io.inside(out, folder)
    digest = input_hash(stage, s, hashes)
    hashes[name] = digest
    up = {r: values[r] for r in stage.requires}
    cached, why = (False, None) if force else cache_problem(folder, digest)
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
        value = stage.compute(s, up, ctx)
        seconds = time.perf_counter() - t0 + take_reused()  # + validation's share
        counts = stage.counts(value)
        job = functools.partial(_write_stage, stage, cfg, s, value, up, root, folder,
                                digest, {r: hashes[r] for r in stage.requires}, seconds,
                                counts)
        writers.submit(name, job, int(counts.get("cells", 0) or 0))
        values[name] = value
        rep = StageReport(name, "ran", folder, seconds, counts)
    return rep


def _failure_files(out: Path, root: Path, err: DesignError, values: dict[str, Any],
                   order: list[str], settings: dict[str, Any]) -> None:
    """A run stopped by a failed verdict: the stages of the run with ``on_failure`` (the
    report stage: ``report.md`` saying what failed, with the summaries and figures of the
    stages that ran) publish their files at the top of the map's folder."""
    for name in order:
        stage = registry.STAGES[name]
        if stage.on_failure is None:
            continue
        present = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
        for fname, data in stage.on_failure(settings[name], err, values, present).items():
            io.inside(out, root / fname)
            try:
                io.write_file_atomic(root / fname, data)
            except OSError as e:
                raise io.os_error(e, str(root)) from None
