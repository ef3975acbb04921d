"""The gains' transversal poles (FORMULATION 6) and the rules they must meet: stable, and
real for relative degree 2 (FORMULATION 5b). A leaf module (numpy only): validation and
synthesis check the gains before any LP without importing the certificates or the
solvers; the certificates apply the same rules to stored gains."""

from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .tolerances import REAL_POLE_TOL


def transversal_matrix(K) -> np.ndarray:
    """``A - B K`` of the relative-degree-r chain (A: shift, B = e_r)."""
    K = np.atleast_1d(np.asarray(K, dtype=float))
    r = len(K)
    A = np.diag(np.ones(r - 1), 1) if r > 1 else np.zeros((1, 1))
    B = np.zeros((r, 1))
    B[-1, 0] = 1.0
    return A - B @ K[None, :]


def transversal_poles(K) -> np.ndarray:
    """Poles of ``A - B K`` for the relative-degree-r chain: the eigenvalues of the state
    matrix, as python-control's ``StateSpace.poles`` computes them (numpy's eigvals),
    without importing python-control (and matplotlib, which it imports): `polyplan
    validate` and synthesis check the gains' poles and load neither. The check stage
    computes them with python-control and compares (``certify.check_controllers``)."""
    return np.sort_complex(np.linalg.eigvals(transversal_matrix(K)).astype(complex))


def gain_poles(gains: dict[str, list[float]]) -> dict[str, np.ndarray]:
    return {name: transversal_poles(K) for name, K in gains.items() if K is not None}


def psi_roots(K_h) -> tuple[float, float]:
    """``(p1, p2)``: the magnitudes of the real roots of ``s^2 + k1 s + k0``, larger first
    (FORMULATION 5b: ``psi = hdot + p1 h`` obeys ``psidot + p2 psi >= 0``)."""
    k0, k1 = (float(v) for v in K_h)
    d = float(np.sqrt(max(k1 * k1 - 4.0 * k0, 0.0)))
    return 0.5 * (k1 + d), 0.5 * (k1 - d)


def fmt_poles(poles) -> str:
    def one(p):
        p = complex(p)
        if abs(p.imag) < 1e-12:
            return f"{p.real:.6g}"
        return f"{p.real:.6g}{p.imag:+.6g}j"

    return "[" + ", ".join(one(p) for p in poles) + "]"


def real_pole_alternative(K) -> list[float]:
    """Gains ``[k0, k1]`` with the same ``k1`` (sum of the poles) and real poles
    ``-0.6 k1, -0.4 k1``: ``k0 = 0.24 k1^2`` (so ``[0.1, 0.5]`` becomes ``[0.06, 0.5]``)."""
    k1 = float(K[1])
    return [float(f"{0.24 * k1 * k1:.6g}"), k1]


def check_gains(gains: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """Raise if a gain does not stabilize its transversal dynamics, or (relative degree 2)
    has complex poles, for which the ECBF/ECLF argument proves nothing (FORMULATION 5b, 6).
    Runs before any LP."""
    poles = gain_poles(gains)
    for name, p in poles.items():
        if np.any(p.real >= 0):
            raise ConfigError(
                f"the transversal dynamics of {name} = {list(gains[name])} are not stable: "
                f"poles {fmt_poles(p)} (every real part must be negative)", where=f"gains.{name}")
        if len(p) == 2 and np.any(np.abs(p.imag) > REAL_POLE_TOL * np.abs(p).max()):
            alt = real_pole_alternative(gains[name])
            raise ConfigError(
                f"{name} = {list(gains[name])} has complex poles {fmt_poles(p)}: the "
                "second-order barrier and Lyapunov arguments need real poles "
                f"(k0 <= k1^2 / 4), e.g. {name}: {alt} (poles "
                f"{fmt_poles(transversal_poles(alt))})", where=f"gains.{name}")
    return poles
