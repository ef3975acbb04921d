"""The nondimensional frame of one cell: where every LP, QP and certificate is computed.

A map may be drawn in millimetres or kilometres, far from the origin or at it; the same
problem in other units must get the same answer. So each cell's problem is moved to
coordinates scaled to the problem before any number reaches a solver or a tolerance:

* **lengths** relative to the cell: ``x' = (x - o) / L`` with ``o`` a point of the cell
  (its centroid, or the mean of its vertices) and ``L`` the cell's **unit**, its diameter
  (the largest extent of its vertices along an axis);
* **time** in units of ``T = L / speed``, the time the robot's characteristic speed (the
  input bound of a first-order robot, the velocity bound of a second-order one) takes to
  cross the cell, so that speeds are of order one too: a speed ``q`` becomes ``q T / L``,
  an acceleration ``q T^2 / L``, a rate (a gain of ``K_h``, ``K_V``, ``K_vel``) ``c T``.
  The synthesis solves in this frame; a certificate, whose tolerances are relative to the
  very terms they compare (homogeneous in every unit), needs the lengths alone (``T = 1``).

Every controller of FORMULATION 4 is linear and homogeneous in the displacements
``y_j - x`` (and ``v``): in the frame its gains are ``k T`` (first order) or ``K1 T^2``,
``K2 T`` (second order), and the stored gains are those divided back.

**The same numbers in every unit system.** The same map in other units has the same frame
data in exact arithmetic, but not in floating point: the map's coordinates are rounded
differently, and the solvers (whose tolerances decide among near-optimal vertices of
degenerate LPs) would amplify that round-off to differences of some 1e-8 in the gains. So
the synthesis rounds every datum of a cell's problem in the frame to a grid
(:func:`snap`: ``2^-40`` absolute for coordinates, which are of order one; 40 significant
bits for bounds and gains, :func:`snap_relative`) and recomputes the cell's normals from
its rounded vertices: the same map in any units then gives the solvers the same floats (but
for a datum within its round-off of a grid line's midpoint), and the same gains. The
rounding moves the cell by about 1e-12 of its size; the certificate evaluates the cell as
stored, unrounded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The grid of the synthesis' frame data: ``2^-GRID_BITS`` (about 1e-12).
GRID_BITS = 40
_GRID = float(2 ** GRID_BITS)


def snap(a):
    """Frame coordinates (of order one) rounded to the absolute grid ``2^-40``."""
    return np.round(np.asarray(a, dtype=float) * _GRID) / _GRID


def snap_relative(a):
    """Numbers rounded to 40 significant bits (bounds, gains: any magnitude)."""
    m, e = np.frexp(np.asarray(a, dtype=float))
    return np.ldexp(np.round(m * _GRID) / _GRID, e)


def unit_of(vertices: np.ndarray) -> float:
    """The largest axis extent of ``vertices`` (``1`` for no extent, or one that is not
    finite: such a cell is refused elsewhere)."""
    v = np.asarray(vertices, dtype=float)
    if not len(v):
        return 1.0
    d = float(np.max(np.ptp(v, axis=0)))
    if not (math.isfinite(d) and d > 0):
        return 1.0
    return d


@dataclass(frozen=True)
class Frame:
    """``x' = (x - origin) / unit`` for positions, ``t' = t / time``; a quantity of length
    dimension 1 and time dimension ``-p`` (a speed: ``p = 1``) becomes ``q time^p / unit``."""

    origin: np.ndarray  # (2,), map coordinates
    unit: float = 1.0  # map units per frame length unit (the cell's diameter)
    time: float = 1.0  # time units per frame time unit

    @staticmethod
    def of(vertices: np.ndarray, origin: np.ndarray | None = None,
           speed: float | None = None) -> Frame:
        """The frame of a cell with these vertices, centred on ``origin`` (default: the
        mean of the vertices); with a characteristic ``speed``, time in units that make it
        about one."""
        v = np.asarray(vertices, dtype=float)
        o = v.mean(axis=0) if origin is None else np.asarray(origin, dtype=float)
        unit = unit_of(v)
        time = 1.0
        if speed is not None and math.isfinite(speed) and speed > 0:
            time = unit / float(speed)
        return Frame(o, unit, time)

    @staticmethod
    def coerce(frame) -> Frame:
        """A :class:`Frame`, or an origin alone (a frame of unit 1: translated only)."""
        if isinstance(frame, Frame):
            return frame
        return Frame(np.asarray(frame, dtype=float), 1.0)

    @property
    def inverse(self) -> float:
        """``1 / unit``."""
        return 1.0 / self.unit

    def factor(self, power: int) -> float:
        """What a length per time^``power`` is multiplied by in the frame (``power`` 0: a
        length, 1: a speed, 2: an acceleration): ``time^power / unit``."""
        return self.time ** power / self.unit

    def size(self, q, power: int = 0):
        """A length (``power`` 0), speed (1) or acceleration (2), or an array of them, in
        the frame."""
        return q * self.factor(power)

    def size_to_map(self, q, power: int = 0):
        """... and back in map units."""
        return q / self.factor(power)

    def rate(self, c):
        """A rate (1 / time) in the frame."""
        return c * self.time

    def point_to_map(self, p) -> np.ndarray:
        """A state in the frame (``x``, or ``x`` then ``v``) in map coordinates."""
        p = np.array(p, dtype=float)
        p[..., :2] *= self.unit
        p[..., :2] += self.origin
        if p.shape[-1] > 2:
            p[..., 2:] *= self.unit / self.time
        return p

    def rows(self, G: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``G s <= h`` over ``s = x`` or ``s = (x, v)`` (map units) in the frame, each
        divided by ``unit`` (``G`` keeps its position columns; the velocity columns are
        divided by ``time``)."""
        G = np.asarray(G, dtype=float)
        h = np.asarray(h, dtype=float) - G[:, :2] @ self.origin
        if self.unit != 1.0:
            h = h * self.inverse
        if G.shape[1] > 2 and self.time != 1.0:
            G = G.copy()
            G[:, 2:] = G[:, 2:] / self.time
        return G, h
