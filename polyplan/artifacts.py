"""Typed stage values <-> the JSON documents stored as artifacts (no file access here).

``decompose/cells.json`` and ``plan/plan.json`` are documented in ``docs/artifacts.md``;
their keys are a contract that later stages and other tools read.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .entry_set import EntrySet
from .geometry.decompose import Anchor, Decomposition, quality
from .geometry.polygon import Environment
from .planning import CellPlan, Plan
from .vocab import FAMILIES


def json_bytes(data) -> bytes:
    """An artifact's JSON text: a top-level object one key per line, and a list of objects
    under a key (the cells, the trajectories...) one object per line, each written compactly
    by the json module's C encoder (``indent`` would make it use its pure-Python encoder,
    five times slower: seconds on a 10,000-cell map's ``check.json``)."""
    if not isinstance(data, dict) or not data:
        return (json.dumps(data) + "\n").encode()
    lines = []
    for key, value in data.items():
        head = f" {json.dumps({key: 0})[1:-4]}: "  # the key as json writes one (1 -> "1")
        if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            items = ",\n".join("  " + json.dumps(v) for v in value)
            lines.append(f"{head}[\n{items}\n ]")
        else:
            lines.append(head + json.dumps(value))
    return ("{\n" + ",\n".join(lines) + "\n}\n").encode()


def decomposition_to_json(dec: Decomposition, env: Environment) -> dict:
    areas = dec.areas.tolist()  # the floats float(dec.areas[c]) gives, without numpy scalars
    return {
        "vertices": dec.vertices.tolist(),
        "cells": [{"id": c, "vertex_ids": list(cell), "area": areas[c]}
                  for c, cell in enumerate(dec.cells)],
        "adjacency": [list(a) for a in dec.adjacency],
        "method": dec.method,
        "goal_vertex": dec.goal_vertex,
        # a goal region (FORMULATION 4e): the goal, the region's cell and its radius
        **({} if dec.goal_point is None else
           {"goal_region": {"goal": list(dec.goal_point), "cell": dec.goal_cell,
                            "radius": dec.goal_radius}}),
        "anchors": [{"vertex": a.vertex, "a": a.a, "b": a.b, "t": a.t} for a in dec.anchors],
        "wall_points": dec.wall_points,
        "free_space_area": env.area,
        "holes": [h.name for h in env.holes],
        "quality": quality(env, dec),
        # the unicycle: the free space of its look-ahead point, eroded by radius + lookahead
        **({} if env.eroded_by == "robot.radius" else
           {"eroded_by": {"what": env.eroded_by, "distance": env.radius}}),
    }


def decomposition_from_json(data: dict) -> Decomposition:
    return Decomposition(
        vertices=np.array(data["vertices"], dtype=float).reshape(-1, 2),
        cells=tuple(tuple(c["vertex_ids"]) for c in data["cells"]),
        method=data["method"],
        goal_vertex=data["goal_vertex"],
        anchors=tuple(Anchor(int(a["vertex"]), int(a["a"]), int(a["b"]), float(a["t"]))
                      for a in data.get("anchors", ())),
        wall_points=int(data.get("wall_points", 0)),
        goal_point=None if "goal_region" not in data else
        tuple(float(x) for x in data["goal_region"]["goal"]),
        goal_radius=None if "goal_region" not in data else float(data["goal_region"]["radius"]),
    )


def plan_to_json(plan: Plan, dec: Decomposition) -> dict:
    goal = None if dec.goal is None else dec.goal.tolist()
    return {
        "objective": plan.objective,
        "goal": goal,
        "cycle": None if plan.cycle is None else list(plan.cycle),
        "direction": plan.direction,
        "around": plan.around,
        "cells": [{"id": p.cell, "mode": p.mode, "exit_face": p.exit_face,
                   "next_cell": p.next_cell, "goal_vertex": p.goal_vertex, "cost": p.cost}
                  for p in plan.cells],
    }


def plan_from_json(data: dict) -> Plan:
    return Plan(
        objective=data["objective"],
        cells=tuple(CellPlan(c["id"], c["mode"], c["exit_face"], c["next_cell"],
                             c["goal_vertex"], c["cost"]) for c in data["cells"]),
        cycle=None if data["cycle"] is None else tuple(data["cycle"]),
        direction=data["direction"],
        around=data["around"],
    )


# ------------------------------------------------------------ synthesize/controllers.json


def _box_json(box) -> dict | None:
    return None if box is None else {"A": box.A.tolist(), "b": box.b.tolist()}


