"""Geometry files (``environment.geometry``): GeoJSON, WKT and DXF -> room and obstacles.

The file is named relative to the map file's folder. It must stay inside that folder
once symlinks are resolved (no absolute path, no ``..`` escape) unless the caller allows
it (``allow_outside``: the API's ``allow_geometry_outside``, the CLI's
``--allow-geometry-outside``); a symlink loop, a missing file, something that is not a
regular file and a file over :data:`MAX_BYTES` are refused. Error messages name the file
and the place in it but never repeat the file's content. Every place-in-the-file error has
one form, ``environment.geometry (FILE): PLACE: what is wrong``, where PLACE is the JSON path
into a GeoJSON file with the feature's name after its index (``features[2] (desk-b).
properties.role``, ``features[0] (room).geometry.coordinates[0]``), ``exterior`` /
``interior 0 (hole0)`` in WKT, ``entity 3 (LWPOLYLINE) (desk)`` in DXF; the geometry checks
of the rings (a ring that crosses itself, overlapping holes) name the same places.

Formats, by suffix:

* ``.geojson`` / ``.json``: a ``Polygon``, a single-part ``MultiPolygon``, a ``Feature``
  holding one, or a ``FeatureCollection`` of one room and any number of obstacles. The
  room is the feature whose property ``role`` is ``room``; without one, the polygon of
  largest area (the first of equal ones). Every other feature is an obstacle (``role``
  absent or ``obstacle``; a ``MultiPolygon`` obstacle is one hole per part) and its
  ``name`` property names the hole. The room's own interior rings are holes too.
* ``.wkt``: one ``POLYGON`` (or a single-part ``MULTIPOLYGON``); interiors are holes.
* ``.dxf`` (needs ``ezdxf``, ``pip install polyplan[dxf]``): the closed ``LWPOLYLINE``
  and ``POLYLINE`` entities of the model space; the largest is the room, the others are
  obstacles (named after their layer when it is a valid name other than ``0``). Open
  polylines and other entities (text, dimensions) are ignored with a warning.

Unnamed holes are ``hole0``, ``hole1``, ... by position. A z coordinate (3-D positions)
is dropped with one :class:`~polyplan.errors.GeometryWarning` per file.
"""

from __future__ import annotations

import errno
import json
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError, GeometryWarning

#: Largest geometry file read (bytes).
MAX_BYTES = 16 * 1024 * 1024
SUFFIXES = (".geojson", ".json", ".wkt", ".dxf")
_GEOJSON_TYPES = ("Point", "MultiPoint", "LineString", "MultiLineString", "GeometryCollection",
                  "Feature", "FeatureCollection")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Ring:
    """One ring read from the file: where it is in the file, its points, its hole name."""

    where: str  # e.g. "features[2] (desk).geometry.coordinates[0]" or "interior 0 (hole0)"
    vertices: np.ndarray  # (k, 2)
    name: str | None = None


@dataclass(frozen=True)
class Geometry:
    """The room (outer boundary) and the obstacles (holes, named) of a geometry file."""

    path: Path  # resolved
    boundary: Ring
    holes: tuple[Ring, ...]


class _Fail(Exception):
    """A problem at a place inside the file (turned into one ConfigError)."""

    def __init__(self, at: str, message: str):
        self.at, self.message = at, message
        super().__init__(message)


# ------------------------------------------------------------------------ the file


def resolve(base: Path, rel: str, *, allow_outside: bool = False,
            where: str = "environment.geometry", suffixes: tuple[str, ...] = SUFFIXES,
            what: str = "a geometry file", max_bytes: int | None = None) -> Path:
    """The real path of geometry file ``rel`` of a map in folder ``base`` (or of another
    file a map names: an occupancy map and its image, with their ``suffixes``)."""
    def fail(msg: str) -> ConfigError:
        return ConfigError(f"'{rel}': {msg}", where=where)

    if not rel.strip():
        raise ConfigError("empty file name", where=where)
    outside_hint = " (allow_geometry_outside / --allow-geometry-outside allows it)"
    if Path(rel).is_absolute() and not allow_outside:
        raise fail(f"an absolute path; {what} is named relative to the map "
                   f"file's folder{outside_hint}")
    try:
        path = (base / rel).resolve(strict=True)
    except FileNotFoundError:
        raise ConfigError(f"file '{rel}' not found (looked in {base.resolve()})",
                          where=where) from None
    except RuntimeError:  # Python < 3.13: "Symlink loop from ..."
        raise fail("a symlink loop") from None
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise fail("a symlink loop") from None
        raise fail(f"cannot be opened ({err.strerror or type(err).__name__})") from None
    if not allow_outside:
        root = base.resolve()
        if not path.is_relative_to(root):
            raise fail(f"resolves to {path}, outside the map file's folder {root}"
                       f"{outside_hint}")
    if not path.is_file():
        raise fail("not a regular file")
    size = path.stat().st_size
    max_bytes = MAX_BYTES if max_bytes is None else max_bytes
    if size > max_bytes:
        raise fail(f"{size} bytes; the limit for {what} is {max_bytes} bytes")
    if path.suffix.lower() not in suffixes:
        raise fail(f"unknown format '{path.suffix}' (known: {', '.join(suffixes)})")
    return path


