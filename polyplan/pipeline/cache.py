"""Input hashes, manifests and the skip decision.

A stage's input hash is the SHA-256 of its name, :data:`ARTIFACT_SCHEMA`, polyplan's
version, the canonical encoding of its settings (:func:`canonical`) and the input hashes
of the stages it requires. Its ``manifest.json`` records that hash and the SHA-256 of
every file it wrote; a stage is skipped only when both still match.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
from datetime import datetime, timezone
from enum import Enum
from importlib import metadata
from pathlib import Path, PurePath
from typing import Any

from pydantic import BaseModel

from .. import __version__
from .stage import Stage, read_json

#: Bump when a stage's output for the same inputs changes (invalidates caches). 3: the
#: input hash covers the stage's settings (``Stage.settings``), not hand-picked map sections.
ARTIFACT_SCHEMA = 3

_PACKAGES = ("numpy", "shapely", "scipy", "networkx", "pydantic", "matplotlib", "casadi",
             "control", "click", "pyyaml")


def canonical(value: Any, where: str = "settings") -> Any:
    """``value`` as plain JSON data, the same for equal values: dataclasses (every field,
    by name, but the :func:`~polyplan.pipeline.stage.wording` ones), pydantic models (their
    JSON dump), numpy arrays and scalars, shapely geometries (WKB), paths, enums, sequences
    and string-keyed mappings. Anything else is a
    ``TypeError``: a setting that cannot be hashed must not be read either."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"__type__": type(value).__qualname__,
                **{f.name: canonical(getattr(value, f.name), f"{where}.{f.name}")
                   for f in dataclasses.fields(value) if f.metadata.get("hashed", True)}}
    if isinstance(value, BaseModel):
        return {"__type__": type(value).__qualname__, **value.model_dump(mode="json")}
    if isinstance(value, (list, tuple)):
        return [canonical(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"{where}: a mapping with keys that are not strings")
        return {k: canonical(v, f"{where}.{k}") for k, v in sorted(value.items())}
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, Enum):
        return canonical(value.value, where)
    import numpy as np

    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": list(value.shape), "data": value.tolist()}
    if isinstance(value, np.generic):
        return value.item()
    from shapely.geometry.base import BaseGeometry

    if isinstance(value, BaseGeometry):
        return {"wkb": value.wkb_hex}
    raise TypeError(f"{where}: cannot hash a {type(value).__name__} (stage settings hold "
                    "data: numbers, strings, arrays, dataclasses, map sections)")


def settings_json(settings: Any) -> str:
    """The canonical JSON of a stage's settings (what its input hash covers)."""
    return json.dumps(canonical(settings), sort_keys=True, allow_nan=True)


def input_hash(stage: Stage, settings: Any, upstream_hashes: dict[str, str]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"stage": stage.name, "schema": ARTIFACT_SCHEMA,
                         "polyplan": __version__,
                         "upstream": [upstream_hashes[r] for r in stage.requires]}).encode())
    h.update(settings_json(settings).encode())
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "polyplan": __version__}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = "not installed"
    try:
        import shapely

        out["geos"] = shapely.geos_version_string
    except Exception:  # noqa: BLE001 - informational only
        pass
    return out


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_digest(manifest: dict) -> str:
    """SHA-256 of the manifest's own fields (all but this one): any edit is seen."""
    rest = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


def make_manifest(name: str, map_name: str, map_file: str, digest: str,
             upstream: dict[str, str], seconds: float, counts: dict[str, Any],
             files: dict[str, bytes], published: dict[str, bytes]) -> dict:
    """The ``manifest.json`` of a stage that ran (``docs/artifacts.md``)."""
    data = {
        "stage": name, "map": map_name, "map_file": map_file,
        "input_hash": digest, "upstream": upstream,
        "wall_time_s": round(seconds, 6), "counts": counts,
        "files": sorted(files),
        "sha256": {f: hashlib.sha256(files[f]).hexdigest() for f in sorted(files)},
        "published": {f: hashlib.sha256(d).hexdigest() for f, d in published.items()},
        "packages": package_versions(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    data["manifest_sha256"] = manifest_digest(data)
    return data


def cache_problem(folder: Path, digest: str) -> tuple[bool, str | None]:
    """(usable, why not): the manifest records ``digest`` and every file, including the
    files the stage published at the top of the map's folder, still has the SHA-256 the
    manifest records. ``why`` is None when there is nothing to say (no manifest yet, or
    the inputs changed)."""
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        return False, None
    try:
        data = read_json(manifest)
        if not isinstance(data, dict):
            raise ValueError("not an object")
    except (OSError, ValueError):
        return False, "manifest.json is damaged"
    if data.get("input_hash") != digest:
        return False, None
    if data.get("manifest_sha256") != manifest_digest(data):
        return False, "manifest.json is damaged (it does not match its own hash)"
    hashes = data.get("sha256")
    if not isinstance(hashes, dict) or sorted(hashes) != sorted(data.get("files", [])):
        return False, "the manifest records no file hashes"
    published = data.get("published", {})
    if not isinstance(published, dict):
        return False, "manifest.json is damaged"
    for base, table in ((folder, hashes), (folder.parent, published)):
        for fname, want in table.items():
            path = base / str(fname)
            if Path(str(fname)).name != fname or not path.is_file() or path.is_symlink():
                return False, f"{path.name} is missing"
            try:
                if sha256_file(path) != want:
                    return False, f"{path.name} does not match its manifest (edited or damaged)"
            except OSError as err:
                return False, f"cannot read {path.name} ({err.strerror})"
    return True, None
