"""The robot models, one file each, and their registry (FORMULATION 4a, 4b, 6).

* ``single_integrator.py``: ``xdot = u`` (order 1; its LP rows 4a, 4d);
* ``double_integrator.py``: ``xddot = u`` (order 2; its LP rows 4b, 5b).

A model (:class:`~polyplan.models.base.Model`) owns its state layout, the unpacking of a
cell's stored gains into a typed :class:`~polyplan.models.base.Gains` value, the closed
loop ``(M, c)`` of a cell, its velocity set, its constraint generator and the facts the
stages ask about; the stages look it up with :func:`model_for` instead of branching on
the order. The certificate evaluators register per model in :mod:`polyplan.certify`.

Light to import (numpy, scipy; neither CasADi nor matplotlib): the simulation, the export
and the artifacts read it.
"""

from __future__ import annotations

from .base import Gains, Model
from .double_integrator import DOUBLE_INTEGRATOR, DoubleIntegrator, DoubleIntegratorGains
from .single_integrator import SINGLE_INTEGRATOR, SingleIntegrator, SingleIntegratorGains

#: every model, by the map's ``dynamics.order``
MODELS: dict[int, Model] = {m.order: m for m in (SINGLE_INTEGRATOR, DOUBLE_INTEGRATOR)}


def model_for(order: int) -> Model:
    """The model of ``dynamics.order`` ``order``."""
    try:
        return MODELS[order]
    except (KeyError, TypeError):
        raise ValueError(f"no robot model of order {order!r} (known: "
                         f"{', '.join(map(str, sorted(MODELS)))})") from None


__all__ = ["DOUBLE_INTEGRATOR", "MODELS", "SINGLE_INTEGRATOR", "DoubleIntegrator",
           "DoubleIntegratorGains", "Gains", "Model", "SingleIntegrator",
           "SingleIntegratorGains", "model_for"]
