"""What a stage is (:class:`Stage`), what a run hands it besides its inputs
(:class:`RunContext`), and the small helpers the stage files share (JSON bytes, figures in
the map's formats, modules imported on first use).

A stage never sees the map: the pipeline builds the stage's *settings* from it (a frozen
dataclass holding only what the stage reads, ``Stage.settings(cfg)``), hashes them, and
passes them to ``compute``, ``files``, ``summary`` and ``verdict``. What is not in the
settings is not hashed, and cannot be read. A field declared with :func:`wording` only
words the verdict's failure line (e.g. whether ``polyplan refine`` would split the cells):
the value does not depend on it, so it is not hashed and changing it reruns nothing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..config import MapConfig
    from ..errors import DesignError


class Lazy:
    """A module imported on first use: a stage command imports only what its stages need
    (``polyplan decompose`` loads no solver, ``validate`` not even the figures)."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr: str):
        return getattr(importlib.import_module(self._name, "polyplan"), attr)


def lazy(module: str, name: str):
    """``module.name`` (``module`` relative to ``polyplan``, e.g. ``.certify``), imported
    when it is first called."""

    def call(*args, **kwargs):
        return getattr(Lazy(module), name)(*args, **kwargs)

    call.__name__ = name
    return call


plots, summaries = Lazy(".plots"), Lazy(".summaries")


def wording(default: Any) -> Any:
    """A settings field that only the verdict's line reads: not in the input hash."""
    return dataclasses.field(default=default, metadata={"hashed": False})


@dataclass
class RunContext:
    """What a run passes to every stage besides its inputs: a progress wrapper
    ``progress(iterable, length, label)`` and flags that change verdicts, not results."""

    progress: Callable[[Any, int, str], Any] = lambda it, n, label: it
    allow_infeasible: bool = False
    keep_going: bool = False  # a failed verdict is reported but does not stop the run
    #: a later stage of the run takes over the verdicts (``Stage.takes_verdicts``: the
    #: refine stage, when on): synthesize's and check's failures are its input, and its
    #: verdict is the one that counts
    refining: bool = False
    verbose: bool = False  # echo the stages' summaries (Markdown tables) too
    jobs: int = 1  # processes for synthesize, check and jitter (results do not depend on it)
    #: a Dask scheduler's address: the synthesize stage's blocks run on its workers instead
    #: (the results do not depend on it either)
    scheduler: str | None = None
    #: ``heartbeat("[stage]")``: a context manager around each stage's work that reports
    #: it is still running when nothing else did for a while (``progress.Heartbeat``)
    heartbeat: Callable[[str], Any] = lambda label: contextlib.nullcontext()


@dataclass(frozen=True)
class Stage:
    """One pipeline stage, defined in its file ``polyplan/stages/<name>.py`` as ``STAGE``.

    ``settings(cfg)`` builds the stage's frozen settings from the map (only what the stage
    reads: they are what its input hash covers, with the upstream hashes). With ``s`` those
    settings and ``up`` the values of the stages in ``requires``: ``compute(s, up, ctx)``
    is pure; ``files(s, value, up)`` turns the value into ``{filename: bytes}``;
    ``load(folder)`` reads the value back when the stage is skipped; ``counts(value)``
    is the run line's numbers. Optional: ``verdict(s, value, ctx)`` raises
    :class:`DesignError` when the (written) result is a failure; ``summary(s, value)`` is
    printed after the stage runs (``-v``); ``publish(s, value, up)`` are files at the top of
    the map's folder (hashed in the manifest too); ``takes_verdicts(s)``: when the stage is
    in the run and this is true, the stages before it only report their failures
    (``ctx.refining``); ``on_failure(s, err, values, present)`` are files published at the
    top of the map's folder when a verdict stops the run and the stage is in it
    (``present``: the files written so far, relative to the map's folder). ``help`` is the
    line of ``polyplan stages``, ``command`` the help of the stage's subcommand."""

    name: str
    requires: tuple[str, ...]
    settings: Callable[[MapConfig], Any]
    compute: Callable[[Any, dict[str, Any], RunContext], Any]
    files: Callable[[Any, Any, dict[str, Any]], dict[str, bytes]]
    load: Callable[[Path], Any]
    counts: Callable[[Any], dict[str, Any]]
    help: str = ""
    command: str = ""
    verdict: Callable[[Any, Any, RunContext], None] | None = None
    summary: Callable[[Any, Any], str] | None = None
    publish: Callable[[Any, Any, dict[str, Any]], dict[str, bytes]] | None = None
    takes_verdicts: Callable[[Any], bool] | None = None
    on_failure: Callable[[Any, DesignError, dict[str, Any], set[str]], dict[str, bytes]] | None \
        = None


class MapView:
    """A mixin for settings handed to code that reads a map (``cfg.name``,
    ``cfg.spec.simulation``) or a spec (``spec.dynamics``): ``spec`` is the settings
    themselves, so only their fields exist, and ``model_copy(update=...)`` (pydantic's
    name) is :func:`dataclasses.replace`."""

    @property
    def spec(self):
        return self

    def model_copy(self, *, update: dict[str, Any]):
        return dataclasses.replace(self, **update)


def json_bytes(data) -> bytes:
    """An artifact's JSON text (``artifacts.json_bytes``: one key, one listed object per line)."""
    from ..artifacts import json_bytes as encode

    return encode(data)


def read_json(path: Path):
    return json.loads(path.read_text(encoding="utf-8"))


def figure(s, stem: str, draw) -> dict[str, bytes]:
    """``{stem.<format>: bytes}`` for the map's ``figures`` formats (PNG always: the report
    embeds it); a figure that fails is a warning, never a failed run (plots.figure_files).
    ``s``: settings with ``figures`` (the map's section) and ``name``."""
    fig = s.figures
    formats = ["png"] + [f for f in fig.format if f != "png"]
    return plots.figure_files(stem, draw, formats, fig.dpi, where=s.name)


def relabel(progress, label: str):
    """``progress`` with every bar labelled ``label``."""
    return lambda it, n, _label: progress(it, n, label)
