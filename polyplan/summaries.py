"""Human-readable summaries (Markdown tables) of stage results, for stdout and summary.md."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from .poles import fmt_poles
from .vocab import EXIT, GOAL, MARGIN, OPTIMAL

if TYPE_CHECKING:  # (the certificates import scipy.optimize: not for a decompose summary)
    from .certify import CheckReport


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


def margin_stats(ctrl) -> dict | None:
    """FORMULATION 4d per map: min, median and max of rho_design over the exit cells, and
    the cell that limits it (None without exit cells)."""
    import numpy as np

    cells = [c for c in ctrl.cells if c.spec.mode == EXIT and c.status == OPTIMAL]
    if not cells:
        return None
    r = np.array([c.rho_design for c in cells])
    low = cells[int(np.argmin(r))]
    return {"min": float(r.min()), "median": float(np.median(r)), "max": float(r.max()),
            "limiting_cell": low.spec.id}


def margin_line(ctrl) -> str:
    """One sentence on the design and its radii."""
    design = getattr(ctrl, "design", "paper")
    st = margin_stats(ctrl)
    if design != MARGIN:
        return (f"Design `{design}` (FORMULATION 4a/4b, no room for errors"
                + (", second order: the check verifies the handoff" if ctrl.model.hands_off
                   else "")
                + ").")
    if st is None:
        return "Design `margin`: no exit cells."
    if ctrl.model.hands_off:
        return (f"Design `margin` (FORMULATION 4f, on the handoff design's certified sets): exit "
                f"cells are robust to landmark measurement errors of radius rho design, min "
                f"{_f(st['min'])}, median {_f(st['median'])}, max {_f(st['max'])} (limited by "
                f"cell {st['limiting_cell']}); goal cells have no room (rho* = 0 at the goal "
                "vertex) and keep the nominal rows; the check verifies the handoff.")
    return (f"Design `margin` (FORMULATION 4d): exit cells are robust to landmark measurement "
            f"errors of radius rho design, min {_f(st['min'])}, median {_f(st['median'])}, "
            f"max {_f(st['max'])} (limited by cell {st['limiting_cell']}); "
            + ("the goal region (4e) is robust too, and its state settles in the certified "
               "ball about the goal." if any(c.spec.is_region for c in ctrl.cells) else
               "goal cells keep the nominal design (their equilibrium moves by at most the goal "
               "offset per error times the error)."))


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
        margin_line(ctrl),
        "",
        "| cell | mode | status | objective | slacks | rho* | rho design | delta* | "
        "goal offset per error | solve ms |",
        "|---:|---|---|---:|---|---:|---:|---:|---:|---:|",
    ]
    for c in ctrl.cells:
        mode = c.spec.mode if c.spec.mode == GOAL else f"exit f{c.spec.exit_face}→{c.spec.next_cell}"
        lines.append(f"| {c.spec.id} | {mode} | {c.status} | {_f(c.objective, 6)} | {_slacks(c)} "
                     f"| {_f(c.rho_max)} | {_f(c.rho_design)} | {_f(c.delta_max)} | "
                     f"{_f(c.goal_offset_per_error)} | {1e3 * c.solve_time:.2f} |")
    if bad:
        lines += ["", "## Infeasible cells", ""]
        for c in bad:
            for v in c.violations:
                lines.append(f"* {v['message']}")
    return "\n".join(lines) + "\n"


def _wheel_lines(w: dict | None) -> list[str]:
    """The unicycle's wheel limits at every u of the input box and every heading."""
    if w is None:
        return []
    return [f"Unicycle wheel limits (FORMULATION 10): {w['rule']}. Here input_bound "
            f"{_f(w['input_bound'])}: |v| <= {_f(w['max_speed'])} (v_max {_f(w['v_max'])}), "
            f"|omega| <= {_f(w['max_turn_rate'])} (omega_max {_f(w['omega_max'])}): "
            + ("they hold." if w["holds"] else "**they do not hold**."), ""]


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
        *_wheel_lines(rep.wheel_limits),
        "| cell | mode | certified | progress | clf | barrier | input | velocity | "
        "landmark error margin | design radius | worst margin at it | closed-loop poles |",
        "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for c, status in zip(rep.certificates, rep.statuses, strict=True):
        cert = "yes" if c.certified else ("no (infeasible)" if status != OPTIMAL else "**no**")
        w = c.worsts()
        lines.append(
            f"| {c.cell} | {c.mode} | {cert} | {_f(w.get('progress'))} | {_f(w.get('clf'))} | "
            f"{_f(w.get('barrier'))} | {_f(w.get('input'))} | {_f(w.get('velocity'))} | "
            f"{_f(c.measurement_margin, 3)} | {_f(c.rho, 3)} | {_f(c.robust_margin, 3)} | "
            f"{fmt_poles(c.poles)} |")
    sets = any(h.row is not None for hs in rep.handoffs.values() for h in hs)
    inv = [c.worst("invariance") for c in rep.certificates]
    if sets or any(w is not None for w in inv):
        lines += ["", "## Certified state sets and handoffs (FORMULATION 5b)", "",
                  "Each second-order cell carries its certified set E of states (x, v). The "
                  "certificate evaluates the cell's rows at the vertices of E, and for every "
                  "row g_r >= 0 of E but the exit face the invariance row gdot_r + c_r g_r >= 0 "
                  "(worst margin below): no trajectory leaves E except through the exit face. "
                  "Every state that leaves through the exit face must lie in the next cell's "
                  "E: the smallest g_r / |G_r| over those states, for the worst row of the next "
                  "cell's set (>= 0 holds). Simulations start inside E.", "",
                  "| cell | invariance | next | worst row of the next set | min | at | velocity "
                  "| holds |",
                  "|---:|---:|---:|---|---:|---|---|---|"]
        for c, w in zip(rep.certificates, inv, strict=True):
            hs = rep.handoffs.get(c.cell, [])
            if not hs:
                lines.append(f"| {c.cell} | {_f(w)} | | | | | | |")
                continue
            h = min(hs, key=lambda h: h.value)
            lines.append(f"| {c.cell} | {_f(w)} | {h.next_cell} | {h.what()} | "
                         f"{_f(h.value, 3)} | ({h.x[0]:.4g}, {h.x[1]:.4g}) | "
                         f"({h.v[0]:.3g}, {h.v[1]:.3g}) | {'yes' if h.holds else '**no**'} |")
        if rep.speed_limits:
            lines += ["", "### Speed limits near corners", "",
                      "Where a next cell's wall is not implied on the states leaving a cell, the "
                      "cell carries it (a wall through the corner, bisecting the next cell's "
                      "angle there): at distance d from the corner the robot may approach that "
                      "wall at most at speed k d. Its direction is the wall's outward normal.",
                      "", "| cell | corner | wall of | towards | k (speed per unit distance) |",
                      "|---:|---|---|---|---:|"]
            for cid in sorted(rep.speed_limits):
                for lim in rep.speed_limits[cid]:
                    src = lim["source"]
                    of = "" if src is None else f"cell {src[0]}, face {src[1]}"
                    t = lim["towards"]
                    if lim["corner"] is None:
                        where = f"none (the line is {_f(lim['clearance'], 3)} from the cell)"
                        k = "—"
                    else:
                        where = f"({lim['corner'][0]:.4g}, {lim['corner'][1]:.4g})"
                        k = _f(lim["per_distance"], 3)
                    lines.append(f"| {cid} | {where} | {of} | ({t[0]:.3g}, {t[1]:.3g}) | {k} |")
    elif rep.handoffs:
        kh = rep.gain_poles.get("K_h")
        p1 = float(max(abs(kh.real))) if kh is not None and len(kh) else None  # larger root
        lines += ["", "## Certified start set and handoffs (FORMULATION 5b)", "",
                  "A second-order cell is safe for states in its set E: towards every barrier "
                  "face i the robot may move at most at speed p1 h_i (a_i.v <= p1 h_i, h_i its "
                  "distance to the face" + (f", p1 = {p1:.4g}" if p1 else "") + "): at "
                  "distance d from a wall or corner it must approach it slower than p1 d. "
                  "Simulations start inside E.", "",
                  "Every state that can leave a cell through its exit face must enter the next "
                  "cell inside its certified set: the smallest psi = hdot + p1 h of each of the "
                  "next cell's barrier faces over those states (>= 0 holds).", "",
                  "| cell | next | face | min psi | at | velocity | holds |",
                  "|---:|---:|---:|---:|---|---|---|"]
        for hs in rep.handoffs.values():
            for h in hs:
                lines.append(f"| {h.cell} | {h.next_cell} | {h.face} | {_f(h.value, 3)} | "
                             f"({h.x[0]:.4g}, {h.x[1]:.4g}) | ({h.v[0]:.3g}, {h.v[1]:.3g}) | "
                             f"{'yes' if h.holds else '**no**'} |")
    fails = [(c, f) for c in rep.certificates for f in c.failures]
    if fails:
        lines += ["", "## Failures", ""] + [f"* cell {c.cell}: {f}" for c, f in fails]
    lines += ["", "Margins are the worst value of each constraint over the vertices with its "
              "slack set to zero, negated: positive means the constraint holds with room. "
              "The landmark error margin is the largest error |delta y_j|_inf of the landmark "
              "measurements for which every constraint of the cell still holds; the worst "
              "margin at the design radius is the smallest margin under the worst errors the "
              "design is robust to (FORMULATION 4d; it must not be negative)."]
    return "\n".join(lines) + "\n"


