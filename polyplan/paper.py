"""`polyplan paper`: the paper's experiments as one pipeline file and one report.

Part of the pipeline layer (it reads pipeline files and writes artifacts): every
experiment is a normal run of the default stages on its map, with the experiment's
deformations in place of the map's own, under ``OUT/paper/<experiment>/``; then
``OUT/paper/report.md`` states, per experiment, whether the stored controller is still
certified and still arrives, and where it stops working.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from pydantic import model_validator

from .config import (
    NAME_RULE,
    DeformationSpec,
    List,
    MapConfig,
    MapSpec,
    Str,
    _clip,
    _Strict,
    check_objective,
    is_name,
    load_map,
    load_model,
    read_model,
)
from .errors import PolyplanError
from .models import model_for
from .pipeline import RunContext, inside, locked, os_error, run, write_file_atomic
from .vocab import MARGIN

PAPER_STAGES = ["decompose", "plan", "synthesize", "check", "refine", "simulate", "deform",
                "report"]


class ExperimentSpec(_Strict):
    name: Str
    title: Str
    map: Str
    deformations: List(DeformationSpec)

    @model_validator(mode="after")
    def _safe_name(self) -> ExperimentSpec:
        if not is_name(self.name):  # it names the folder OUT/paper/<name>/
            raise ValueError(f"name {_clip(self.name)} must be {NAME_RULE} (it names the "
                             "folder OUT/paper/<name>/)")
        return self


class PaperSpec(_Strict):
    description: Str | None = None
    experiments: List(ExperimentSpec)

    @model_validator(mode="after")
    def _unique(self) -> PaperSpec:
        names = [e.name for e in self.experiments]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"experiment names must be unique; repeated: {', '.join(dup)}")
        return self


def load_paper(path: Path) -> PaperSpec:
    return read_model(path, PaperSpec, "'experiments'")


def _experiment_config(path: Path, i: int, exp: ExperimentSpec) -> MapConfig:
    where = f"{path}: experiments[{i}] ({exp.name})"
    try:
        cfg = load_map((path.parent / exp.map).resolve())
    except PolyplanError as err:
        raise err.located(where) from None
    data = cfg.spec.model_dump(mode="json", by_alias=True)
    data["deformations"] = [d.model_dump(mode="json", by_alias=True, exclude_none=True)
                            for d in exp.deformations]
    # the paper's cells: its experiments deform the decomposition it drew, unrefined (a
    # cell that fails shows the design's limits instead of being split away)
    data.setdefault("decomposition", {})["refine"] = False
    spec = load_model(MapSpec, where, data=data)
    try:
        check_objective(spec, cfg.environment)
    except PolyplanError as err:
        raise err.located(where) from None
    return MapConfig(cfg.path, cfg.name, spec, cfg.environment, cfg.name_note)


def run_paper(path: str | Path, out: str | Path = "artifacts", force: bool = False,
              echo=print, ctx: RunContext | None = None) -> Path:
    path = Path(path)
    spec = load_paper(path)
    # the paper's figures use the paper's design (FORMULATION 4a/4b, no margins)
    cfgs = [_experiment_config(path, i, e).with_synthesis(design="paper")
            for i, e in enumerate(spec.experiments)]
    out = Path(out)
    root = out / "paper"
    for exp in spec.experiments:
        inside(out, root / exp.name)
        inside(out, root / f"{exp.name}-margin")
    sections = []
    ctx = dataclasses.replace(ctx or RunContext(), keep_going=True)  # report every experiment
    with locked(root, echo):
        for exp, cfg in zip(spec.experiments, cfgs, strict=True):
            echo(f"== experiment {exp.name}: {exp.title}")
            run(cfg, out=root / exp.name, stages=PAPER_STAGES, force=force,
                echo=echo, ctx=ctx)
            text = _section(exp, cfg, root / exp.name / cfg.name)
            if MARGIN in model_for(cfg.spec.dynamics.order).designs:  # and with the margin design
                echo(f"== experiment {exp.name}, margin design")
                mcfg = cfg.with_synthesis(design="margin")
                mout = root / f"{exp.name}-margin"
                run(mcfg, out=mout, stages=PAPER_STAGES, force=force, echo=echo, ctx=ctx)
                text += "\n" + _margin_lines(exp, mcfg, mout / cfg.name)
            sections.append(text)
        text = "\n".join([f"# The paper's experiments ({path.name})", "",
                          spec.description or "", "", *sections])
        try:
            write_file_atomic(root / "report.md", text.encode())
        except OSError as err:
            raise os_error(err, str(root)) from None
    echo(f"[paper] report -> {root / 'report.md'}")
    return root / "report.md"


def _limit_text(lim) -> str:
    return "fails from the first step" if lim is None else f"certified up to {100 * lim:.0f}% of the move"


def _last_variants(dd: dict) -> list[dict]:
    """A deformation's variant, or a sweep's last step."""
    vs = dd["variants"]
    return vs if len(vs) == 1 else vs[-1:]


def _margin_lines(exp: ExperimentSpec, cfg: MapConfig, d: Path) -> str:
    """The same experiment with the margin design (FORMULATION 4d): verdicts only."""
    deform = json.loads((d / "deform" / "deform.json").read_text())
    check = json.loads((d / "refine" / "check.json").read_text())  # the final design
    rel = f"{exp.name}-margin/{cfg.name}"
    lines = [f"With polyplan's default, the **margin design**: undeformed, "
             f"{check['certified_cells']} of {check['cells_total']} cells certified "
             f"(full run: [report]({rel}/report.md)).", ""]
    for dd in deform["deformations"]:
        for v in _last_variants(dd):
            verdict = "still certified" if v["all_certified"] else (
                f"not certified ({v['exit_certified']} of {v['exit_cells']} exit cells)")
            lines.append(f"* **{v['label']}** (margin design): {verdict}.")
            lines += [f"  * {f}" for f in v["failures"][:2]]
        if len(dd["variants"]) > 1:
            lines.append(f"* **{dd['name']}** sweep (margin design): {_limit_text(dd['limit'])}")
    return "\n".join(lines) + "\n"


def _section(exp: ExperimentSpec, cfg: MapConfig, d: Path) -> str:
    rel = f"{exp.name}/{cfg.name}"
    deform = json.loads((d / "deform" / "deform.json").read_text())
    check = json.loads((d / "refine" / "check.json").read_text())  # the final design
    sim = json.loads((d / "simulate" / "summary.json").read_text())
    ok = sum(t["status"] != "failed" for t in sim["trajectories"])
    lines = [f"## {exp.title}", "",
             f"Map `{cfg.path.name}` (order {cfg.spec.dynamics.order}, the paper's design "
             "without margins): undeformed, "
             f"{check['certified_cells']} of {check['cells_total']} cells certified and "
             f"{ok} of {len(sim['trajectories'])} trajectories safe "
             f"(full run: [report]({rel}/report.md)).", ""]
    for dd in deform["deformations"]:
        vs = dd["variants"]
        for v in _last_variants(dd):
            s = v["simulation"]
            arrive = ("not simulated (invalid deformation)" if s is None else
                      f"{s['ok']} of {s['trajectories']} trajectories still safe and "
                      f"{'arriving' if sim['objective'] == 'stabilize' else 'patrolling'}")
            verdict = "still certified" if v["all_certified"] else (
                f"not certified ({v['certified_cells']} of {v['cells']} cells)")
            lines.append(f"* **{v['label']}**: {verdict}; {arrive}.")
            lines += [f"  * {f}" for f in v["failures"][:3]]
        if len(vs) > 1:
            steps = ", ".join(f"{100 * v['magnitude']:.0f}%: {v['certified_cells']}/{v['cells']}"
                              for v in vs)
            lines.append(f"* **{dd['name']}** sweep (certified cells per step: {steps}): "
                         + _limit_text(dd["limit"]))
            lines += ["", f"![{dd['name']} sweep]({rel}/deform/{dd['name']}-sweep.png)"]
        lines += ["", f"![{dd['name']}]({rel}/deform/{dd['name']}.png)", ""]
    return "\n".join(lines)