def load_geometry(base: Path, rel: str, *, allow_outside: bool = False,
                  where: str = "environment.geometry") -> Geometry:
    """Read geometry file ``rel`` of a map in folder ``base`` (see the module docstring)."""
    path = resolve(base, rel, allow_outside=allow_outside, where=where)
    label = str(Path(base) / rel)
    try:
        suffix = path.suffix.lower()
        if suffix == ".dxf":
            boundary, holes, notes = _read_dxf(path)
        else:
            text = _read_text(path)
            if suffix == ".wkt":
                boundary, holes, notes = _read_wkt(text)
            else:
                boundary, holes, notes = _read_geojson(text)
    except _Fail as f:
        at = f"{f.at}: " if f.at else ""
        raise ConfigError(f"{at}{f.message}", where=f"{where} ({rel})") from None
    for note in notes:
        warnings.warn(f"{label}: {note}", GeometryWarning, stacklevel=2)
    return Geometry(path, boundary, tuple(_named(holes)))


def _read_text(path: Path) -> str:
    with path.open("rb") as fh:
        data = fh.read(MAX_BYTES + 1)
    if len(data) > MAX_BYTES:
        raise _Fail("", f"larger than the limit of {MAX_BYTES} bytes")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _Fail("", "not UTF-8 text") from None


#: Where a hole's name goes in its place (``Ring.where``), filled in by :func:`_named`.
_NAME_SLOT = "\0"


def _label(place: str, name: str | None) -> str:
    """``place`` with ``(name)`` after it, or the slot :func:`_named` fills in."""
    return f"{place} ({name})" if name is not None else place + _NAME_SLOT


def _named(holes: list[Ring]) -> list[Ring]:
    """Unnamed holes become ``hole<i>`` (i: position; skipping names already used); every
    hole's place names it (the slot of :func:`_label`)."""
    taken = {h.name for h in holes if h.name is not None}
    out = []
    for i, h in enumerate(holes):
        name = h.name
        if name is None:
            k = i
            while f"hole{k}" in taken:
                k += 1
            taken.add(f"hole{k}")
            name = f"hole{k}"
        where = h.where.replace(_NAME_SLOT, f" ({name})") if _NAME_SLOT in h.where \
            else h.where
        out.append(Ring(where, h.vertices, name))
    return out


class _Z:
    """Counts the positions whose z (and further coordinates) were dropped."""

    def __init__(self):
        self.dropped = 0

    def note(self) -> list[str]:
        if not self.dropped:
            return []
        return [f"z coordinates dropped from {self.dropped} point(s) (polyplan maps are planar)"]


# ------------------------------------------------------------------------- GeoJSON


def _read_geojson(text: str):
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise _Fail("", f"not valid JSON (line {err.lineno}, column {err.colno}: "
                        f"{err.msg})") from None
    z = _Z()
    if not isinstance(data, dict):
        raise _Fail("", "not a GeoJSON object (expected a FeatureCollection, Feature or Polygon)")
    kind = data.get("type")
    if kind == "FeatureCollection":
        return (*_collection(data, z), z.note())
    if kind == "Feature":
        geom = data.get("geometry")
        if geom is None:
            raise _Fail("geometry", "the feature has no geometry (null)")
        data, at = geom, "geometry"
    else:
        at = ""
    polys = _polygons(data, at, z)
    if len(polys) != 1:
        raise _Fail(at, f"a MultiPolygon of {len(polys)} parts; the room is one polygon")
    rings = polys[0]
    at = f"{at}.coordinates" if at else "coordinates"
    return (Ring(f"{at}[0]", rings[0]),
            [Ring(_label(f"{at}[{i + 1}]", None), r) for i, r in enumerate(rings[1:])],
            z.note())


