"""The robot models, one file each, and their registry (FORMULATION 4a, 4b, 6).

* ``single_integrator.py``: ``xdot = u`` (order 1; its LP rows 4a, 4d);
* ``double_integrator.py``: ``xddot = u`` (order 2; its LP rows 4b, 5b);
* ``unicycle.py``: a differential-drive robot through its look-ahead point ``p``, which is
  the single integrator (FORMULATION 10).

The map selects a model by name (``dynamics.model``); ``dynamics.order`` alone still selects
an integrator chain (``Model.by_order``), as it did before the unicycle.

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
from .unicycle import UNICYCLE, Unicycle

#: every model, by the map's ``dynamics.model``
MODELS: dict[str, Model] = {m.key: m for m in (SINGLE_INTEGRATOR, DOUBLE_INTEGRATOR, UNICYCLE)}


def chain_orders() -> list[int]:
    """The ``dynamics.order`` values that select a model alone (the integrator chains)."""
    return sorted({m.order for m in MODELS.values() if m.by_order})


def model_for(which: str | int) -> Model:
    """The model named ``which`` (``dynamics.model``), or the integrator chain of
    ``dynamics.order`` ``which`` (an int)."""
    if isinstance(which, str):
        try:
            return MODELS[which]
        except KeyError:
            raise ValueError(f"no robot model named {which!r} (known: "
                             f"{', '.join(sorted(MODELS))})") from None
    for m in MODELS.values():
        if m.by_order and isinstance(which, int) and not isinstance(which, bool) \
                and m.order == which:
            return m
    raise ValueError(f"no robot model of order {which!r} (known: "
                     f"{', '.join(map(str, chain_orders()))})")


__all__ = ["DOUBLE_INTEGRATOR", "MODELS", "SINGLE_INTEGRATOR", "DoubleIntegrator",
           "DoubleIntegratorGains", "Gains", "Model", "SingleIntegrator",
           "SingleIntegratorGains", "UNICYCLE", "Unicycle", "chain_orders", "model_for"]