def _errors_lines(sim) -> list[str]:
    """Simulated errors (docs/simulation.md, "Errors"): what was drawn, and the balls."""
    e = getattr(sim, "errors", None)
    if e is None:
        return []
    balls = ", ".join(f"cell {c}: {'uncertified' if r is None else _f(r, 3)}"
                      for c, r in e["goal_balls"].items())
    dwell = "" if e["dwell"] is None else f", redrawn every {_f(e['dwell'], 3)} on average"
    return ["", f"Errors ({e['model']}{dwell}): landmark {e['landmark_error']}, velocity "
            f"{e['velocity_error']} (`design`: each cell's design radius). Arrival is entering "
            f"the goal cell's certified ball (inf-norm, plus the arrival tolerance): {balls}."]


def simulation_summary(sim) -> str:
    n = len(sim.runs)
    bad = sim.failed
    vb = sim.velocity_bound
    lines = [
        f"# Simulation: {sim.map} (order {sim.order}, {sim.objective})",
        "",
        f"{n - len(bad)} of {n} trajectories "
        f"{'arrive' if sim.objective == 'stabilize' else 'patrol'} safely"
        + (f" ({len(sim.outside)} start outside the certified set, FORMULATION 5b: their "
           "outcome is shown but is no design failure)" if sim.outside else "")
        + ". Time limit "
        f"{sim.time_limit:.6g}, arrival tolerance {sim.arrival_tol:.3g}. Input bound "
        f"{_f(sim.input_bound)}" + (f", velocity bound {_f(vb)}" if vb else "") + ".",
        *_errors_lines(sim),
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
            f"| {i} | ({s[0]:.4g}, {s[1]:.4g}) | {r.trajectory.status}"
            f"{'' if r.trajectory.certified_start else ' (outside the certified set)'} | "
            f"{_f(m.time, 6)} | "
            f"{_f(m.path_length)} | {cells} | {_f(m.min_barrier, 3)} | {_f(m.max_input, 3)} | "
            f"{_f(m.max_speed, 3)} | {m.laps if sim.objective == 'patrol' else '—'} | "
            f"{_f(m.lap_period)} | {_f(last, 3)} |")
    lines += _body_table(sim)
    if bad:
        lines += ["", "## Failures", ""] + [f"* {r.trajectory.message}" for r in bad]
    if sim.outside:
        lines += ["", "## Starts outside the certified set", ""] + [
            f"* {r.trajectory.message}" for r in sim.outside]
    lines += ["", "min barrier: the smallest h_i = b_i - a_i.x over the barrier faces of the "
              "current cell along the trajectory (>= 0: never outside). Patrol: lap-to-lap "
              "distance is between consecutive crossings of the lap cell's exit face."]
    return "\n".join(lines) + "\n"