def _collection(data: dict, z: _Z):
    feats = data.get("features")
    if not isinstance(feats, list) or not feats:
        raise _Fail("features", "a FeatureCollection needs a non-empty 'features' list")
    items = []  # (index, role, name, polygons)
    names: dict[str, int] = {}
    labels: list[str] = []  # features[i], with its name when it has a valid one
    for i, f in enumerate(feats):
        at = f"features[{i}]"
        if not isinstance(f, dict) or f.get("type") != "Feature":
            raise _Fail(at, "not a GeoJSON Feature")
        props = f.get("properties") or {}
        if not isinstance(props, dict):
            raise _Fail(f"{at}.properties", "must be an object or null")
        name = props.get("name")
        if name is not None:
            if not isinstance(name, str) or not _NAME.match(name):
                raise _Fail(f"{at}.properties.name", "a hole name must be letters, digits, "
                                                     "'_', '.' or '-', starting with a letter or digit")
            at = f"{at} ({name})"
            if name in names:
                raise _Fail(f"{at}.properties.name", f"the same name as {labels[names[name]]}; "
                                                     "hole names must be unique")
            names[name] = i
        labels.append(at)
        role = props.get("role")
        if role not in (None, "room", "obstacle"):
            raise _Fail(f"{at}.properties.role", "must be 'room' or 'obstacle'")
        geom = f.get("geometry")
        if geom is None:
            raise _Fail(f"{at}.geometry", "the feature has no geometry (null)")
        items.append((i, role, name, _polygons(geom, f"{at}.geometry", z)))
    rooms = [it for it in items if it[1] == "room"]
    if len(rooms) > 1:
        raise _Fail(f"{labels[rooms[1][0]]}.properties.role",
                    f"a second room ({labels[rooms[0][0]]} is the room); exactly one "
                    "feature may have role 'room'")
    if rooms:
        room = rooms[0]
    else:
        def area(it):
            return sum(_area(p[0]) - sum(_area(h) for h in p[1:]) for p in it[3])
        best = max(area(it) for it in items)
        room = next(it for it in items if area(it) == best)
    if len(room[3]) != 1:
        raise _Fail(f"{labels[room[0]]}.geometry",
                    f"the room is a MultiPolygon of {len(room[3])} parts; it must be one polygon")
    at = labels[room[0]] if room[2] is not None else f"features[{room[0]}] (room)"
    rings = room[3][0]
    boundary = Ring(f"{at}.geometry.coordinates[0]", rings[0])
    holes = [Ring(_label(f"{at}.geometry.coordinates[{k + 1}]", None), r)
             for k, r in enumerate(rings[1:])]
    for i, _role, name, polys in items:
        if i == room[0]:
            continue
        for k, p in enumerate(polys):
            part = name if name is None or len(polys) == 1 else f"{name}-{k + 1}"
            coords = f".geometry.coordinates[{k}]" if len(polys) > 1 else ".geometry.coordinates"
            where = _label(f"features[{i}]", part) + coords
            if len(p) > 1:
                raise _Fail(where.replace(_NAME_SLOT, ""),
                            "an obstacle with interior rings (free space inside an obstacle "
                            "cannot be reached); draw it as a separate map")
            holes.append(Ring(f"{where}[0]", p[0], part))
    return boundary, holes


def _area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _polygons(geom, at: str, z: _Z) -> list[list[np.ndarray]]:
    """The polygons (each: exterior, interiors) of a GeoJSON Polygon or MultiPolygon."""
    if not isinstance(geom, dict):
        raise _Fail(at, "not a GeoJSON geometry object")
    kind = geom.get("type")
    coords = geom.get("coordinates")
    if kind == "Polygon":
        return [_rings(coords, f"{at}.coordinates", z)]
    if kind == "MultiPolygon":
        if not isinstance(coords, list) or not coords:
            raise _Fail(f"{at}.coordinates", "a MultiPolygon needs a non-empty list of polygons")
        return [_rings(c, f"{at}.coordinates[{k}]", z) for k, c in enumerate(coords)]
    what = f"a {kind}" if kind in _GEOJSON_TYPES else "not a GeoJSON geometry type"
    raise _Fail(at, f"{what}; only Polygon and MultiPolygon geometries describe a room or "
                    "an obstacle")


def _rings(coords, at: str, z: _Z) -> list[np.ndarray]:
    if not isinstance(coords, list) or not coords:
        raise _Fail(at, "a Polygon needs a non-empty list of rings")
    return [_ring(r, f"{at}[{j}]", z) for j, r in enumerate(coords)]


