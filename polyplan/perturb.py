"""Simulated landmark and velocity errors (FORMULATION 4d, 4f; docs/simulation.md).

The robot measures ``y_j - x + delta_j`` with ``||delta_j||_inf <= rho`` and its velocity
(order 2: its acceleration) is off by ``d``, ``||d||_inf <= delta``. With the errors of a
piece fixed, the law is the model's own law with the landmarks moved to ``y_j + delta_j``,
plus ``d`` on the input rows::

    first order   xdot = sum_j k_j (y_j + delta_j - x) + d
    second order  vdot = sum_j K1_j (y_j + delta_j - x) + K2 v + d

still affine in the state, so the exact propagation of :mod:`polyplan.simulate` applies
unchanged: the perturbed loop is the model's ``closed_loop`` of the cell with the moved
landmarks (no model is special-cased), and a redraw of the errors (``piecewise``) is one more
event, where the trajectory continues in the same cell with the new loop.

Draws. Each distinct landmark point of the map has one error, shared by every cell that
uses it, as a unit draw ``e_j`` in ``[-1, 1]^2``; the error in cell ``c`` is ``rho_c e_j``
(``rho_c``: the map's ``landmark_error``, or the cell's ``rho_design`` for ``design``), and
the same for ``d`` with ``delta_c``. Every component of a unit draw is, with probability 1/2,
an extreme ``+-1`` (the box's faces, where every row's worst case lies) and otherwise
uniform in ``(-1, 1)``. ``constant``: one draw per trajectory. ``piecewise``: redrawn
(landmarks and velocity together) at the events of a Poisson process, i.e. after independent
exponential times of mean ``error_dwell``. Trajectory ``i`` of a map with ``simulation.seed``
``s`` draws from ``numpy.random.default_rng([23, s, i])`` (landmark draws, then the velocity
draw, then the time to the next redraw), independently of the starts' stream, so the starts
do not change when errors are switched on.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .models import model_for
from .vocab import GOAL

#: the first word of every error stream's seed (issue 23), so that it is no start stream
SALT = 23


@dataclass(frozen=True)
class ErrorSettings:
    """What the trajectories of one map share: the model of the errors, each cell's radii,
    the distinct landmark points and each cell's landmarks among them, and the certified goal
    ball of each goal cell."""

    model: str  # "constant" | "piecewise"
    landmark_error: float | str  # the map's value (a radius, or "design")
    velocity_error: float | str
    rho: np.ndarray  # (cells,) the landmark-error radius in each cell
    delta: np.ndarray  # (cells,) the velocity-error radius in each cell
    dwell: float | None  # piecewise: the mean time between redraws
    points: np.ndarray  # (L, 2) the distinct landmark points
    index: tuple[np.ndarray, ...]  # per cell: its landmarks' rows of ``points``
    balls: dict[int, float | None]  # goal cell -> certified ball radius (None: no fields)
    seed: int
    order: int
    gains: tuple  # per cell: the model's typed gains

    def ball(self, cell: int) -> float:
        """The certified goal ball's radius of goal cell ``cell`` (0 when it has none)."""
        r = self.balls.get(cell)
        return 0.0 if r is None else r

    def seed_of(self, index: int) -> tuple[int, int, int]:
        """The seed of trajectory ``index``'s error stream."""
        return (SALT, self.seed, index)

    def to_json(self) -> dict:
        return {"model": self.model, "landmark_error": self.landmark_error,
                "velocity_error": self.velocity_error, "dwell": self.dwell,
                "seed_rule": f"numpy.random.default_rng([{SALT}, seed, trajectory id])",
                "seed": self.seed, "landmarks": self.points.tolist(),
                "cell_landmarks": [ix.tolist() for ix in self.index],
                "rho": self.rho.tolist(), "delta": self.delta.tolist(),
                "goal_balls": {str(c): r for c, r in sorted(self.balls.items())}}


def _radius(value, design: list[float]) -> np.ndarray:
    if value == "design":
        return np.array([float(r or 0.0) for r in design])
    return np.full(len(design), float(value))