def _box_from(data):
    from .synthesis.problem import BoxSet

    if data is None:
        return None
    A, b = np.array(data["A"], dtype=float), np.array(data["b"], dtype=float)
    # polyplan writes boxes |z_i| <= bound (rows +x, +y, -x, -y); nothing else is read back
    if A.shape != (4, 2) or not np.array_equal(A, BoxSet.box(1.0).A) or not np.all(b == b[0]):
        raise ValueError("only box input and velocity sets can be read back")
    return BoxSet.box(float(b[0]))


def controllers_to_json(ctrl) -> dict:
    """FORMULATION 9: the contract other tools and the regression read (extra keys allowed)."""
    cells = []
    for c in ctrl.cells:
        s = c.spec
        cell = {
            "id": s.id, "vertices": s.vertices.tolist(), "A": s.A.tolist(), "b": s.b.tolist(),
            "landmarks": s.landmarks.tolist(), "mode": s.mode, "exit_face": s.exit_face,
            "goal_vertex": s.goal_vertex, "next_cell": s.next_cell, "n": s.n.tolist(),
            "v0": s.v0, "barrier_faces": list(s.barrier_faces), "status": c.status,
        }
        for key, val in c.gains.items():
            cell[key] = np.asarray(val).tolist()
        cell["slacks"] = c.slacks
        cell["objective"] = c.objective
        cell["lp_objective"] = c.lp_objective
        cell["solve_time_s"] = c.solve_time
        cell["solver_time_s"] = c.solver_time
        cell["tiebreak_time_s"] = c.tiebreak_time
        cell["violations"] = c.violations
        cell["design"] = c.design
        cell["rho_max"] = c.rho_max
        cell["rho_design"] = c.rho_design
        cell["delta_max"] = c.delta_max
        cell["delta_design"] = c.delta_design
        cell["goal_offset_per_error"] = c.goal_offset_per_error
        cell["goal_offset_per_velocity_error"] = c.goal_offset_per_velocity_error
        if s.goal_point is not None:  # a goal region (4e): its goal and certified ball
            cell["goal"] = s.goal_point.tolist()
            cell["goal_ball_radius"] = c.goal_ball_radius
        if c.entry_set is not None:
            cell["entry_set"] = c.entry_set.to_json()
        cells.append(cell)
    return {
        "map": ctrl.map, "order": ctrl.order, "dimension": 2, "gains": ctrl.gains,
        "input_set": _box_json(ctrl.input_set), "velocity_set": _box_json(ctrl.velocity_set),
        # a robot model that is not an integrator chain (the unicycle): its name and keys
        **({} if ctrl.dynamics is None else {"dynamics": ctrl.dynamics}),
        "solver": ctrl.solver, "tiebreak_solver": ctrl.tiebreak_solver,
        "formulation": ctrl.formulation, "design": ctrl.design, "stats": ctrl.stats,
        "cells": cells,
    }


def controllers_from_json(data: dict):
    from .cellspec import CellSpec
    from .models import model_for
    from .synthesis.design import ControllerCell, Controllers

    dynamics = data.get("dynamics")
    keys = model_for(dynamics["model"] if dynamics else data["order"]).gain_keys
    cells = []
    for c in data["cells"]:
        spec = CellSpec(
            id=c["id"], vertices=np.array(c["vertices"], dtype=float),
            A=np.array(c["A"], dtype=float), b=np.array(c["b"], dtype=float),
            landmarks=np.array(c["landmarks"], dtype=float), mode=c["mode"],
            exit_face=c["exit_face"], goal_vertex=c["goal_vertex"], next_cell=c["next_cell"],
            n=np.array(c["n"], dtype=float), v0=float(c["v0"]),
            barrier_faces=tuple(c["barrier_faces"]),
            goal_point=None if c.get("goal") is None else np.array(c["goal"], dtype=float))
        gains = {k: np.array(c[k], dtype=float) for k in keys}
        cells.append(ControllerCell(spec, c["status"], gains, c["slacks"], c["objective"],
                                    c.get("lp_objective"), c.get("solve_time_s", 0.0),
                                    c.get("solver_time_s", 0.0), c.get("tiebreak_time_s", 0.0),
                                    c.get("violations", []), c.get("design", "paper"),
                                    c.get("rho_max"), c.get("rho_design", 0.0),
                                    c.get("delta_max"), c.get("delta_design", 0.0),
                                    c.get("goal_offset_per_error"),
                                    c.get("goal_offset_per_velocity_error"),
                                    None if c.get("entry_set") is None
                                    else EntrySet.from_json(c["entry_set"])))
    return Controllers(data["map"], data["order"], data["gains"], _box_from(data["input_set"]),
                       _box_from(data.get("velocity_set")), cells, data.get("solver", "highs"),
                       data.get("tiebreak_solver", ""), data.get("formulation", "dual"),
                       data.get("stats", {}), data.get("design", "paper"), dynamics)


