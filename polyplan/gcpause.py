"""Pause Python's cyclic garbage collector where many small objects that are never cyclic
garbage are built: while a map is read and checked, and where the check stage builds its
certificates (about ten margins a cell: some 60,000 objects on a 6,000-cell map), unpickles
them from the process pool's workers and writes their JSON.

Reading a large map allocates a few hundred thousand small objects that all stay alive
(the YAML values, the rings, the triangles, the cells' vertex lists, the merge's edge
table). Each allocation burst triggers collections, and the full ones walk every live
object again: reading and validating the 6,408-cell benchmark hall took 3.0 s of CPU
with them and 2.3 s without (before the geometry was done in bulk), and they freed
nothing (these objects hold no reference cycles; what they drop, reference counting
frees at once). :func:`paused` switches the collector off for such a phase and back on
after it; it changes no result, only when cycles are reclaimed. (In the check stage the
collections walked the map, the controllers and the certificates built so far: 0.6 s of the
1.0 s the parent spent unpickling the workers' certificates on the 6,408-cell hall.)
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_LOCK = threading.Lock()
_depth = 0  # phases in progress (nested, or in several threads)
_was_enabled = False  # the collector's state when the first of them began


@contextmanager
def paused() -> Iterator[None]:
    """No cyclic collection inside the ``with`` block (nested blocks and threads are
    counted: the collector is switched back on, if it was on, when the last one ends)."""
    global _depth, _was_enabled
    with _LOCK:
        if _depth == 0:
            _was_enabled = gc.isenabled()
            gc.disable()
        _depth += 1
    try:
        yield
    finally:
        with _LOCK:
            _depth -= 1
            if _depth == 0 and _was_enabled:
                gc.enable()


def freeze_inherited() -> None:
    """In a forked worker: what it inherited from its parent (the inputs of its tasks) is
    never garbage; moved to the permanent generation, no collection walks it again (nor
    touches its pages, which fork shares copy-on-write). A worker forked inside
    :func:`paused` inherits the pause, not the phase that holds it: the collector is
    switched back on (as the parent had it), so that the worker collects its own cycles."""
    global _depth
    gc.freeze()
    with _LOCK:
        if _depth:
            _depth = 0
            if _was_enabled:
                gc.enable()