def _body_table(sim) -> list[str]:
    """The unicycle: per trajectory its start and end pose, the body's smallest clearance to
    the walls as drawn and its largest wheel inputs (FORMULATION 10)."""
    dyn = getattr(sim, "dynamics", None)
    if not dyn or not sim.runs or any(r.body is None for r in sim.runs):
        return []
    lines = ["", "## The unicycle's body", "",
             f"The trajectories above are those of the look-ahead point p ({_f(dyn['lookahead'])}"
             " ahead of the axle). Clearance: the distance from the body disc to the walls and "
             f"obstacles as drawn (>= 0: safe); limits v_max {_f(dyn['v_max'])}, omega_max "
             f"{_f(dyn['omega_max'])}.", "",
             "| # | start pose (x, y, th) | end pose | min clearance | max abs v | max abs omega |",
             "|---:|---|---|---:|---:|---:|"]
    for i, r in enumerate(sim.runs):
        b = r.body
        end = (*b.axle[-1], b.th[-1])
        lines.append(f"| {i} | ({', '.join(f'{v:.4g}' for v in b.start)}) | "
                     f"({', '.join(f'{v:.4g}' for v in end)}) | {_f(float(b.clearance.min()), 3)} | "
                     f"{_f(b.max_v, 3)} | {_f(b.max_omega, 3)} |")
    return lines


