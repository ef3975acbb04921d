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

When the worst case of the errors is a closed form in a norm of some decision variables
that is the same in every row, a :class:`NormTerm` says so instead (first order: every row's
worst landmark error is ``rho ||w||_1 ||k||_1``): both forms then share ``m`` epigraph
variables ``t >= |theta_cols|`` for all rows, instead of one multiplier block (dual) or one
epigraph variable (vertex form) per row and factor. It is exact, since every row's scale is
non-negative: any feasible ``theta`` is feasible with ``t = |theta_cols|``, and ``t >=
|theta_cols|`` makes every row at least as tight as the closed form.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
        from scipy.linalg import block_diag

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


@dataclass(frozen=True)
class NormTerm:
    """Row ``k`` of a robust set gains ``scale[k] * ||theta[cols]||_1 + const[k]``, the
    closed-form worst case of errors that enter every row through the same variables
    (``scale >= 0``)."""

    cols: np.ndarray  # (m,) indices into theta
    scale: np.ndarray  # (K,), non-negative
    const: np.ndarray  # (K,)

    def __post_init__(self):
        if np.any(np.asarray(self.scale) < 0):
            raise ValueError("a norm term's scales must be non-negative (else it is not convex)")

    def value(self, theta: np.ndarray) -> np.ndarray:
        """Every row's term at ``theta`` (K,)."""
        return self.scale * float(np.abs(theta[self.cols]).sum()) + self.const


def _norm_columns(sets: list[RobustSet]) -> int:
    return sum(len(c) for c in _norm_term_cols(sets))


def _norm_rows(cols: list[np.ndarray], n_cols: int, t0: int):
    """The rows ``+-theta_j - t_j <= 0`` of the norm terms over the columns ``cols`` (one
    array per term, in order; ``t`` from column ``t0``), as (A, uba) with ``n_cols``
    columns."""
    blocks = []
    col = t0
    for c in cols:
        m = len(c)
        A = np.zeros((2 * m, n_cols))
        j = np.arange(m)
        A[2 * j, c] = 1.0
        A[2 * j + 1, c] = -1.0
        A[2 * j, col + j] = A[2 * j + 1, col + j] = -1.0
        blocks.append(A)
        col += m
    if not blocks:
        return np.zeros((0, n_cols)), np.zeros(0)
    A = np.vstack(blocks)
    return A, np.zeros(len(A))


def _norm_term_cols(sets: list[RobustSet]) -> list[np.ndarray]:
    return [s.norm.cols for s in sets if s.norm is not None]


