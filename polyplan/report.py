"""The run report: one Markdown file with the map, every stage's table and every figure."""

from __future__ import annotations

from . import summaries
from .planning import describe_objective
from .poles import fmt_poles


def _demote(md: str) -> str:
    """Stage summaries start with '# '; inside the report they become sections."""
    return "\n".join(("#" + line) if line.startswith("#") else line for line in md.splitlines())


def report_md(cfg, dec, plan, ctrl, check, sim, prefix: str = "", deform=None,
              ref=None) -> str:
    """``prefix`` is where the stage folders are, relative to the report file; ``dec``,
    ``plan``, ``ctrl`` and ``check`` are the final (refined) design, ``ref`` the refine
    stage's value."""
    env = cfg.environment
    what = describe_objective(cfg.objective)
    certified = len(check.certificates) - len(check.failed)
    ok = len(sim.runs) - len(sim.failed)
    lines = [
        f"# polyplan report: {cfg.name}",
        "",
        f"Map file `{cfg.path}`: boundary of {len(env.boundary)} vertices, {len(env.holes)} "
        f"hole(s), free area {env.area:.6g}; objective: {what}; {cfg.spec.dynamics.robot.selector}.",
        "",
        "| stage | result |",
        "|---|---|",
        f"| decompose | {ref.cells_before if ref else len(dec.cells)} strictly convex cells "
        f"({dec.method}) |",
        *([f"| refine | {_refine_row(ref)} |"] if ref is not None else []),
        f"| plan | {sum(p.mode == 'goal' for p in plan.cells)} goal cells"
        + (f", cycle of {len(plan.cycle)} cells" if plan.cycle else "") + " |",
        f"| synthesize | {len(ctrl.cells) - len(ctrl.infeasible)} of {len(ctrl.cells)} cells "
        "optimal |",
        f"| check | {certified} of {len(check.certificates)} cells certified; transversal poles "
        + "; ".join(f"{k} {fmt_poles(p)}" for k, p in check.gain_poles.items()) + " |",
        f"| simulate | {ok} of {len(sim.runs)} trajectories safe and "
        f"{'arriving' if sim.objective == 'stabilize' else 'patrolling'}"
        + _clearance_note(sim) + " |",
        "",
        "## Decomposition",
        "",
        f"![cells]({prefix}decompose/cells.png)",
        "",
        *([_demote(summaries.refine_summary(cfg.name, ref)), "",
           f"![refined cells]({prefix}refine/cells.png)", ""]
          if ref is not None and ref.rounds else []),
        "## Plan",
        "",
        *(["The plan of the first decomposition (the refined plan is "
           f"`{prefix}refine/plan.json`):", ""] if ref is not None and ref.rounds else []),
        "",
        f"![plan]({prefix}plan/plan.png)",
        "",
        _demote(summaries.synthesis_summary(ctrl)),
        "",
        *([f"![design radius per cell]({prefix}"
           f"{'refine' if ref is not None and ref.rounds else 'synthesize'}/rho_design.png)", ""]
          if ctrl.model.radii else []),
        *([f"![certified start speed]({prefix}"
           f"{'refine' if ref is not None and ref.rounds else 'synthesize'}/start_speed.png)", ""]
          if any(c.entry_set is not None for c in ctrl.cells) else []),
        _demote(summaries.check_summary(cfg.name, check)),
        "",
        _demote(summaries.simulation_summary(sim)),
        "",
        f"![trajectories]({prefix}simulate/trajectories.png)",
        "",
        f"![vector field]({prefix}simulate/vector_field.png)",
        "",
        f"![states]({prefix}simulate/states.png)",
        "",
    ]
    if deform is not None:
        from .artifacts import LoadedDeform, deform_names

        names = deform_names(deform)
        # read back (the stage was skipped): the summary it wrote from the full value
        text = _demote(deform.summary if isinstance(deform, LoadedDeform)
                       else summaries.deform_summary(deform))
    else:
        names, text = [], None
    if names:
        lines += [text, ""]
        for name, _kind, sweep in names:
            lines += [f"![{name}]({prefix}deform/{name}.png)", ""]
            if sweep:
                lines += [f"![{name} sweep]({prefix}deform/{name}-sweep.png)", ""]
    return "\n".join(lines)


def _refine_row(ref) -> str:
    if not ref.enabled:
        return "off (decomposition.refine: false)"
    if not ref.rounds:
        return "nothing to refine: every cell certified as decomposed"
    return (f"{ref.rounds} round(s): {ref.cells_before} -> {len(ref.decomposition.cells)} cells, "
            f"{ref.resolved_cells} solved again, {ref.reused_cells} kept "
            f"({summaries.stopped_label(ref)})")


def failure_report_md(cfg, err, values: dict, present: set[str]) -> str:
    """The report of a run that stopped at a failed verdict: the failure first, then every
    stage that ran (its summary), with only the figures in ``present`` (paths relative to
    the map's folder) linked."""
    lines = [f"# polyplan report: {cfg.name} — the design failed", "",
             f"**{err.detail}**", "",
             f"Map file `{cfg.path}`; objective: {describe_objective(cfg.objective)}; "
             f"{cfg.spec.dynamics.robot.selector}. The stages after the failed one did not run; "
             "every stage below wrote its artifacts.", ""]
    figures = {"decompose": ["cells"], "plan": ["plan"], "synthesize": ["rho_design", "start_speed"],
               "refine": ["cells"],
               "simulate": ["trajectories", "vector_field", "states"]}
    summary = {"synthesize": lambda v: summaries.synthesis_summary(v),
               "check": lambda v: summaries.check_summary(cfg.name, v),
               "refine": lambda v: summaries.refine_summary(cfg.name, v),
               "simulate": lambda v: summaries.simulation_summary(v)}
    for name, value in values.items():
        lines += [f"## {name}", ""]
        if name in summary:
            lines += [_demote(_demote(summary[name](value))), ""]
        for stem in figures.get(name, []):
            rel = f"{name}/{stem}.png"
            if rel in present:
                lines += [f"![{stem}]({rel})", ""]
        if f"{name}/summary.md" in present:
            lines += [f"Details: [`{name}/summary.md`]({name}/summary.md).", ""]
    return "\n".join(lines)


def _clearance_note(sim) -> str:
    """The unicycle: the body's smallest clearance to the walls over every trajectory."""
    runs = [r for r in sim.runs if getattr(r, "body", None) is not None]
    if not runs or len(runs) != len(sim.runs):
        return ""
    return f"; smallest body clearance {min(float(r.body.clearance.min()) for r in runs):.4g}"

