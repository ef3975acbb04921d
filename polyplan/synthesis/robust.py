"""Robust linear constraints and their LP dual (FORMULATION 4).

A robust constraint reads "for all s in Q = {s : G s <= h}: c(theta) . s + d(theta) <= 0"
with ``c(theta) = C theta + c0`` and ``d(theta) = D theta + d0`` affine in the decision
variables. By LP strong duality (Q non-empty and bounded) it holds iff

    exists lambda >= 0 :  G^T lambda = c(theta),   h^T lambda + d(theta) <= 0,

one fresh ``lambda`` per robust constraint. This module is the same for every system
order: a model only has to produce :class:`RobustSet` values. ``Q`` may be a product of
polytopes (second order: cell x velocity box); its ``G`` is then block diagonal and
``G^T lambda = c`` splits into one equation block per factor.

Measurement and velocity errors (FORMULATION 4d) are further factors of the product:
each is an :class:`ErrorFactor` (a box of the error's radius) with its own affine
coefficients. The dual treats them like any other factor (the box's multipliers give the
1-norm of the coefficient); the vertex form gives each factor of each row one epigraph
variable instead of enumerating the product's vertices (``4^m`` of them for ``m``
landmark boxes).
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


@dataclass(frozen=True)
class ErrorFactor:
    """One more independent factor ``z in P`` of a robust set's polytope: row k gains the
    term ``(C[k] theta + c0[k]) . z`` (FORMULATION 4d: a landmark's measurement error, whose
    coefficient is linear in the gains, or the velocity error, whose coefficient is fixed)."""

    name: str  # e.g. "landmark 2", "velocity"
    P: Polytope
    C: np.ndarray  # (K, dz, n_theta)
    c0: np.ndarray  # (K, dz)
    C_mask: np.ndarray | None = None  # structural non-zeros of C (default: C != 0)

    def mask(self) -> np.ndarray:
        return self.C != 0 if self.C_mask is None else self.C_mask | (self.C != 0)


@dataclass
class RobustSet:
    """K robust constraints over one polytope ``Q`` (times the error factors); row k is
    ``(C[k] theta + c0[k]) . s + sum_f (C_f[k] theta + c0_f[k]) . z_f + D[k] theta + d0[k] <= 0``
    for all s in Q and z_f in P_f."""

    Q: Polytope
    C: np.ndarray  # (K, ds, n_theta)
    c0: np.ndarray  # (K, ds)
    D: np.ndarray  # (K, n_theta)
    d0: np.ndarray  # (K,)
    family: list[str] = field(default_factory=list)  # e.g. "clf", "barrier"
    index: list[int | None] = field(default_factory=list)  # face / row within the family
    C_mask: np.ndarray | None = None  # structural non-zeros of C (default: C != 0)
    D_mask: np.ndarray | None = None  # structural non-zeros of D (default: D != 0)
    errors: tuple[ErrorFactor, ...] = ()

    def parts(self) -> list[tuple[Polytope, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """``(polytope, C, c0, C pattern, G pattern)`` of every factor, Q first."""
        Cm, _ = self.masks()
        out = [(self.Q, self.C, self.c0, Cm, block_pattern(self.Q))]
        for f in self.errors:
            out.append((f.P, f.C, f.c0, f.mask(), np.ones(f.P.G.shape, dtype=bool)))
        return out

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
    """The ordinary LP equivalent to the robust constraints (one lambda per constraint and
    factor)."""
    n = len(lb)
    n_lam = sum(s.K * sum(len(P.h) for P, *_ in s.parts()) for s in sets)
    n_eq = sum(s.K * sum(P.dim for P, *_ in s.parts()) for s in sets)
    n_in = sum(s.K for s in sets)
    A = np.zeros((n_eq + n_in, n + n_lam))
    P = np.zeros(A.shape, dtype=bool)
    lba = np.empty(n_eq + n_in)
    uba = np.empty(n_eq + n_in)
    row, col = 0, n
    lam_cols = []  # per set: per row k, the (start, h) of each factor's multipliers
    for s in sets:
        per_row = []
        for k in range(s.K):
            blocks = []
            for Qf, C, c0, Cm, Gm in s.parts():
                r, ds = len(Qf.h), Qf.dim
                # G^T lambda - C theta = c0
                A[row:row + ds, :n] = -C[k]
                A[row:row + ds, col:col + r] = Qf.G.T
                P[row:row + ds, :n] = Cm[k]
                P[row:row + ds, col:col + r] = Gm.T
                lba[row:row + ds] = uba[row:row + ds] = c0[k]
                blocks.append((col, Qf.h))
                row += ds
                col += r
            per_row.append(blocks)
        lam_cols.append(per_row)
    for s, per_row in zip(sets, lam_cols, strict=True):
        _, Dm = s.masks()
        for k in range(s.K):
            # sum_f h_f^T lambda_f + D theta <= -d0
            A[row, :n] = s.D[k]
            P[row, :n] = Dm[k]
            for start, h in per_row[k]:
                A[row, start:start + len(h)] = h
                P[row, start:start + len(h)] = True
            lba[row], uba[row] = -np.inf, -s.d0[k]
            row += 1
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
    ``(k, v)`` is ``(C[k]^T s_v + D[k]) theta + sum_f e_kf <= -(c0[k] . s_v + d0[k])``, and
    each error factor's epigraph variable obeys ``(C_f[k]^T z_u) theta - e_kf <= -c0_f[k] . z_u``
    at every vertex ``z_u`` of its factor (without error factors there is no ``e``)."""
    n = len(lb)
    n_e = sum(s.K * len(s.errors) for s in sets)
    blocks, rhs, pats = [], [], []
    e_col = n
    for s in sets:
        V = s.Q.vertices  # (nv, ds)
        nf = len(s.errors)
        # (K, nv, n): sum over ds of V[v, i] C[k, i, :]
        coef = np.einsum("vi,kin->kvn", V, s.C) + s.D[:, None, :]
        Cm, Dm = s.masks()
        pat = (Cm.any(axis=1) | Dm)[:, None, :].repeat(len(V), axis=1)
        E = np.zeros((s.K, len(V), n_e))
        for k in range(s.K):
            E[k, :, e_col - n + k * nf:e_col - n + (k + 1) * nf] = 1.0
        blocks.append(np.concatenate([coef, E], axis=2).reshape(-1, n + n_e))
        pats.append(np.concatenate([pat, E != 0], axis=2).reshape(-1, n + n_e))
        rhs.append(-(s.c0 @ V.T + s.d0[:, None]).ravel())
        for fi, f in enumerate(s.errors):
            Z = f.P.vertices
            fc = np.einsum("ui,kin->kun", Z, f.C)
            fpat = f.mask().any(axis=1)[:, None, :].repeat(len(Z), axis=1)
            Ef = np.zeros((s.K, len(Z), n_e))
            for k in range(s.K):
                Ef[k, :, e_col - n + k * nf + fi] = -1.0
            blocks.append(np.concatenate([fc, Ef], axis=2).reshape(-1, n + n_e))
            pats.append(np.concatenate([fpat, Ef != 0], axis=2).reshape(-1, n + n_e))
            rhs.append(-(f.c0 @ Z.T).ravel())
        e_col += s.K * nf
    A = np.vstack(blocks)
    uba = np.concatenate(rhs)
    return LinearProgram(A, np.full(len(uba), -np.inf), uba,
                         np.concatenate([lb, np.full(n_e, -np.inf)]),
                         np.concatenate([ub, np.full(n_e, np.inf)]),
                         np.concatenate([cost, np.zeros(n_e)]), n, np.vstack(pats))


def worst_values(sets: list[RobustSet], theta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each set: the largest value of every constraint over Q's vertices (and the worst
    errors) at ``theta``, and the index of the vertex of Q where it is reached."""
    out = []
    for s in sets:
        c = s.C @ theta + s.c0  # (K, ds)
        d = s.D @ theta + s.d0  # (K,)
        vals = c @ s.Q.vertices.T + d[:, None]  # (K, nv)
        for f in s.errors:  # independent factors: their worst cases add up
            cf = f.C @ theta + f.c0  # (K, dz)
            vals = vals + np.max(cf @ f.P.vertices.T, axis=1)[:, None]
        arg = np.argmax(vals, axis=1)
        out.append((vals[np.arange(s.K), arg], arg))
    return out