def error_settings(ctrl, landmark_error, velocity_error, model: str, seed: int,
                   dwell: float | None) -> ErrorSettings:
    """The errors of a map's simulation with the stored controllers ``ctrl``
    (``landmark_error``, ``velocity_error``: radii or ``"design"``)."""
    if model not in ("constant", "piecewise"):
        raise ValueError(f"unknown error model {model!r} (constant or piecewise)")
    if model == "piecewise" and not (dwell and dwell > 0):
        raise ValueError("piecewise errors need a mean time between redraws > 0")
    loop_model = model_for(ctrl.order)
    rho = _radius(landmark_error, [c.rho_design for c in ctrl.cells])
    delta = _radius(velocity_error, [c.delta_design for c in ctrl.cells])
    keys: dict[tuple[float, float], int] = {}
    index = []
    for c in ctrl.cells:
        ix = []
        for p in c.spec.landmarks:
            ix.append(keys.setdefault((float(p[0]), float(p[1])), len(keys)))
        index.append(np.array(ix, dtype=int))
    points = np.array(list(keys), dtype=float).reshape(-1, 2)
    balls = {}
    for i, c in enumerate(ctrl.cells):
        if c.spec.mode != GOAL:
            continue
        per_r, per_d = c.goal_offset_per_error, c.goal_offset_per_velocity_error
        if (rho[i] > 0 and per_r is None) or (delta[i] > 0 and per_d is None):
            balls[i] = None  # errors, but no certified ball
        else:
            balls[i] = float((per_r or 0.0) * rho[i] + (per_d or 0.0) * delta[i])
    gains = tuple(loop_model.gains(c.gains) for c in ctrl.cells)
    return ErrorSettings(model, landmark_error, velocity_error, rho, delta,
                         dwell if model == "piecewise" else None, points, tuple(index), balls,
                         int(seed), ctrl.order, gains)


@dataclass
class Piece:
    t0: float
    t1: float  # inf: constant errors
    landmark: np.ndarray  # (L, 2) unit draws
    velocity: np.ndarray  # (2,) unit draw


def _unit(rng: np.random.Generator, shape) -> np.ndarray:
    u = rng.uniform(-1.0, 1.0, shape)
    extreme = rng.random(shape) < 0.5
    return np.where(extreme, np.where(u < 0, -1.0, 1.0), u)


@dataclass
class ErrorPath:
    """The errors along one trajectory (``index``: its id), drawn lazily, piece by piece, and
    the perturbed closed loops of the cells it visits."""

    settings: ErrorSettings
    index: int
    pieces: list[Piece] = field(default_factory=list)
    _loops: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.rng = np.random.default_rng(list(self.settings.seed_of(self.index)))
        self._draw(0.0)

    def _draw(self, t0: float) -> None:
        s = self.settings
        lm = _unit(self.rng, (len(s.points), 2))
        vel = _unit(self.rng, 2)
        t1 = np.inf if s.model == "constant" else t0 + float(self.rng.exponential(s.dwell))
        self.pieces.append(Piece(t0, t1, lm, vel))

    def piece_at(self, t: float) -> int:
        """The piece in force at ``t`` (the one with ``t0 <= t < t1``)."""
        while self.pieces[-1].t1 <= t:
            self._draw(self.pieces[-1].t1)
        for k in range(len(self.pieces) - 1, -1, -1):
            if self.pieces[k].t0 <= t:
                return k
        return 0

    def errors(self, cell: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(delta, d)``: the landmark errors (m, 2) and the velocity error of ``cell`` in
        piece ``k``."""
        s, p = self.settings, self.pieces[k]
        return s.rho[cell] * p.landmark[s.index[cell]], s.delta[cell] * p.velocity

    def at(self, loops, cell: int, t: float):
        """The perturbed closed loop of ``cell`` at time ``t`` and when its piece ends."""
        k = self.piece_at(t)
        key = (cell, k)
        if key not in self._loops:
            base = loops[cell]
            delta, d = self.errors(cell, k)
            model = model_for(self.settings.order)
            spec = replace(base.spec, landmarks=base.spec.landmarks + delta)
            M, c = model.closed_loop(spec, self.settings.gains[cell])
            c = np.array(c, dtype=float)
            c[model.input_rows] += d
            self._loops[key] = replace(base, M=M, c=c)
        return self._loops[key], self.pieces[k].t1

    def to_json(self, end: float, goal_cell: int | None) -> dict:
        """The draws up to ``end`` (unit draws: the error of landmark ``j`` in cell ``c`` is
        ``rho[c]`` times ``landmark[j]``), the seed, and the goal ball the run was judged by."""
        s = self.settings
        return {"seed": list(s.seed_of(self.index)),
                "pieces": [{"t0": p.t0, "landmark": p.landmark.tolist(),
                            "velocity": p.velocity.tolist()}
                           for p in self.pieces if p.t0 <= end],
                "goal_ball": None if goal_cell is None else {
                    "cell": goal_cell, "radius": s.balls.get(goal_cell),
                    "certified": s.balls.get(goal_cell) is not None}}