#: Failed trajectories listed per deformation (the rest are in deform.json).
FAILED_LIMIT = 30

_FACE = re.compile(r"(barrier face|row) (\d+)")


def failed_trajectories(sim) -> list[dict]:
    """Where and why each failed trajectory of ``sim`` stopped: its index, start, the cell
    and face (or velocity row) of its last segment, the time and the reason, read from its
    segments and message (``deform.json`` holds the same message)."""
    out = []
    for i, r in enumerate(getattr(sim, "runs", None) or []):
        tr = r.trajectory
        if tr.ok or not getattr(tr, "certified_start", True):
            continue
        segs = getattr(tr, "segments", None) or []
        last = segs[-1] if segs else None
        end = last.end if last is not None else None
        m = _FACE.search(tr.message or "")
        if end == "barrier":
            where = (f"face {m.group(2)}" if m and m.group(1) == "barrier face"
                     else "the face it entered by (chattering)")
            why = "crosses a barrier face"
        elif end == "velocity":
            where = f"velocity row {m.group(2)}" if m else "velocity set"
            why = "leaves the velocity set"
        elif end == "time":
            where, why = "—", "no arrival by the time limit"
        else:
            where, why = "—", (tr.message or tr.status).split(": ", 1)[-1]
        point = last.z1[:2] if last is not None else r.z[-1, :2]
        out.append({"index": i, "start": list(tr.start[:2]),
                    "cell": None if last is None else int(last.cell), "where": where,
                    "time": float(tr.time), "point": [float(point[0]), float(point[1])],
                    "why": why})
    return out


def _failed_lines(label: str, sim) -> list[str]:
    rows = failed_trajectories(sim)
    if not rows:
        return []
    lines = ["", f"### {label}: {len(rows)} failed trajectories", "",
             "| # | start | cell | face | time | at | why |", "|---:|---|---:|---|---:|---|---|"]
    for f in rows[:FAILED_LIMIT]:
        s, p = f["start"], f["point"]
        lines.append(f"| {f['index']} | ({s[0]:.4g}, {s[1]:.4g}) | "
                     f"{'—' if f['cell'] is None else f['cell']} | {f['where']} | "
                     f"{_f(f['time'], 4)} | ({p[0]:.4g}, {p[1]:.4g}) | {f['why']} |")
    if len(rows) > FAILED_LIMIT:
        lines.append(f"| … | | | | | | {len(rows) - FAILED_LIMIT} more in deform.json |")
    return lines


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
            if d.goal_curve:
                curve += " (exit cells); goal cells, practical criterion: " + ", ".join(
                    f"{100 * f:.0f}%" for _, f in d.goal_curve)
            else:  # a goal region: every cell, the region by the exact criterion
                curve += " (every cell, the goal region by the exact criterion)"
            if d.paper_curve:
                curve += "; the paper's design on the same samples: " + ", ".join(
                    f"{100 * f:.0f}%" for _, f in d.paper_curve)
            what = "exit cell" if d.goal_curve else "cell"
            lines.append(f"| {d.name} (jitter) | fraction of samples with every {what} "
                         f"certified: {curve} | | | | | — |")
            continue
        for v in d.variants:
            sim = "—" if v.simulation is None else (
                f"{len(v.simulation.runs) - len(v.simulation.failed)} of {len(v.simulation.runs)}"
                " safe" + (f" ({v.skipped_starts} starts outside)" if v.skipped_starts else ""))
            goals = "" if not v.goal_cells else (
                f"; goal cells {v.goal_exact} of {v.goal_cells} (exactly)"
                if v.strict_goals else
                f"; goal cells {v.goal_practical} of {v.goal_cells} (practical)")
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
    sims = [(v.label, v.simulation) for d in rep.results if d.kind != "jitter"
            for v in d.variants if v.simulation is not None]
    failed = [ln for lab, sim in sims for ln in _failed_lines(lab, sim)]
    if failed:
        lines += ["", "## Failed trajectories", "",
                  "Where each trajectory on a deformed map stopped: the cell and face it "
                  "crossed (or the velocity row it left), the time and the point.", *failed]
    return "\n".join(lines) + "\n"


