"""Validation computes the decomposition and the plan (``config.check_design``) and the
decompose and plan stages compute them again from the same inputs: :func:`once` hands the
stage the value validation already computed (both are frozen dataclasses), so a run does
the work once. Arguments match by value (strings, numbers, sequences, pydantic models) or
by identity (everything else: the environment, the decomposition); the last few calls
are kept, with references to their arguments, so an identity cannot be reused."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import Any

from pydantic import BaseModel

_KEEP = 4
_MEMO: OrderedDict[tuple, tuple[Any, tuple, float]] = OrderedDict()
_reused = 0.0  # seconds of computation handed out from the memo since the last take_reused()
_LOCK = threading.Lock()  # API callers may use threads


def _key(x) -> Any:
    if x is None or isinstance(x, (str, int, float, bool)):
        return x
    if isinstance(x, (tuple, list)):
        return ("seq", tuple(_key(v) for v in x))
    if isinstance(x, BaseModel):
        return ("model", type(x).__qualname__, x.model_dump_json())
    return ("id", id(x))


def once(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, or its value from a recent call with the same arguments."""
    global _reused
    key = (fn.__module__, fn.__qualname__, _key(args), _key(sorted(kwargs.items())))
    with _LOCK:
        hit = _MEMO.get(key)
        if hit is not None:
            _MEMO.move_to_end(key)
            _reused += hit[2]
            return hit[0]
    t0 = time.perf_counter()
    value = fn(*args, **kwargs)
    with _LOCK:
        # the references to the arguments keep their identities valid
        _MEMO[key] = (value, (args, kwargs), time.perf_counter() - t0)
        while len(_MEMO) > _KEEP:
            _MEMO.popitem(last=False)
    return value


def take_reused() -> float:
    """Seconds that the values handed out since the last call took to compute (a stage
    that reused validation's result reports the time of the computation, not ~0)."""
    global _reused
    with _LOCK:
        seconds, _reused = _reused, 0.0
    return seconds