# ------------------------------------------------------------------- check/check.json


def _poles_json(p) -> list[list[float]]:
    return [[float(np.real(z)), float(np.imag(z))] for z in p]


def _poles_from(data) -> np.ndarray:
    return np.array([complex(re, im) for re, im in data], dtype=complex)


def _finite(x: float):
    return None if not np.isfinite(x) else float(x)


def _handoff_json(h) -> dict:
    out = {"next_cell": h.next_cell, "face": h.face, "value": _finite(h.value), "x": h.x,
           "v": h.v, "tol": h.tol, "holds": h.holds}
    if h.row is not None or h.kind is not None:  # certified sets (FORMULATION 5b)
        out.update(row=h.row, kind=h.kind, source=None if h.source is None else list(h.source))
    return out


def _margin_json(m) -> dict:
    out = {"family": m.family, "index": m.index, "margin": m.margin, "vertex": m.vertex,
           "tol": m.tol, "sensitivity": m.sensitivity,
           "velocity_sensitivity": m.velocity_sensitivity,
           "measurement_margin": _finite(m.measurement_margin)}
    if m.detail:
        out["detail"] = m.detail
    return out


def check_to_json(name: str, rep) -> dict:
    fams = FAMILIES
    return {
        "map": name,
        "all_certified": not rep.failed,
        "certified_cells": sum(c.certified for c in rep.certificates),
        "cells_total": len(rep.certificates),
        "gain_poles": {k: _poles_json(p) for k, p in rep.gain_poles.items()},
        "cells": [{
            "id": c.cell, "mode": c.mode, "status": st, "certified": c.certified,
            "failures": c.failures,
            "worst": {f: w[f] for f in fams if f in w},
            "measurement_margin": _finite(c.measurement_margin),
            "margins": [_margin_json(m) for m in c.margins],
            "closed_loop_poles": _poles_json(c.poles), "equilibrium": c.equilibrium,
            "rho_design": c.rho, "delta_design": c.delta, "robust_margin": c.robust_margin,
            "handoffs": [_handoff_json(h) for h in rep.handoffs.get(c.cell, [])],
            **({"speed_limits": rep.speed_limits[c.cell]} if c.cell in rep.speed_limits else {}),
            **({"goal_region": True} if c.region else {}),
        } for c, st in zip(rep.certificates, rep.statuses, strict=True) for w in (c.worsts(),)],
        # the unicycle: the wheel limits at every u of the input box and every heading
        **({} if rep.wheel_limits is None else {"wheel_limits": rep.wheel_limits}),
    }


def check_from_json(data: dict):
    from .certify import Certificate, CheckReport, Margin
    from .handoff import Handoff

    certs = [Certificate(c["id"], c["mode"],
                         [Margin(m["family"], m["index"], m["margin"], m["vertex"], m["tol"],
                                 m.get("sensitivity", 0.0), m.get("velocity_sensitivity", 0.0),
                                 m.get("detail", ""))
                          for m in c["margins"]],
                         _poles_from(c["closed_loop_poles"]), c["equilibrium"], list(c["failures"]),
                         c.get("rho_design", 0.0), c.get("delta_design", 0.0),
                         region=bool(c.get("goal_region", False)))
             for c in data["cells"]]
    handoffs = {c["id"]: [Handoff(c["id"], h["next_cell"], h["face"],
                                  float("-inf") if h["value"] is None else h["value"], h["x"],
                                  h["v"], h["tol"], h.get("row"), h.get("kind"),
                                  None if h.get("source") is None else tuple(h["source"]))
                          for h in c["handoffs"]]
                for c in data["cells"] if c.get("handoffs")}
    for cert in certs:  # the worst failed handoff, as certify.check_controllers names it
        bad = [h for h in handoffs.get(cert.cell, []) if not h.holds]
        if bad:
            line = min(bad, key=lambda h: h.value).line()
            if line in cert.failures:
                cert.handoff_failure = line
    limits = {c["id"]: c["speed_limits"] for c in data["cells"] if "speed_limits" in c}
    return CheckReport({k: _poles_from(v) for k, v in data["gain_poles"].items()}, certs,
                       [c["status"] for c in data["cells"]], handoffs, limits,
                       data.get("wheel_limits"))


