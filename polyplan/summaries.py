"""Human-readable summaries (Markdown tables) of stage results, for stdout and summary.md."""

from __future__ import annotations

from .certify import CheckReport, fmt_poles


def _f(x, digits=4) -> str:
    if x is None:
        return "—"
    return f"{x + 0.0:.{digits}g}"  # + 0.0 turns -0 into 0


def _slacks(c) -> str:
    s = c.slacks
    parts = []
    if s.get("beta") is not None:
        parts.append(f"β {_f(s['beta'], 3)}")
    parts.append(f"S_l {_f(s['S_l'], 3)}")
    if s["S_b"]:
        parts.append(f"max S_b {_f(max(s['S_b']), 3)}")
    if s.get("S_w"):
        parts.append(f"max S_w {_f(max(s['S_w']), 3)}")
    return ", ".join(parts)


def synthesis_summary(ctrl) -> str:
    st = ctrl.stats
    n = len(ctrl.cells)
    bad = ctrl.infeasible
    lines = [
        f"# Synthesis: {ctrl.map} (order {ctrl.order}, {ctrl.formulation} LP, {ctrl.solver} + "
        f"{ctrl.tiebreak_solver} tie-break)",
        "",
        f"Gains: {', '.join(f'{k} = {v}' for k, v in ctrl.gains.items())}. "
        f"{n - len(bad)} of {n} cells optimal, {len(bad)} infeasible. "
        f"Wall time {st.get('wall_time_s', 0):.3f} s ({1e3 * st.get('wall_time_s', 0) / max(n, 1):.2f}"
        f" ms per cell), {st.get('solver_time_s', 0):.3f} s inside the LP solver and "
        f"{st.get('tiebreak_time_s', 0):.3f} s inside the tie-break solver, "
        f"{st.get('solver_builds', 0)} solver structures built.",
        "",
        "| cell | mode | status | objective | slacks | solve ms |",
        "|---:|---|---|---:|---|---:|",
    ]
    for c in ctrl.cells:
        mode = c.spec.mode if c.spec.mode == "goal" else f"exit f{c.spec.exit_face}→{c.spec.next_cell}"
        lines.append(f"| {c.spec.id} | {mode} | {c.status} | {_f(c.objective, 6)} | {_slacks(c)} "
                     f"| {1e3 * c.solve_time:.2f} |")
    if bad:
        lines += ["", "## Infeasible cells", ""]
        for c in bad:
            for v in c.violations:
                lines.append(f"* {v['message']}")
    return "\n".join(lines) + "\n"


