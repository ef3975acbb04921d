"""The differential-drive robot (unicycle) through its look-ahead point (FORMULATION 10).

The robot's axle is at ``(x, y)`` with heading ``th``: ``xdot = v cos th``, ``ydot = v sin
th``, ``thdot = w``. The point ``p = (x, y) + l (cos th, sin th)`` (``l > 0``, the map's
``dynamics.lookahead``) obeys ``pdot = R(th) [v; l w]``, so the inputs

    v = cos th u1 + sin th u2,    w = (-sin th u1 + cos th u2) / l

make it exactly the single integrator ``pdot = u``. The whole first-order design (its LP
rows, margins, certificate, poles and exact simulation) is the design of ``p``: this model
is the single integrator's, with the unicycle's own ``dynamics`` keys, its input box and
its body:

* **the box of u** (``input_bound``, derived): for ``||u||_inf <= ub`` and every ``th``,
  ``|v| <= sqrt(2) ub`` and ``l |w| <= sqrt(2) ub`` (both are a rotation of ``u``, whose
  Euclidean norm is at most ``sqrt(2) ub``, reached at a corner), so ``ub = min(v_max,
  l omega_max) / sqrt(2)`` keeps ``|v| <= v_max`` and ``|w| <= omega_max`` everywhere;
* **the body**: a disc of ``robot.radius`` about the axle lies within ``radius + l`` of
  ``p``, so ``p``'s free space is the map eroded by ``radius + l`` (:meth:`erosion`);
* **the heading** needs no certificate: it is simulated along ``p``'s exact path
  (:func:`heading_along`, in closed form: in a cell ``p`` moves on a straight line).
"""

from __future__ import annotations

from collections.abc import Mapping
from math import sqrt
from typing import Any

import numpy as np

from .single_integrator import SingleIntegrator


def input_bound(lookahead: float, v_max: float, omega_max: float) -> float:
    """The box ``||u||_inf <= ub`` of the look-ahead point's input whose every ``u``, at
    every heading, gives ``|v| <= v_max`` and ``|w| <= omega_max``."""
    return min(v_max, lookahead * omega_max) / sqrt(2.0)


def wheel_input(u0, u1, th, lookahead: float, cos=np.cos, sin=np.sin):
    """``(v, w)`` of the look-ahead input ``u = (u0, u1)`` at heading ``th``, component by
    component (numpy arrays, or CasADi expressions with ``cos``/``sin`` CasADi's)."""
    c, s = cos(th), sin(th)
    return c * u0 + s * u1, (c * u1 - s * u0) / lookahead


def lookahead_point(x0, x1, th, lookahead: float, cos=np.cos, sin=np.sin):
    """``p = (x, y) + l (cos th, sin th)``, component by component."""
    return x0 + lookahead * cos(th), x1 + lookahead * sin(th)


def axle(p: np.ndarray, th: np.ndarray, lookahead: float) -> np.ndarray:
    """The axle positions ``(x, y) = p - l (cos th, sin th)`` of points ``p`` (N, 2)."""
    th = np.asarray(th, dtype=float)
    return np.asarray(p, dtype=float) - lookahead * np.stack([np.cos(th), np.sin(th)], axis=-1)


def heading_along(th0: float, direction: np.ndarray, arc: np.ndarray,
                  lookahead: float) -> np.ndarray:
    """The heading after ``p`` moved the arc lengths ``arc`` on a straight line of unit
    ``direction`` from where the heading was ``th0``: exact.

    With ``u = |u| d`` (``d`` fixed), ``thdot = |u| sin(phi - th) / l`` (``phi``: the angle
    of ``d``), so ``dth / ds = sin(phi - th) / l`` along the arc length ``s``: for ``psi =
    th - phi``, ``tan(psi / 2) = tan(psi0 / 2) exp(-s / l)`` (a tractrix; ``psi0 = pi`` stays,
    the robot drives backwards). Written with ``atan2`` so that every ``psi0`` is exact."""
    phi = float(np.arctan2(direction[1], direction[0]))
    psi0 = float(np.angle(np.exp(1j * (th0 - phi))))  # in (-pi, pi]
    half = 0.5 * psi0  # in (-pi/2, pi/2]: cos >= 0
    e = np.exp(-np.asarray(arc, dtype=float) / lookahead)
    return phi + 2.0 * np.arctan2(np.sin(half) * e, np.cos(half))


