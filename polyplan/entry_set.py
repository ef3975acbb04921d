"""A second-order cell's certified state set (FORMULATION 5b): the polytope of states
``s = (x, v)`` from which the cell's controller is proven safe, and the rate with which
each of its rows is kept.

    E = {s : G s <= h},   row r:  g_r(s) = h_r - G_r . s >= 0.

A row with a rate ``c_r >= 0`` is *kept*: the design promises ``gdot_r + c_r g_r >= 0`` at
every state of ``E``, so no trajectory leaves ``E`` through that row (with every row of a
polytope kept, ``E`` is forward invariant). The exit row of an exit cell (``V >= 0``, the
exit face) has no rate: it is the one way out. The certificate checks these promises at
the vertices of ``E`` with its own vertex enumeration, and that every state leaving
through the exit face lies in the next cell's ``E`` (the handoff); this module only holds
the data, shared by synthesis and certification.

The kinds of rows:

* ``face``: the cell's own face ``a . x <= b`` (rate ``p1``: kept because its ``psi`` row is
  in ``E``); ``exit``: the exit face (no rate);
* ``velocity``: a row of the velocity set (rate ``K_vel``);
* ``psi``: ``psi = -a . v + p1 (b - a . x) >= 0`` of a face or a carried wall (rate ``p2``:
  kept by the ECBF row ``hddot + k1 hdot + k0 h >= 0``);
* ``wall``: ``a . x <= b`` of a wall carried from the next cell (rate ``p1``).

``source[r]`` says where a row comes from: ``(cell, face)`` of the face it was first
written for (a carried wall keeps the cell and face it was carried from).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tolerances import GEOM_TOL, VELOCITY_INTO_TOL

ROW_KINDS = ("face", "exit", "velocity", "psi", "wall")


@dataclass(frozen=True, eq=False)
class EntrySet:
    G: np.ndarray  # (R, 4): rows over s = (x, v), map coordinates
    h: np.ndarray  # (R,)
    rate: np.ndarray  # (R,): the rate each row is kept with; NaN for the exit row
    kind: tuple[str, ...]
    source: tuple[tuple[int, int] | None, ...]

    def __post_init__(self) -> None:
        R = len(self.h)
        if self.G.shape != (R, 4) or self.rate.shape != (R,) or len(self.kind) != R \
                or len(self.source) != R:
            raise ValueError("entry set: G, h, rate, kind and source must have one row each")

    def __eq__(self, other) -> bool:
        return isinstance(other, EntrySet) and np.array_equal(self.G, other.G) \
            and np.array_equal(self.h, other.h) \
            and np.array_equal(self.rate, other.rate, equal_nan=True) \
            and self.kind == other.kind and self.source == other.source

    @property
    def kept(self) -> np.ndarray:
        """Rows with a rate (every row but the exit row)."""
        return ~np.isnan(self.rate)

    @property
    def carried(self) -> int:
        """How many walls were carried into the cell from the cells after it."""
        return sum(k == "wall" for k in self.kind)

    def in_frame(self, frame) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` of the set in a cell's nondimensional frame (:meth:`Frame.rows
        <polyplan.frame.Frame.rows>`)."""
        return frame.rows(self.G, self.h)

    def values(self, s) -> np.ndarray:
        """``g_r(s) = h_r - G_r . s`` for one state (4,) or many (N, 4)."""
        return self.h - np.asarray(s, dtype=float) @ self.G.T

    def margin(self, x, v) -> tuple[float, int]:
        """``min_r g_r`` over the rows (with rows scaled by ``|G_r|``) and the row attaining
        it: ``(x, v)`` is in ``E`` iff it is ``>= 0``."""
        g = self.values(np.concatenate([np.asarray(x, float), np.asarray(v, float)]))
        g = g / np.maximum(np.linalg.norm(self.G, axis=1), 1e-300)
        r = int(np.argmin(g))
        return float(g[r]), r

    def velocity_into(self, x, v) -> np.ndarray | None:
        """``s v`` for the largest ``s`` in [0, 1] with ``(x, s v)`` in ``E``; None when no
        velocity works (``(x, 0)`` is not in ``E``: ``x`` is outside the set's positions)."""
        x, v = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
        base = self.h - self.G[:, :2] @ x  # g_r(x, 0)
        # (round-off relative to the row's terms: no floor, so that a map in small units or
        # far from the origin is judged alike)
        if np.any(base < -VELOCITY_INTO_TOL * (np.abs(self.h) + np.abs(self.G[:, :2]) @ np.abs(x))):
            return None
        gv = self.G[:, 2:] @ v
        s = 1.0
        pos = gv > 0
        if np.any(pos):
            s = min(1.0, float(np.min(np.maximum(base[pos], 0.0) / gv[pos])))
        return s * v

    def safe_speed(self, X) -> np.ndarray:
        """At each position (N, 2): the largest ``r`` such that every velocity with
        ``|v|_inf <= r`` gives a state in ``E`` (``-inf`` where no velocity does): the part
        of the certified start set a user can read off a map."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        base = self.h[None, :] - X @ self.G[:, :2].T  # g_r(x, 0)
        norm = np.abs(self.G[:, 2:]).sum(axis=1)  # max of G_r[v] . v over |v|_inf <= 1
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(norm[None, :] > 0, base / norm[None, :], np.where(base >= 0, np.inf,
                                                                           -np.inf))
        return r.min(axis=1)

    def speed_limits(self, vertices: np.ndarray, p1: float) -> list[dict]:
        """The speed limits that the carried walls put near corners (FORMULATION 5b), one
        per ``wall`` row: ``psi >= 0`` caps the speed towards the wall at ``p1`` times the
        distance to its line. Where the line passes through a vertex of the cell (the
        corner), that distance is at least ``ratio * d`` at distance ``d`` from the corner
        (``ratio`` = the smallest sine between the line and the cell's edges there), so the
        speed towards the wall is capped at ``per_distance * d``, ``per_distance = p1 *
        ratio``. A line that misses the cell caps the speed at ``p1 * clearance``."""
        out = []
        V = np.asarray(vertices, dtype=float)
        d = len(V)
        for r, k in enumerate(self.kind):
            if k != "wall":
                continue
            a, b = self.G[r, :2], float(self.h[r])
            na = float(np.linalg.norm(a))
            if not na > 0:  # a carried wall whose normal vanished: a constant, no speed limit
                continue
            dist = (b - V @ a) / na  # distance of every vertex to the wall's line
            j = int(np.argmin(dist))
            scale = float(np.max(np.ptp(V, axis=0)))
            item = {"row": r, "source": None if self.source[r] is None else list(self.source[r]),
                    "towards": (a / na).tolist(), "corner": None, "per_distance": None,
                    "clearance": float(max(dist[j], 0.0))}
            if dist[j] <= GEOM_TOL * scale:
                p = V[j]
                ratios = [dist[i] / float(np.linalg.norm(V[i] - p))
                          for i in ((j - 1) % d, (j + 1) % d)]
                item["corner"] = p.tolist()
                item["per_distance"] = float(p1 * max(min(ratios), 0.0))
            out.append(item)
        return out

    def to_json(self) -> dict:
        return {"G": self.G.tolist(), "h": self.h.tolist(),
                "rate": [None if np.isnan(r) else float(r) for r in self.rate],
                "kind": list(self.kind),
                "source": [None if s is None else list(s) for s in self.source]}

    @staticmethod
    def from_json(data: dict) -> EntrySet:
        return EntrySet(np.array(data["G"], dtype=float).reshape(-1, 4),
                        np.array(data["h"], dtype=float),
                        np.array([np.nan if r is None else r for r in data["rate"]], dtype=float),
                        tuple(data["kind"]),
                        tuple(None if s is None else (int(s[0]), int(s[1]))
                              for s in data["source"]))
