"""Simulated starts of unicycle designs, counted (issue 25): used by tests/test_unicycle.py
with small counts, and run by hand with the full ones:

    CI=true PYTHONPATH=. python tests/unicycle_harness.py --starts 1000 --maps 50 \
        --map-starts 20

Each start has a random heading. A start passes when the look-ahead point arrives, the
body's clearance to the walls (as drawn) stays >= 0 at every sample, and |v| <= v_max,
|omega| <= omega_max at every sample; any exception is counted too.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
LAB = ROOT / "maps" / "unicycle-lab.yaml"


@dataclass
class Tally:
    maps: int = 0
    starts: int = 0
    arrived: int = 0
    safe: int = 0  # body clearance >= 0 at every sample
    within_limits: int = 0  # |v| <= v_max and |omega| <= omega_max at every sample
    exceptions: int = 0
    min_clearance: float = np.inf
    max_v_ratio: float = 0.0  # largest |v| / v_max
    max_omega_ratio: float = 0.0
    failures: list[str] = field(default_factory=list)
    #: random maps: drawn maps refused (the goal too near a wall, the eroded space too thin)
    #: and designs not certified, both skipped
    refused: int = 0
    uncertified: int = 0

    @property
    def ok(self) -> bool:
        return self.exceptions == 0 and self.arrived == self.safe == self.within_limits \
            == self.starts

    def line(self) -> str:
        return (f"{self.maps} map(s), {self.starts} starts: {self.arrived} arrived, {self.safe} "
                f"with body clearance >= 0 (smallest {self.min_clearance:.4g}), "
                f"{self.within_limits} within the wheel limits (largest |v|/v_max "
                f"{self.max_v_ratio:.4f}, |omega|/omega_max {self.max_omega_ratio:.4f}), "
                f"{self.exceptions} exception(s)"
                + (f"; skipped: {self.refused} drawn map(s) refused, {self.uncertified} "
                   "design(s) not certified" if self.refused or self.uncertified else ""))


def unicycle_map_data(boundary, holes, goal, size: float) -> dict:
    """A map with a unicycle robot scaled to a map of diagonal ``size``: look-ahead 2 % of
    it, body radius 1 %, limits such that both bind in turn."""
    return {
        "name": "random-unicycle",
        "environment": {"boundary": np.asarray(boundary).tolist(),
                        "holes": [{"name": f"h{i}", "vertices": np.asarray(h).tolist()}
                                  for i, h in enumerate(holes)]},
        "objective": {"kind": "stabilize", "goal": [float(goal[0]), float(goal[1])]},
        "dynamics": {"model": "unicycle", "lookahead": 0.02 * size, "v_max": 0.01 * size,
                     "omega_max": 0.6},
        "robot": {"radius": 0.01 * size},
        "gains": {"K_h": [1.0], "K_V": [0.02]},
    }


def tally_design(d, n: int, seed: int, tally: Tally) -> None:
    """``n`` random starts (random look-ahead points in the cells, random headings) of the
    certified design ``d`` (a :class:`polyplan.Design`), added to ``tally``."""
    from polyplan.trajectories import random_points

    dyn = d.map.config.spec.dynamics
    rng = np.random.default_rng(seed)
    pts = random_points(d.decomposition, n, rng)
    poses = dyn.robot.random_starts(pts, rng, dyn)
    tally.maps += 1
    for pose in poses:
        tally.starts += 1
        try:
            r = d.simulate(pose)
        except Exception as err:  # noqa: BLE001 - counted, that is the point
            tally.exceptions += 1
            tally.failures.append(f"{d.map.name} {list(pose)}: {type(err).__name__}: {err}")
            continue
        arrived = r.trajectory.status == "arrived"
        clear = float(r.body.clearance.min())
        vr, wr = r.body.max_v / dyn.v_max, r.body.max_omega / dyn.omega_max
        tally.arrived += arrived
        tally.safe += clear >= 0
        tally.within_limits += vr <= 1 + 1e-12 and wr <= 1 + 1e-12
        tally.min_clearance = min(tally.min_clearance, clear)
        tally.max_v_ratio, tally.max_omega_ratio = (max(tally.max_v_ratio, vr),
                                                    max(tally.max_omega_ratio, wr))
        if not (arrived and clear >= 0):
            tally.failures.append(f"{d.map.name} {list(pose)}: {r.trajectory.message}, "
                                  f"clearance {clear:.3g}")


def lab(n: int, seed: int = 0, path: Path = LAB) -> Tally:
    """``n`` random starts with random headings on the map ``path`` (a unicycle map)."""
    import polyplan

    t = Tally()
    tally_design(polyplan.synthesize(path), n, seed, t)
    return t


def random_maps(n_maps: int, n_starts: int) -> Tally:
    """``n_starts`` starts on each of ``n_maps`` random maps (tests/strategies.py) whose
    unicycle design certifies (the others are skipped, as the hypothesis tests do)."""
    from hypothesis import HealthCheck, assume, given, settings
    from hypothesis import strategies as st
    from strategies import environment_and_goal, environments

    import polyplan
    from polyplan.errors import PolyplanError

    t = Tally()

    @given(environments(max_holes=2, touching=False), st.floats(0, 1), st.integers(0, 2**16))
    @settings(max_examples=20 * n_maps, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    def one(data, goal_s, seed):
        if t.maps >= n_maps:
            return
        env, goal = environment_and_goal(data, goal_s)
        m = unicycle_map_data(env.boundary, [h.vertices for h in env.holes], goal, env.scale)
        try:
            mp = polyplan.Map.from_dict(m)
        except PolyplanError:
            t.refused += 1
            assume(False)  # the goal too near a wall for the eroded space, etc.
        d = polyplan.synthesize(mp)
        if not d.certified:
            t.uncertified += 1
        assume(d.certified)
        tally_design(d, n_starts, seed, t)

    one()
    return t


if __name__ == "__main__":
    import argparse

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", type=Path, default=LAB, help="a unicycle map (default "
                    "maps/unicycle-lab.yaml)")
    ap.add_argument("--starts", type=int, default=1000, help="starts on --map")
    ap.add_argument("--maps", type=int, default=50, help="random maps")
    ap.add_argument("--map-starts", type=int, default=20, help="starts per random map")
    a = ap.parse_args()
    runs = [(a.map.stem, lambda: lab(a.starts, path=a.map))]
    if a.maps > 0:
        runs.append(("random maps", lambda: random_maps(a.maps, a.map_starts)))
    for label, run in runs:
        tally = run()
        print(f"{label}: {tally.line()}")
        for f in tally.failures[:10]:
            print("   ", f)