# ------------------------------------------------------------------ simulate/


def _metrics_json(m) -> dict:
    return {"reached": m.reached, "time": m.time, "path_length": m.path_length,
            "cells": m.cells, "follows_plan": m.follows_plan, "min_barrier": m.min_barrier,
            "max_input": m.max_input, "max_speed": m.max_speed, "laps": m.laps,
            "lap_period": m.lap_period, "lap_distances": m.lap_distances,
            **({} if m.min_clearance is None else {"min_clearance": m.min_clearance})}


def _body_json(r) -> dict:
    """The unicycle: its start and end pose ``[x, y, th]`` (axle and heading) and its
    largest wheel inputs along the samples (the samples are in ``trajectories.npz``)."""
    b = r.body
    if b is None:
        return {}
    return {"start_pose": b.start, "end_pose": [*map(float, b.axle[-1]), float(b.th[-1])],
            "max_v": b.max_v, "max_omega": b.max_omega}


def simulation_to_json(sim) -> dict:
    return {
        "map": sim.map, "order": sim.order, "objective": sim.objective, "goal": sim.goal,
        "input_bound": sim.input_bound, "velocity_bound": sim.velocity_bound,
        "time_limit": sim.time_limit, "arrival_tol": sim.arrival_tol, "lap_cell": sim.lap_cell,
        **({} if sim.dynamics is None else {
            "dynamics": sim.dynamics,
            "min_clearance": min((r.metrics.min_clearance for r in sim.runs), default=None)}),
        "all_ok": not sim.failed, "outside_certified_set": len(sim.outside),
        # simulated errors only: their settings, and per trajectory its draws (docs/simulation.md)
        **({} if sim.errors is None else {"errors": sim.errors}),
        "trajectories": [{
            "id": i, "start": r.trajectory.start, "start_velocity": r.trajectory.start_velocity,
            **_body_json(r),
            "status": r.trajectory.status, "message": r.trajectory.message,
            "certified_start": r.trajectory.certified_start,
            **_metrics_json(r.metrics),
            "events": [{"cell": s.cell, "t0": s.t0, "t1": s.t1, "end": s.end,
                        "z0": np.asarray(s.z0).tolist(), "z1": np.asarray(s.z1).tolist()}
                       for s in r.trajectory.segments],
            "lap_times": [lp[0] for lp in r.trajectory.laps],
            "lap_points": [lp[1] for lp in r.trajectory.laps],
            **({} if r.trajectory.errors is None else {"errors": r.trajectory.errors}),
        } for i, r in enumerate(sim.runs)],
    }


def trajectories_npz(sim) -> bytes:
    """``t<i>`` (N,), ``z<i>`` (N, 2 or 4: x, y[, vx, vy]), ``cell<i>`` (N,) per trajectory i,
    and ``starts`` (n, 2)."""
    import io

    arrays = {"starts": np.array([r.trajectory.start for r in sim.runs]).reshape(-1, 2)}
    for i, r in enumerate(sim.runs):
        arrays[f"t{i}"], arrays[f"z{i}"], arrays[f"cell{i}"] = r.t, r.z, r.cell
        if r.body is not None:  # the unicycle: its body at the same samples
            arrays[f"th{i}"], arrays[f"axle{i}"] = r.body.th, r.body.axle
            arrays[f"clearance{i}"] = r.body.clearance
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def simulation_from(data: dict, npz) -> object:
    from .simulate import Segment, Trajectory
    from .trajectories import Body, Metrics, Run, Simulation

    runs = []
    for i, tr in enumerate(data["trajectories"]):
        segs = [Segment(e["cell"], e["t0"], e["t1"], np.array(e.get("z0", [])), np.array(e["z1"]),
                        e["end"]) for e in tr["events"]]
        traj = Trajectory(tr["start"], tr["start_velocity"], tr["status"], tr["message"], segs,
                          tr["time"], list(zip(tr["lap_times"], tr["lap_points"], strict=True)),
                          tr.get("certified_start", True), tr.get("errors"))
        m = Metrics(tr["reached"], tr["time"], tr["path_length"], tr["cells"], tr["follows_plan"],
                    tr["min_barrier"], tr["max_input"], tr["max_speed"], tr["laps"],
                    tr["lap_period"], tr["lap_distances"], tr.get("min_clearance"))
        body = None if "start_pose" not in tr else Body(
            tr["start_pose"], npz[f"th{i}"], npz[f"axle{i}"], npz[f"clearance{i}"],
            tr["max_v"], tr["max_omega"])
        runs.append(Run(traj, m, npz[f"t{i}"], npz[f"z{i}"], npz[f"cell{i}"], body))
    return Simulation(data["map"], data["order"], data["objective"], data["goal"],
                      data["input_bound"], data["velocity_bound"], data["time_limit"],
                      data["arrival_tol"], data["lap_cell"], runs, data.get("dynamics"),
                      data.get("errors"))


