"""Python's cyclic garbage collector, paused where the check stage builds many small objects
that are never cyclic garbage: its certificates (about ten margins a cell: some 60,000
objects with their lists on a 6,000-cell map), the same certificates unpickled from the
process pool's workers, and their JSON.

Every ~700 new container objects start a collection, and as the survivors pile up the
collections reach the oldest generation, which walks every object alive: the map, the
controllers and the certificates built so far. On the 6,408-cell hall that was 0.6 s of the
1.0 s the parent spent unpickling the workers' certificates. Pausing changes no result
(reference counting still frees everything that is not in a cycle; what is, is collected
once the collector runs again).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def paused() -> Iterator[None]:
    """The collector off inside the block, and back as it was after it (so blocks nest)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def freeze_inherited() -> None:
    """In a forked worker: what it inherited from its parent (the inputs of its tasks) is
    never garbage; moved to the permanent generation, no collection walks it again (nor
    touches its pages, which fork shares copy-on-write)."""
    gc.freeze()
