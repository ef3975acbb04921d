"""polyplan: certified landmark-feedback controllers for robots in polygonal maps.

The public API (``docs/api.md``)::

    import polyplan
    m = polyplan.load_map("maps/fig2.yaml")
    d = polyplan.synthesize(m)
    d.controller([10.0, 45.0])
"""

import typing as _typing

__version__ = "0.1.0"

__all__ = ["ConfigError", "Design", "DesignError", "Failure", "GeometryError",
           "GeometryWarning", "Map", "PolyplanError", "load_map", "synthesize"]

if _typing.TYPE_CHECKING:  # the names below are imported on first use (the CLI stays fast)
    from .api import Design, Failure, Map, load_map, synthesize
    from .errors import ConfigError, DesignError, GeometryError, GeometryWarning, PolyplanError
del _typing  # the namespace holds only public names (and the submodules once imported)


def __getattr__(name: str):
    if name in ("Design", "Failure", "Map", "load_map", "synthesize"):
        from . import api

        return getattr(api, name)
    if name in ("ConfigError", "DesignError", "GeometryError", "GeometryWarning", "PolyplanError"):
        from . import errors

        return getattr(errors, name)
    raise AttributeError(f"module 'polyplan' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The public names (``__all__`` and ``__version__``), not the submodules."""
    return sorted([*__all__, "__version__"])