def check_summary(name: str, rep: CheckReport) -> str:
    n = len(rep.certificates)
    ok = n - len(rep.failed)
    lines = [
        f"# Check: {name}",
        "",
        "Transversal dynamics (FORMULATION 6): "
        + "; ".join(f"{k} poles {fmt_poles(p)}" for k, p in rep.gain_poles.items()) + ".",
        "",
        f"{ok} of {n} cells certified.",
        "",
        "| cell | mode | certified | progress | clf | barrier | input | velocity | "
        "landmark error margin | closed-loop poles |",
        "|---:|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for c, status in zip(rep.certificates, rep.statuses, strict=True):
        cert = "yes" if c.certified else ("no (infeasible)" if status != "optimal" else "**no**")
        lines.append(
            f"| {c.cell} | {c.mode} | {cert} | {_f(c.worst('progress'))} | {_f(c.worst('clf'))} | "
            f"{_f(c.worst('barrier'))} | {_f(c.worst('input'))} | {_f(c.worst('velocity'))} | "
            f"{_f(c.measurement_margin, 3)} | {fmt_poles(c.poles)} |")
    fails = [(c, f) for c in rep.certificates for f in c.failures]
    if fails:
        lines += ["", "## Failures", ""] + [f"* cell {c.cell}: {f}" for c, f in fails]
    lines += ["", "Margins are the worst value of each constraint over the vertices with its "
              "slack set to zero, negated: positive means the constraint holds with room. "
              "The landmark error margin is the largest error |delta y_j|_inf of the landmark "
              "measurements for which every constraint of the cell still holds."]
    return "\n".join(lines) + "\n"


def simulation_summary(sim) -> str:
    n = len(sim.runs)
    bad = sim.failed
    vb = sim.velocity_bound
    lines = [
        f"# Simulation: {sim.map} (order {sim.order}, {sim.objective})",
        "",
        f"{n - len(bad)} of {n} trajectories "
        f"{'arrive' if sim.objective == 'stabilize' else 'patrol'} safely. Time limit "
        f"{sim.time_limit:.6g}, arrival tolerance {sim.arrival_tol:.3g}. Input bound "
        f"{_f(sim.input_bound)}" + (f", velocity bound {_f(vb)}" if vb else "") + ".",
        "",
        "| # | start | status | time | path length | cells | min barrier | max input | "
        "max speed | laps | lap period | last lap-to-lap distance |",
        "|---:|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for i, r in enumerate(sim.runs):
        m = r.metrics
        s = r.trajectory.start
        cells = " ".join(map(str, m.cells[:12])) + (" …" if len(m.cells) > 12 else "")
        last = m.lap_distances[-1] if m.lap_distances else None
        lines.append(
            f"| {i} | ({s[0]:.4g}, {s[1]:.4g}) | {r.trajectory.status} | {_f(m.time, 6)} | "
            f"{_f(m.path_length)} | {cells} | {_f(m.min_barrier, 3)} | {_f(m.max_input, 3)} | "
            f"{_f(m.max_speed, 3)} | {m.laps if sim.objective == 'patrol' else '—'} | "
            f"{_f(m.lap_period)} | {_f(last, 3)} |")
    if bad:
        lines += ["", "## Failures", ""] + [f"* {r.trajectory.message}" for r in bad]
    lines += ["", "min barrier: the smallest h_i = b_i - a_i.x over the barrier faces of the "
              "current cell along the trajectory (>= 0: never outside). Patrol: lap-to-lap "
              "distance is between consecutive crossings of the lap cell's exit face."]
    return "\n".join(lines) + "\n"


def deform_summary(rep) -> str:
    lines = [f"# Deformations: {rep.map}", ""]
    if not rep.results:
        return "\n".join(lines + ["The map lists no deformations."]) + "\n"
    lines += ["Stored gains reused on the deformed cells (landmarks move with the vertices); "
              "certificate of FORMULATION 5 re-evaluated, deformed map simulated.", "",
              "| deformation | certified cells | invalid cells | worst clf | worst barrier | "
              "worst input | simulation |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for d in rep.results:
        if d.kind == "jitter":
            curve = ", ".join(f"r = {r:.3g}: {100 * f:.0f}%" for r, f in d.jitter_curve)
            curve += " (exit cells); goal cells, practical criterion: " + ", ".join(
                f"{100 * f:.0f}%" for _, f in d.goal_curve)
            lines.append(f"| {d.name} (jitter) | fraction of samples with every exit cell "
                         f"certified: {curve} | | | | | — |")
            continue
        for v in d.variants:
            sim = "—" if v.simulation is None else (
                f"{len(v.simulation.runs) - len(v.simulation.failed)} of {len(v.simulation.runs)}"
                " safe" + (f" ({v.skipped_starts} starts outside)" if v.skipped_starts else ""))
            goals = f"; goal cells {v.goal_practical} of {v.goal_cells} (practical)" \
                if v.goal_cells else ""
            lines.append(f"| {v.label} | exit cells {v.exit_certified} of {v.exit_cells}{goals} | "
                         f"{len(v.invalid)} | "
                         f"{_f(v.worst.get('clf'), 3)} | {_f(v.worst.get('barrier'), 3)} | "
                         f"{_f(v.worst.get('input'), 3)} | {sim} |")
        if len(d.variants) > 1:
            lim = d.limit
            lines.append(f"| {d.name}: certified up to | "
                         f"{'none of the steps' if lim is None else f'{100 * lim:.0f}% of the move'}"
                         " | | | | | |")
    fails = [(d.name, v.label, f) for d in rep.results if d.kind != "jitter" for v in d.variants
             for f in v.failures[:3]]
    if fails:
        lines += ["", "## Where it stops working", ""] + [f"* {lab}: {f}" for _, lab, f in fails]
    return "\n".join(lines) + "\n"