def _ring(ring, at: str, z: _Z) -> np.ndarray:
    if not isinstance(ring, list):
        raise _Fail(at, "a ring is a list of positions [x, y]")
    out = []
    for k, p in enumerate(ring):
        if not isinstance(p, list) or len(p) < 2:
            raise _Fail(f"{at}[{k}]", "a position is [x, y] (or [x, y, z])")
        for c in p:
            if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
                raise _Fail(f"{at}[{k}]", "coordinates must be finite numbers")
        if len(p) > 2:
            z.dropped += 1
        out.append((float(p[0]), float(p[1])))
    if len(out) < 3:
        raise _Fail(at, f"a ring needs at least 3 positions, got {len(out)}")
    return np.array(out)


# ----------------------------------------------------------------------------- WKT


def _read_wkt(text: str):
    import shapely
    from shapely import wkt
    from shapely.geometry import MultiPolygon, Polygon

    try:
        geom = wkt.loads(text)
    except Exception:  # noqa: BLE001 - shapely's message repeats the text: say less
        raise _Fail("", "not valid WKT (expected one POLYGON)") from None
    if isinstance(geom, MultiPolygon) and len(geom.geoms) == 1:
        geom = geom.geoms[0]
    if not isinstance(geom, Polygon) or geom.is_empty:
        raise _Fail("", f"must hold one POLYGON, found {geom.geom_type}"
                        + (" (empty)" if geom.is_empty else ""))
    z = _Z()
    if geom.has_z:
        z.dropped = int(shapely.get_num_coordinates(geom))
        geom = shapely.force_2d(geom)
    return (Ring("exterior", np.array(geom.exterior.coords)),
            [Ring(_label(f"interior {i}", None), np.array(r.coords))
             for i, r in enumerate(geom.interiors)],
            z.note())


# ----------------------------------------------------------------------------- DXF


def _read_dxf(path: Path):
    try:
        import ezdxf
    except ImportError:
        raise _Fail("", "reading DXF needs the ezdxf package (pip install 'polyplan[dxf]')") from None
    try:
        doc = ezdxf.readfile(str(path))
    except Exception:  # noqa: BLE001 - do not repeat the file's content
        raise _Fail("", "not a readable DXF file") from None
    z = _Z()
    rings, skipped = [], 0
    for n, e in enumerate(doc.modelspace()):
        kind = e.dxftype()
        at = f"entity {n} ({kind})"
        if kind == "LWPOLYLINE":
            pts = [tuple(p) for p in e.get_points("xyb")]
            if any(abs(p[2]) > 0 for p in pts):
                raise _Fail(at, "has arc segments (bulges); flatten arcs to straight segments")
            xy = [(p[0], p[1]) for p in pts]
            closed = bool(e.closed)
        elif kind == "POLYLINE" and not (e.is_polygon_mesh or e.is_poly_face_mesh):
            verts = [v.dxf.location for v in e.vertices]
            if any(abs(v.dxf.get("bulge", 0.0)) > 0 for v in e.vertices):
                raise _Fail(at, "has arc segments (bulges); flatten arcs to straight segments")
            if any(abs(p[2]) > 0 for p in verts):
                z.dropped += len(verts)
            xy = [(p[0], p[1]) for p in verts]
            closed = bool(e.is_closed)
        else:
            skipped += 1
            continue
        if not closed and not (len(xy) > 3 and np.allclose(xy[0], xy[-1])):
            skipped += 1
            continue
        if len(xy) < 3:
            raise _Fail(at, f"a closed polyline of {len(xy)} points")
        layer = e.dxf.get("layer", "0")
        name = layer if layer != "0" and _NAME.match(layer) else None
        rings.append((at, np.array(xy, dtype=float), name))
    if not rings:
        raise _Fail("", "no closed polyline in the model space (the room must be one)")
    areas = [_area(r[1]) for r in rings]
    k = int(np.argmax(areas))
    boundary = Ring(f"{rings[k][0]} (room)", rings[k][1])
    holes = [Ring(_label(at, None), r, name) for j, (at, r, name) in enumerate(rings) if j != k]
    names = [h.name for h in holes if h.name is not None]
    if len(set(names)) != len(names):  # several obstacles on one layer: number them
        count: dict[str, int] = {}
        renamed = []
        for h in holes:
            if h.name is not None and names.count(h.name) > 1:
                count[h.name] = count.get(h.name, 0) + 1
                h = Ring(h.where, h.vertices, f"{h.name}-{count[h.name]}")  # named in _named
            renamed.append(h)
        holes = renamed
    notes = z.note()
    if skipped:
        notes.append(f"{skipped} entit(ies) ignored (only closed polylines are read)")
    return boundary, holes, notes