# ---------------------------------------------------------------------- deform/


@dataclass(frozen=True)
class LoadedDeform:
    """The deform stage read back from its folder: ``deform.json`` and the ``summary.md`` the
    stage wrote from the full value (the per-variant vertices and trajectories are not kept
    in the files, so the value itself cannot be rebuilt; what the report shows can)."""

    data: dict
    summary: str

    @property
    def names(self) -> list[tuple[str, str, bool]]:
        """(name, kind, is a sweep) of every deformation, as :func:`deform_names` gives."""
        return [(d["name"], d["kind"], d["kind"] != "jitter" and len(d["variants"]) > 1)
                for d in self.data["deformations"]]


def deform_names(rep) -> list[tuple[str, str, bool]]:
    if isinstance(rep, LoadedDeform):
        return rep.names
    return [(d.name, d.kind, d.kind != "jitter" and len(d.variants) > 1) for d in rep.results]


def deform_to_json(rep) -> dict:
    out = []
    for d in rep.results:
        out.append({
            "name": d.name, "kind": d.kind, "limit": d.limit,
            "jitter_curve": [{"radius": r, "fraction_certified": f} for r, f in d.jitter_curve],
            "goal_curve": [{"radius": r, "fraction_practical": f} for r, f in d.goal_curve],
            "paper_curve": [{"radius": r, "fraction_certified": f} for r, f in d.paper_curve],
            "variants": [{
                "label": v.label, "magnitude": v.magnitude, "all_certified": v.all_certified,
                "certified_cells": len(v.certified), "cells": v.total,
                "exit_cells": v.exit_cells, "exit_certified": v.exit_certified,
                "goal_cells": v.goal_cells, "goal_practical": v.goal_practical,
                "goal_exact": v.goal_exact, "strict_goals": v.strict_goals,
                "invalid": {str(c): r for c, r in v.invalid.items()},
                "worst_margin": v.worst, "failures": v.failures,
                "simulation": None if v.simulation is None else {
                    "trajectories": len(v.simulation.runs),
                    "ok": len(v.simulation.runs) - len(v.simulation.failed),
                    "skipped_starts": v.skipped_starts,
                    "failures": [r.trajectory.message for r in v.simulation.failed],
                },
            } for v in d.variants if d.kind != "jitter"],
            "jitter_samples": sum(1 for _ in d.variants) if d.kind == "jitter" else 0,
        })
    return {"map": rep.map, "deformations": out}


def refinement_to_json(ref) -> dict:
    """``refine/refinement.json``: how the final cells came from the first decomposition."""
    return {
        "enabled": ref.enabled,
        "rounds": ref.rounds,
        "stopped": ref.stopped,
        "cells_before": ref.cells_before,
        "cells_after": len(ref.decomposition.cells),
        "certified": ref.certified,
        "resolved_cells": ref.resolved_cells,
        "reused_cells": ref.reused_cells,
        "origin": list(ref.origin),
        "how": list(ref.how),
        "splits": [{"round": s.round, "cell": s.cell, "children": list(s.children),
                    "kind": s.kind, "reason": s.reason} for s in ref.splits],
        "unresolved": [{"cell": c, "reason": why} for c, why in ref.unresolved],
    }


def refinement_from(data: dict, dec: Decomposition, plan: Plan, ctrl, rep):
    from .refine import Refinement, SplitRecord

    return Refinement(
        decomposition=dec, plan=plan, controllers=ctrl, check=rep,
        enabled=bool(data["enabled"]), rounds=int(data["rounds"]),
        cells_before=int(data["cells_before"]),
        splits=[SplitRecord(int(s["round"]), int(s["cell"]), tuple(s["children"]), s["kind"],
                            s["reason"]) for s in data["splits"]],
        origin=tuple(data["origin"]), how=tuple(data["how"]),
        unresolved=[(int(u["cell"]), u["reason"]) for u in data["unresolved"]],
        stopped=data["stopped"], resolved_cells=int(data["resolved_cells"]),
        reused_cells=int(data["reused_cells"]))
