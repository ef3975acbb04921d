"""Exceptions a user can cause. The CLI prints ``str(error)`` on one line and exits 2.

Every message names the offending thing: the file, the YAML path, the cell id or the
coordinates. Anything that is *not* a ``PolyplanError`` is a bug in polyplan.
"""

from __future__ import annotations


class PolyplanError(Exception):
    """Base class of every error caused by user input."""

    exit_code = 2

    def __init__(self, message: str, *, where: str | None = None):
        self.where = where
        self.detail = message
        super().__init__(f"{where}: {message}" if where else message)

    def located(self, prefix: str) -> PolyplanError:
        """The same error, with ``prefix`` (e.g. the file name) in front of its location."""
        where = f"{prefix}: {self.where}" if self.where else prefix
        return type(self)(self.detail, where=where)


class ConfigError(PolyplanError):
    """The map or pipeline file is malformed: unknown key, wrong type, bad value."""


class GeometryError(PolyplanError):
    """The environment or the user's cells are geometrically invalid."""


class PlanError(PolyplanError):
    """No high-level plan exists for the objective (e.g. no cycle around the hole)."""


class PipelineError(PolyplanError):
    """A stage cannot run: unknown stage, missing upstream artifact, etc."""


class DesignError(PolyplanError):
    """The input is valid but the design fails: infeasible cells, a failed certificate.
    The stage's artifacts are written (they explain why); the exit code is 1, not 2."""

    exit_code = 1


class GeometryWarning(UserWarning):
    """Something in the input geometry was dropped on the way in (e.g. a z coordinate)."""
