import os

from hypothesis import HealthCheck, settings

# CI runs a fixed, derandomized set of examples so that a landing never depends on luck;
# locally hypothesis explores new examples (and remembers failures in .hypothesis/).
settings.register_profile("ci", derandomize=True, deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", deadline=None, max_examples=600,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if os.environ.get("CI") else os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def _import_the_whole_package() -> None:
    """Hypothesis draws numbers from the constants of the project's modules that are
    imported when it generates (its "local constants"), so a test's examples used to depend
    on which modules earlier tests had imported: adding a module, or running a file alone,
    changed the examples of tests that never use it. Every module is imported once, before
    any test, so that each test gets the same examples however the suite is run."""
    import importlib
    import pkgutil

    import polyplan

    for mod in pkgutil.walk_packages(polyplan.__path__, "polyplan."):
        if not mod.name.endswith("__main__"):
            try:
                importlib.import_module(mod.name)
            except ImportError:  # an optional extra (rasterio, dask) not installed
                pass


_import_the_whole_package()