@dataclass
class RobustSet:
    """K robust constraints over one polytope ``Q`` (times the error factors); row k is
    ``(C[k] theta + c0[k]) . s + sum_f (C_f[k] theta + c0_f[k]) . z_f + D[k] theta + d0[k]
    (+ norm.scale[k] ||theta[norm.cols]||_1 + norm.const[k]) <= 0`` for all s in Q and z_f in
    P_f."""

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
    norm: NormTerm | None = None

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
    factor; the norm terms' epigraph variables ``t`` last). Rows: every set's equations
    ``G_f^T lambda_kf - C_f[k] theta = c0_f[k]`` (row k, then factor f), then every set's
    inequalities ``sum_f h_f . lambda_kf + D[k] theta (+ scale_k 1^T t) <= -d0[k] (- const_k)``;
    columns: theta, the lambdas (row k, then factor f), t. Built block by block, without a
    loop over the rows."""
    n = len(lb)
    n_lam = sum(s.K * sum(len(P.h) for P, *_ in s.parts()) for s in sets)
    n_eq = sum(s.K * sum(P.dim for P, *_ in s.parts()) for s in sets)
    n_in = sum(s.K for s in sets)
    n_t = _norm_columns(sets)
    A = np.zeros((n_eq + n_in, n + n_lam + n_t))
    P = np.zeros(A.shape, dtype=bool)
    lba = np.empty(n_eq + n_in)
    uba = np.empty(n_eq + n_in)
    row, col = 0, n
    lam_cols = []  # per set: per factor, its multipliers' columns (K, r) and h
    for s in sets:
        parts = s.parts()
        K, DS, R = s.K, sum(Qf.dim for Qf, *_ in parts), sum(len(Qf.h) for Qf, *_ in parts)
        rk, ck = np.arange(K)[:, None] * DS + row, np.arange(K)[:, None] * R + col
        od = orr = 0
        blocks = []
        for Qf, C, c0, Cm, Gm in parts:
            r, ds = len(Qf.h), Qf.dim
            ri = rk + od + np.arange(ds)  # (K, ds)
            ci = ck + orr + np.arange(r)  # (K, r)
            A[ri.ravel(), :n] = -C.reshape(K * ds, n)
            P[ri.ravel(), :n] = Cm.reshape(K * ds, n)
            A[ri[:, :, None], ci[:, None, :]] = Qf.G.T
            P[ri[:, :, None], ci[:, None, :]] = Gm.T
            lba[ri] = uba[ri] = c0
            blocks.append((ci, Qf.h))
            od += ds
            orr += r
        lam_cols.append(blocks)
        row += K * DS
        col += K * R
    t_col = n + n_lam
    for s, blocks in zip(sets, lam_cols, strict=True):
        _, Dm = s.masks()
        ri = row + np.arange(s.K)
        A[ri, :n] = s.D
        P[ri, :n] = Dm
        for ci, h in blocks:
            A[ri[:, None], ci] = h
            P[ri[:, None], ci] = True
        lba[ri] = -np.inf
        uba[ri] = -s.d0
        if s.norm is not None:
            m = len(s.norm.cols)
            A[ri, t_col:t_col + m] = s.norm.scale[:, None]
            P[ri, t_col:t_col + m] = True
            uba[ri] -= s.norm.const
            t_col += m
        row += s.K
    NA, nu = _norm_rows(_norm_term_cols(sets), A.shape[1], n + n_lam)
    lbx = np.concatenate([lb, np.zeros(n_lam + n_t)])
    ubx = np.concatenate([ub, np.full(n_lam + n_t, np.inf)])
    return LinearProgram(np.vstack([A, NA]), np.concatenate([lba, np.full(len(nu), -np.inf)]),
                         np.concatenate([uba, nu]), lbx, ubx,
                         np.concatenate([cost, np.zeros(n_lam + n_t)]), n,
                         np.vstack([P, NA != 0]))


def block_pattern(Q: Polytope) -> np.ndarray:
    """Structural pattern of ``G``: dense within each factor of a product polytope (the
    split dual of FORMULATION 4b), so that axis-aligned faces do not change it."""
    return Q.pattern if Q.pattern is not None else np.ones(Q.G.shape, dtype=bool)


def vertex_program(sets: list[RobustSet], lb: np.ndarray, ub: np.ndarray,
                   cost: np.ndarray) -> LinearProgram:
    """The same constraints enforced at every vertex of Q instead (FORMULATION 5): row
    ``(k, v)`` is ``(C[k]^T s_v + D[k]) theta + sum_f e_kf <= -(c0[k] . s_v + d0[k])``, and
    each error factor's epigraph variable obeys ``(C_f[k]^T z_u) theta - e_kf <= -c0_f[k] . z_u``
    at every vertex ``z_u`` of its factor (without error factors there is no ``e``); a norm
    term adds ``scale_k 1^T t`` to every row of its set, with ``t >= |theta_cols|`` (columns
    after the ``e``)."""
    n = len(lb)
    n_e = sum(s.K * len(s.errors) for s in sets)
    n_t = _norm_columns(sets)
    nx = n + n_e + n_t
    blocks, rhs, pats = [], [], []
    e_col, t_col = n, n + n_e
    for s in sets:
        V = s.Q.vertices  # (nv, ds)
        nf = len(s.errors)
        # (K, nv, n): sum over ds of V[v, i] C[k, i, :]
        coef = np.einsum("vi,kin->kvn", V, s.C) + s.D[:, None, :]
        Cm, Dm = s.masks()
        pat = (Cm.any(axis=1) | Dm)[:, None, :].repeat(len(V), axis=1)
        E = np.zeros((s.K, len(V), nx - n))
        for k in range(s.K):
            E[k, :, e_col - n + k * nf:e_col - n + (k + 1) * nf] = 1.0
        Epat = E != 0
        r = s.c0 @ V.T + s.d0[:, None]
        if s.norm is not None:
            m = len(s.norm.cols)
            E[:, :, t_col - n:t_col - n + m] = s.norm.scale[:, None, None]
            Epat[:, :, t_col - n:t_col - n + m] = True
            r = r + s.norm.const[:, None]
        blocks.append(np.concatenate([coef, E], axis=2).reshape(-1, nx))
        pats.append(np.concatenate([pat, Epat], axis=2).reshape(-1, nx))
        rhs.append(-r.ravel())
        for fi, f in enumerate(s.errors):
            Z = f.P.vertices
            fc = np.einsum("ui,kin->kun", Z, f.C)
            fpat = f.mask().any(axis=1)[:, None, :].repeat(len(Z), axis=1)
            Ef = np.zeros((s.K, len(Z), nx - n))
            for k in range(s.K):
                Ef[k, :, e_col - n + k * nf + fi] = -1.0
            blocks.append(np.concatenate([fc, Ef], axis=2).reshape(-1, nx))
            pats.append(np.concatenate([fpat, Ef != 0], axis=2).reshape(-1, nx))
            rhs.append(-(f.c0 @ Z.T).ravel())
        e_col += s.K * nf
        if s.norm is not None:
            t_col += len(s.norm.cols)
    NA, nu = _norm_rows(_norm_term_cols(sets), nx, n + n_e)
    A = np.vstack(blocks + [NA])
    uba = np.concatenate(rhs + [nu])
    return LinearProgram(A, np.full(len(uba), -np.inf), uba,
                         np.concatenate([lb, np.full(n_e, -np.inf), np.zeros(n_t)]),
                         np.concatenate([ub, np.full(n_e + n_t, np.inf)]),
                         np.concatenate([cost, np.zeros(n_e + n_t)]), n,
                         np.vstack(pats + [NA != 0]))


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
        if s.norm is not None:  # its closed form, the same at every vertex
            vals = vals + s.norm.value(theta)[:, None]
        out.append((vals.max(axis=1), np.argmax(vals, axis=1)))
    return out
