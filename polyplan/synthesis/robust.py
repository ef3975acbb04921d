"""Robust linear constraints and their LP dual (FORMULATION 4).

A robust constraint reads "for all s in Q = {s : G s <= h}: c(theta) . s + d(theta) <= 0"
with ``c(theta) = C theta + c0`` and ``d(theta) = D theta + d0`` affine in the decision
variables. By LP strong duality (Q non-empty and bounded) it holds iff

    exists lambda >= 0 :  G^T lambda = c(theta),   h^T lambda + d(theta) <= 0,

one fresh ``lambda`` per robust constraint. This module is the same for every system
order: a model only has to produce :class:`RobustSet` values. ``Q`` may be a product of
polytopes (second order: cell x velocity box); its ``G`` is then block diagonal and
``G^T lambda = c`` splits into one equation block per factor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import block_diag


@dataclass(frozen=True)
class Polytope:
    """``{s : G s <= h}`` together with its vertices (known to the caller, never
    enumerated here: cells and boxes come with theirs)."""

    G: np.ndarray  # (r, ds)
    h: np.ndarray  # (r,)
    vertices: np.ndarray  # (nv, ds)
    pattern: np.ndarray | None = None  # structural non-zeros of G (default: dense)

    @property
    def dim(self) -> int:
        return self.G.shape[1]

    def product(self, other: Polytope) -> Polytope:
        """``self x other``: block-diagonal ``G``, vertices = all pairs."""
        va = np.repeat(self.vertices, len(other.vertices), axis=0)
        vb = np.tile(other.vertices, (len(self.vertices), 1))
        pattern = block_diag(np.ones(self.G.shape), np.ones(other.G.shape)) > 0
        return Polytope(block_diag(self.G, other.G), np.concatenate([self.h, other.h]),
                        np.hstack([va, vb]), pattern)


@dataclass
class RobustSet:
    """K robust constraints over one polytope ``Q``; row k is
    ``(C[k] theta + c0[k]) . s + D[k] theta + d0[k] <= 0`` for all s in Q."""

    Q: Polytope
    C: np.ndarray  # (K, ds, n_theta)
    c0: np.ndarray  # (K, ds)
    D: np.ndarray  # (K, n_theta)
    d0: np.ndarray  # (K,)
    family: list[str] = field(default_factory=list)  # e.g. "clf", "barrier"
    index: list[int | None] = field(default_factory=list)  # face / row within the family
    C_mask: np.ndarray | None = None  # structural non-zeros of C (default: C != 0)
    D_mask: np.ndarray | None = None  # structural non-zeros of D (default: D != 0)

    def masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Entries that may be non-zero for *some* cell of this structure: the sparsity
        pattern that CasADi solvers are built and cached for."""
        C = self.C != 0 if self.C_mask is None else self.C_mask | (self.C != 0)
        D = self.D != 0 if self.D_mask is None else self.D_mask | (self.D != 0)
        return C, D

    @property
    def K(self) -> int:
        return len(self.d0)


@dataclass(frozen=True)
class LinearProgram:
    """``min cost . x  s.t.  lba <= A x <= uba,  lbx <= x <= ubx`` (dense, small).
    ``pattern`` marks the structural non-zeros of ``A`` (a superset of ``A != 0``)."""

    A: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    cost: np.ndarray
    n_theta: int  # the first n_theta entries of x are the model's variables
    pattern: np.ndarray | None = None


def dual_program(sets: list[RobustSet], lb: np.ndarray, ub: np.ndarray,
                 cost: np.ndarray) -> LinearProgram:
    """The ordinary LP equivalent to the robust constraints (one lambda per constraint)."""
    n = len(lb)
    n_lam = sum(s.K * len(s.Q.h) for s in sets)
    n_eq = sum(s.K * s.Q.dim for s in sets)
    n_in = sum(s.K for s in sets)
    A = np.zeros((n_eq + n_in, n + n_lam))
    P = np.zeros(A.shape, dtype=bool)
    lba = np.empty(n_eq + n_in)
    uba = np.empty(n_eq + n_in)
    row, col = 0, n
    for s in sets:
        r, ds = len(s.Q.h), s.Q.dim
        Cm, _ = s.masks()
        Gm = block_pattern(s.Q)
        for k in range(s.K):
            # G^T lambda - C theta = c0
            A[row:row + ds, :n] = -s.C[k]
            A[row:row + ds, col:col + r] = s.Q.G.T
            P[row:row + ds, :n] = Cm[k]
            P[row:row + ds, col:col + r] = Gm.T
            lba[row:row + ds] = uba[row:row + ds] = s.c0[k]
            row += ds
            col += r
    col = n
    for s in sets:
        r = len(s.Q.h)
        _, Dm = s.masks()
        for k in range(s.K):
            # h^T lambda + D theta <= -d0
            A[row, :n] = s.D[k]
            A[row, col:col + r] = s.Q.h
            P[row, :n] = Dm[k]
            P[row, col:col + r] = True
            lba[row], uba[row] = -np.inf, -s.d0[k]
            row += 1
            col += r
    lbx = np.concatenate([lb, np.zeros(n_lam)])
    ubx = np.concatenate([ub, np.full(n_lam, np.inf)])
    return LinearProgram(A, lba, uba, lbx, ubx, np.concatenate([cost, np.zeros(n_lam)]), n, P)


def block_pattern(Q: Polytope) -> np.ndarray:
    """Structural pattern of ``G``: dense within each factor of a product polytope (the
    split dual of FORMULATION 4b), so that axis-aligned faces do not change it."""
    return Q.pattern if Q.pattern is not None else np.ones(Q.G.shape, dtype=bool)


def vertex_program(sets: list[RobustSet], lb: np.ndarray, ub: np.ndarray,
                   cost: np.ndarray) -> LinearProgram:
    """The same constraints enforced at every vertex of Q instead (FORMULATION 5): row
    ``(k, v)`` is ``(C[k]^T s_v + D[k]) theta <= -(c0[k] . s_v + d0[k])``."""
    blocks, rhs, pats = [], [], []
    for s in sets:
        V = s.Q.vertices  # (nv, ds)
        # (K, nv, n): sum over ds of V[v, i] C[k, i, :]
        coef = np.einsum("vi,kin->kvn", V, s.C) + s.D[:, None, :]
        blocks.append(coef.reshape(-1, len(lb)))
        Cm, Dm = s.masks()
        pat = (Cm.any(axis=1) | Dm)[:, None, :].repeat(len(V), axis=1)
        pats.append(pat.reshape(-1, len(lb)))
        rhs.append(-(s.c0 @ V.T + s.d0[:, None]).ravel())
    A = np.vstack(blocks)
    uba = np.concatenate(rhs)
    return LinearProgram(A, np.full(len(uba), -np.inf), uba, lb.copy(), ub.copy(), cost.copy(),
                         len(lb), np.vstack(pats))


def worst_values(sets: list[RobustSet], theta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each set: the largest value of every constraint over Q's vertices at ``theta``,
    and the index of the vertex where it is reached."""
    out = []
    for s in sets:
        c = s.C @ theta + s.c0  # (K, ds)
        d = s.D @ theta + s.d0  # (K,)
        vals = c @ s.Q.vertices.T + d[:, None]  # (K, nv)
        arg = np.argmax(vals, axis=1)
        out.append((vals[np.arange(s.K), arg], arg))
    return out