#: Each ``Refinement.stopped`` word (``vocab.STOPPED``) as the few words a reader sees;
#: ``refine.stop_line`` gives the full line with the map key to change.
STOPPED_LABELS = {
    "certified": "every cell certified",
    "max_rounds": "round budget reached (decomposition.max_rounds)",
    "min_cell_size": "failing cells below decomposition.min_cell_size",
    "no_cut": "no cut of the failing cells is valid",
    "max_cells": "cell budget reached (decomposition.max_cells)",
    "disabled": "refinement is off (decomposition.refine: false)",
    "not_geometric": "what still fails is not the cells' shape: no cut can fix it",
    "depth": "the gains need cells too shallow for the cell budget",
    "stalled": "smaller cells stopped helping",
    "solver": "a solver failure",
}


def stopped_label(ref) -> str:
    """Why refinement stopped, in words (never the internal ``stopped`` word)."""
    return STOPPED_LABELS.get(ref.stopped, "stopped")


def refine_summary(name: str, ref) -> str:
    """The refine stage: rounds, cell counts, every split and what still fails."""
    lines = [f"# Refinement: {name}", ""]
    if not ref.enabled:
        lines += ["Refinement is off (`decomposition.refine: false`)."]
    elif not ref.rounds and ref.certified:
        lines += [f"Nothing to refine: all {ref.cells_before} cells are certified as "
                  "decomposed."]
    elif not ref.rounds:
        lines += [f"No round ran: {ref.stop_reason or stopped_label(ref)}."]
    else:
        cut = sum(s.kind == "cut" for s in ref.splits)
        lines += [f"{ref.rounds} round(s): {ref.cells_before} -> {len(ref.decomposition.cells)} "
                  f"cells; {cut} failing cell(s) cut, {len(ref.splits) - cut} neighbour(s) "
                  f"fanned to stay conforming; {ref.resolved_cells} cells solved again, "
                  f"{ref.reused_cells} kept their controllers. Stopped: "
                  f"{ref.stop_reason or stopped_label(ref)}.", "",
                  "| round | cell | into | kind | why |", "|---:|---:|---|---|---|"]
        shown = ref.splits[:200]
        for s in shown:
            into = ", ".join(map(str, s.children))
            lines.append(f"| {s.round} | {s.cell} | {into} | {s.kind} | {s.reason} |")
        if len(ref.splits) > len(shown):
            lines.append(f"| … | | | | {len(ref.splits) - len(shown)} more in refinement.json |")
    certified = len(ref.check.certificates) - len(ref.check.failed)
    lines += ["", f"Certified: {certified} of {len(ref.check.certificates)} cells."]
    if ref.unresolved:
        lines += ["", "Still failing:", ""]
        lines += [f"* {why}" for _, why in ref.unresolved[:50]]
        if len(ref.unresolved) > 50:
            lines.append(f"* … {len(ref.unresolved) - 50} more in refinement.json")
    return "\n".join(lines) + "\n"


def decomposition_summary(name: str, env, dec) -> str:
    """The decompose stage: cell count and quality (``geometry.decompose.quality``)."""
    from .geometry.decompose import quality

    q = quality(env, dec)
    per = q["cells_per_reflex_vertex"]
    return "\n".join([
        f"# Decomposition: {name}", "",
        "| cells | vertices | wall points added | min angle (deg) | median min angle | "
        "cells < 5 deg | max aspect (diam^2/area) | reflex vertices | cells per reflex | "
        "lower bound | cells / bound |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| {q['cells']} | {len(dec.vertices)} | {q['wall_points']} | {_f(q['min_angle_deg'])} "
        f"| {_f(q['median_min_angle_deg'])} | {q['cells_below_5_deg']} "
        f"| {_f(q['max_aspect_ratio'])} | {q['reflex_vertices']} | {_f(per)} "
        f"| {q['lower_bound']} | {_f(q['cells_over_bound'])} |", "",
        *([f"The free space is the map eroded by {env.eroded_by} = {_f(env.radius)}: every "
           "point of the robot's body is within that distance of its controlled point "
           "(the look-ahead point; docs/formulation.md, the unicycle).", ""]
          if env.eroded_by != "robot.radius" else []),
        *(["## The map as read", "", *(f"- {n}" for n in env.notes), ""] if env.notes else [])])
