"""The pipeline's stages, one file each: the stage's settings (a frozen dataclass built
from the map: all the stage reads, and all its input hash covers), ``compute``, its files
and how to read them back, counts, summary, verdict and figures, as a module-level
``STAGE`` (:class:`polyplan.pipeline.Stage`). The maths lives in the modules they call
(``geometry/decompose.py``, ``planning.py``, ``synthesis/``, ``certify.py``, ...); a stage
file is the adapter, and imports them on first use. Registered with one line in
``polyplan/pipeline/registry.py``."""