class Unicycle(SingleIntegrator):
    """The look-ahead point ``p`` of a differential-drive robot: ``pdot = u``, ``z = p``."""

    key = "unicycle"
    order = 1
    by_order = False
    name = "unicycle"
    state_labels = ("p_x (map units)", "p_y (map units)")
    uses_bounds = ("input_bound", "lookahead", "v_max", "omega_max")
    needs_bounds = {
        "lookahead": " (l > 0: the controlled point's distance ahead of the axle)",
        "v_max": " (the largest forward speed |v|)",
        "omega_max": " (the largest turn rate |omega|, rad per unit time)",
    }
    derived_bounds = {"input_bound": " (the unicycle's box of u is derived: "
                                     "min(v_max, lookahead * omega_max) / sqrt(2))"}
    start_values = ("x", "y", "th")
    has_body = True
    input_bound_keys = "dynamics.v_max or dynamics.lookahead * omega_max"
    field_label = "look-ahead velocity u(p)"

    def derive_bounds(self, dynamics: Mapping[str, Any]) -> dict[str, float]:
        return {"input_bound": input_bound(dynamics["lookahead"], dynamics["v_max"],
                                           dynamics["omega_max"])}

    def stored_dynamics(self, dyn) -> dict[str, Any]:
        return {"model": self.key, "lookahead": float(dyn.lookahead),
                "v_max": float(dyn.v_max), "omega_max": float(dyn.omega_max)}

    def start_point(self, start, dyn):
        """``p`` of the axle ``(x, y)`` and heading ``th`` of a start ``[x, y, th]``."""
        x, y, th = map(float, start)
        p = np.array(lookahead_point(x, y, th, float(dyn.lookahead)))
        return p, (f"the start with axle ({x:.10g}, {y:.10g}) and heading {th:.10g} has its "
                   f"look-ahead point at ({p[0]:.10g}, {p[1]:.10g}), and ")

    def random_starts(self, points, rng, dyn):
        """The axle and a heading uniform in ``[-pi, pi)`` for each random look-ahead point."""
        th = rng.uniform(-np.pi, np.pi, size=len(points))
        ax = axle(points, th, float(dyn.lookahead))
        return [np.array([a[0], a[1], h]) for a, h in zip(ax, th, strict=True)]

    def body(self, segments, fields, seg_index, z, start, dyn):
        """The heading at every sample, exact (:func:`heading_along` segment by segment: in
        a cell ``p`` moves on a straight line, in the direction of ``u`` at the segment's
        start), and the axle ``p - l (cos th, sin th)``."""
        lookahead = float(dyn.lookahead)
        th = np.empty(len(z))
        th0 = float(start[2])
        for k, seg in enumerate(segments):
            sel = np.flatnonzero(seg_index == k)
            z0 = np.asarray(seg.z0, dtype=float)[:2]
            u = np.asarray(fields[k](np.asarray(seg.z0, dtype=float)), dtype=float)[:2]
            speed = float(np.hypot(*u))
            if speed == 0.0:  # at rest (the goal): the heading stays
                th[sel] = th0
                continue
            d = u / speed
            th[sel] = heading_along(th0, d, np.hypot(*(z[sel, :2] - z0).T), lookahead)
            z1 = np.asarray(seg.z1, dtype=float)[:2]
            th0 = float(heading_along(th0, d, np.array([np.hypot(*(z1 - z0))]), lookahead)[0])
        th = np.angle(np.exp(1j * th))  # in (-pi, pi]
        return th, axle(z[:, :2], th, lookahead)

    def wheels(self, u0, u1, th, dyn):
        """:func:`wheel_input` with the map's look-ahead."""
        return wheel_input(u0, u1, th, float(dyn.lookahead))

    def erosion(self, dyn) -> float:
        """``p`` is ``l`` ahead of the axle: the body is within ``radius + l`` of it."""
        return float(dyn.lookahead)


UNICYCLE = Unicycle()
