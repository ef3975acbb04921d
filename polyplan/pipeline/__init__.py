"""The pipeline layer: the stage registry, input hashes, manifests, caching and atomic
writes; the only code that reads or writes artifact files.

Generic: a stage is its file ``polyplan/stages/<name>.py`` (settings built from the map,
``compute``, encode/decode, summary, figures, verdict: a :class:`Stage`) and one line in
``registry.STAGE_MODULES``. The modules:

* :mod:`.stage`: :class:`Stage`, :class:`RunContext` and the helpers stage files share;
* :mod:`.registry`: the stages in the order of their ``requires`` graph, ``stage_order``;
* :mod:`.cache`: canonical settings, input hashes, manifests, the skip decision;
* :mod:`.files`: atomic file and folder writes, the output folder's lock, leftovers, the
  "every write under ``--out``" check;
* :mod:`.runner`: :func:`compute` (in memory) and :func:`run` (with the cache);
* :mod:`.pipefile`: pipeline files (``pipelines/*.yaml``).

The names below are imported on first use: the command line lists the stages (its
subcommands) without loading the map schema, numpy or shapely.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    ".stage": ("RunContext", "Stage"),
    ".registry": ("STAGE_MODULES", "STAGES", "stage_order"),
    ".cache": ("ARTIFACT_SCHEMA", "cache_problem", "canonical", "input_hash",
               "package_versions", "settings_json"),
    ".files": ("LOCK_NAME", "SCRATCH", "inside", "locked", "os_error", "remove_scratch",
               "write_atomic", "write_file_atomic"),
    ".pipefile": ("PipelineSpec", "load_pipeline"),
    ".runner": ("StageReport", "compute", "run"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = ["ARTIFACT_SCHEMA", "LOCK_NAME", "PipelineSpec", "RunContext", "SCRATCH",
           "STAGES", "STAGE_MODULES", "Stage", "StageReport", "cache_problem", "canonical",
           "compute", "input_hash", "inside", "load_pipeline", "locked", "os_error",
           "package_versions", "remove_scratch", "run", "settings_json", "stage_order",
           "write_atomic", "write_file_atomic"]

if TYPE_CHECKING:
    from .cache import (
        ARTIFACT_SCHEMA,
        cache_problem,
        canonical,
        input_hash,
        package_versions,
        settings_json,
    )
    from .files import (
        LOCK_NAME,
        SCRATCH,
        inside,
        locked,
        os_error,
        remove_scratch,
        write_atomic,
        write_file_atomic,
    )
    from .pipefile import PipelineSpec, load_pipeline
    from .registry import STAGE_MODULES, STAGES, stage_order
    from .runner import StageReport, compute, run
    from .stage import RunContext, Stage


def __getattr__(name: str):
    if name in ("stage", "registry", "cache", "files", "pipefile", "runner"):
        return importlib.import_module(f".{name}", __name__)
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value
