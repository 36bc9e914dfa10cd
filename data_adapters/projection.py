"""Map projections for Lanelet2 / Autoware maps (docs/adapters.md, "Lanelet2 / Autoware maps"):
WGS84 latitude/longitude (degrees) → a local Cartesian frame in metres (x east, y north).

- UTM: transverse Mercator by Krüger's series to sixth order in n (Karney 2011, accurate to
  well under a millimetre within the zone), scale 0.9996, false easting 500 km, false northing
  0 (north) or 10,000 km (south). Zones are 6° wide from 180° W (the Norway/Svalbard exceptions
  are not applied: a map names its zone through its origin or MGRS grid).
- ``map_origin`` (Lanelet2's ``UtmProjector``, Autoware's ``LocalCartesianUTM``): UTM in the
  origin's zone minus the origin's UTM coordinates.
- ``MGRS`` (Autoware's default): UTM in the grid's zone minus the south-west corner of the
  grid's 100 km square, so x, y are the MGRS easting and northing within the square.
- ``TransverseMercator`` (Autoware): transverse Mercator about the origin's meridian with the
  file's ``scale_factor`` (0.9996 when absent), minus the origin's coordinates.
- ``LocalCartesian``: east/north of the tangent plane at the origin (through ECEF).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_adapters.errors import InputError

A_WGS84 = 6378137.0
F_WGS84 = 1.0 / 298.257223563
K0_UTM = 0.9996
SCALE_RANGE = (0.5, 2.0)  # a TransverseMercator scale_factor outside it is not a map scale
_N = F_WGS84 / (2.0 - F_WGS84)
_E = 2.0 * np.sqrt(_N) / (1.0 + _N)  # first eccentricity
_RECT = A_WGS84 / (1.0 + _N) * (1.0 + _N**2 / 4.0 + _N**4 / 64.0 + _N**6 / 256.0)
_ALPHA = np.array([
    _N / 2 - 2 * _N**2 / 3 + 5 * _N**3 / 16 + 41 * _N**4 / 180 - 127 * _N**5 / 288
    + 7891 * _N**6 / 37800,
    13 * _N**2 / 48 - 3 * _N**3 / 5 + 557 * _N**4 / 1440 + 281 * _N**5 / 630
    - 1983433 * _N**6 / 1935360,
    61 * _N**3 / 240 - 103 * _N**4 / 140 + 15061 * _N**5 / 26880 + 167603 * _N**6 / 181440,
    49561 * _N**4 / 161280 - 179 * _N**5 / 168 + 6601661 * _N**6 / 7257600,
    34729 * _N**5 / 80640 - 3418889 * _N**6 / 1995840,
    212378941 * _N**6 / 319334400])
_BETA = np.array([
    _N / 2 - 2 * _N**2 / 3 + 37 * _N**3 / 96 - _N**4 / 360 - 81 * _N**5 / 512
    + 96199 * _N**6 / 604800,
    _N**2 / 48 + _N**3 / 15 - 437 * _N**4 / 1440 + 46 * _N**5 / 105 - 1118711 * _N**6 / 3870720,
    17 * _N**3 / 480 - 37 * _N**4 / 840 - 209 * _N**5 / 4480 + 5569 * _N**6 / 90720,
    4397 * _N**4 / 161280 - 11 * _N**5 / 504 - 830251 * _N**6 / 7257600,
    4583 * _N**5 / 161280 - 108847 * _N**6 / 3991680,
    20648693 * _N**6 / 638668800])
_J = np.arange(1, 7)[:, None]
_COLS = "ABCDEFGHJKLMNPQRSTUVWXYZ"  # MGRS column letters (no I, O), 8 per zone set
_ROWS = "ABCDEFGHJKLMNPQRSTUV"  # MGRS row letters, cycling every 2,000 km
_BANDS = "CDEFGHJKLMNPQRSTUVWX"  # latitude bands of 8° from 80° S (X: 72°–84° N)


def utm_zone(lon_deg: float) -> int:
    """The UTM zone (1..60) of a longitude (degrees)."""
    return int(np.floor((lon_deg + 180.0) / 6.0)) % 60 + 1


def tm_forward(lat_deg, lon_deg, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Transverse Mercator (scale 1, no false origin) about ``lon0_deg``: (x east, y north)
    in metres."""
    phi = np.radians(np.asarray(lat_deg, np.float64))
    lam = np.radians(np.asarray(lon_deg, np.float64) - lon0_deg)
    s = np.sin(phi)
    t = np.sinh(np.arctanh(s) - _E * np.arctanh(_E * s))
    xi1 = np.arctan2(t, np.cos(lam))
    eta1 = np.arctanh(np.sin(lam) / np.sqrt(1.0 + t * t))
    a = _ALPHA[:, None]
    xi = xi1 + np.sum(a * np.sin(2 * _J * xi1.ravel()) * np.cosh(2 * _J * eta1.ravel()), axis=0
                      ).reshape(xi1.shape)
    eta = eta1 + np.sum(a * np.cos(2 * _J * xi1.ravel()) * np.sinh(2 * _J * eta1.ravel()),
                        axis=0).reshape(eta1.shape)
    return _RECT * eta, _RECT * xi


def tm_inverse(x, y, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`tm_forward`: (latitude, longitude) in degrees."""
    xi = np.asarray(y, np.float64) / _RECT
    eta = np.asarray(x, np.float64) / _RECT
    b = _BETA[:, None]
    xi1 = xi - np.sum(b * np.sin(2 * _J * xi.ravel()) * np.cosh(2 * _J * eta.ravel()), axis=0
                      ).reshape(xi.shape)
    eta1 = eta - np.sum(b * np.cos(2 * _J * xi.ravel()) * np.sinh(2 * _J * eta.ravel()),
                        axis=0).reshape(eta.shape)
    tau1 = np.sin(xi1) / np.hypot(np.sinh(eta1), np.cos(xi1))  # tan of the conformal latitude
    lam = np.arctan2(np.sinh(eta1), np.cos(xi1))
    tau = tau1.copy()
    for _ in range(6):  # Newton on tan(phi) (Karney 2011, eq. 19-21)
        sig = np.sinh(_E * np.arctanh(_E * tau / np.sqrt(1 + tau * tau)))
        tau_c = tau * np.sqrt(1 + sig * sig) - sig * np.sqrt(1 + tau * tau)
        d = ((tau1 - tau_c) / np.sqrt(1 + tau_c * tau_c)
             * (1 + (1 - _E**2) * tau * tau) / ((1 - _E**2) * np.sqrt(1 + tau * tau)))
        tau = tau + d
    return np.degrees(np.arctan(tau)), lon0_deg + np.degrees(lam)


def utm(lat_deg, lon_deg, zone: int, south: bool) -> tuple[np.ndarray, np.ndarray]:
    """UTM (easting, northing) in metres in ``zone`` (north or south hemisphere)."""
    x, y = tm_forward(lat_deg, lon_deg, 6.0 * zone - 183.0)
    return 500_000.0 + K0_UTM * x, (10_000_000.0 if south else 0.0) + K0_UTM * y


@dataclass(frozen=True)
class Projector:
    """lat/lon (degrees) → local (x, y) metres; ``name`` says which, for messages."""

    name: str
    project: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def origin_projector(lat0: float, lon0: float) -> Projector:
    """UTM in the origin's zone, relative to the origin (Lanelet2 ``UtmProjector``)."""
    _check_latlon(lat0, lon0, "map_origin")
    zone, south = utm_zone(lon0), lat0 < 0
    e0, n0 = utm(lat0, lon0, zone, south)

    def project(lat, lon):
        e, n = utm(lat, lon, zone, south)
        return e - e0, n - n0

    return Projector(f"UTM zone {zone}{'S' if south else 'N'} relative to the origin "
                     f"({lat0}, {lon0})", project)


def tm_origin_projector(lat0: float, lon0: float, scale: float) -> Projector:
    """Transverse Mercator about the origin's meridian, scale ``scale``, relative to the
    origin (Autoware ``TransverseMercator``)."""
    _check_latlon(lat0, lon0, "map_origin")
    _, y0 = tm_forward(lat0, lon0, lon0)

    def project(lat, lon):
        x, y = tm_forward(lat, lon, lon0)
        return scale * x, scale * (y - y0)

    return Projector(f"transverse Mercator about ({lat0}, {lon0}), scale {scale}", project)


def mgrs_square(grid: str) -> tuple[int, bool, float, float]:
    """(zone, south, easting, northing of the south-west corner) of an MGRS 100 km square
    such as ``54SUE`` (zone, latitude band, column and row letters)."""
    g = grid.strip().upper()
    ok = len(g) in (4, 5) and g[:-3].isdigit() and 1 <= int(g[:-3]) <= 60 \
        and g[-3] in _BANDS and g[-2] in _COLS and g[-1] in _ROWS
    if not ok:
        raise InputError(f"not an MGRS 100 km grid square: {grid!r} (e.g. 54SUE)",
                         field="mgrs_grid")
    zone, band = int(g[:-3]), _BANDS.index(g[-3])
    col = _COLS.index(g[-2]) - 8 * ((zone - 1) % 3) + 1  # 100 km columns from the zone edge
    if not 1 <= col <= 8:
        raise InputError(f"column letter {g[-2]!r} is not used in zone {zone}",
                         field="mgrs_grid")
    row = (_ROWS.index(g[-1]) - (5 if zone % 2 == 0 else 0)) % 20
    south = band < _BANDS.index("N")
    lat_lo = -80.0 + 8.0 * band
    _, n_lo = utm(lat_lo, 6.0 * zone - 183.0, zone, south)  # the band's edge on the meridian
    n_sq = row * 100_000.0
    while n_sq + 100_000.0 < n_lo - 100_000.0:  # the 2,000 km cycle that meets the band
        n_sq += 2_000_000.0
    return zone, south, col * 100_000.0, n_sq


def mgrs_projector(grid: str) -> Projector:
    zone, south, e0, n0 = mgrs_square(grid)

    def project(lat, lon):
        e, n = utm(lat, lon, zone, south)
        return e - e0, n - n0

    return Projector(f"MGRS grid {grid}", project)


def local_cartesian_projector(lat0: float, lon0: float) -> Projector:
    """East/north on the plane tangent to the WGS84 ellipsoid at the origin (height 0)."""
    _check_latlon(lat0, lon0, "map_origin")
    p0 = _ecef(np.array(lat0), np.array(lon0))
    phi, lam = np.radians(lat0), np.radians(lon0)
    east = np.array([-np.sin(lam), np.cos(lam), 0.0])
    north = np.array([-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)])

    def project(lat, lon):
        d = _ecef(np.asarray(lat, np.float64), np.asarray(lon, np.float64)) - p0[..., None]
        return np.tensordot(east, d, 1), np.tensordot(north, d, 1)

    return Projector(f"local Cartesian (tangent plane) at ({lat0}, {lon0})", project)


def _ecef(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    e2 = F_WGS84 * (2 - F_WGS84)
    phi, lam = np.radians(lat), np.radians(lon)
    nu = A_WGS84 / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    return np.stack([nu * np.cos(phi) * np.cos(lam), nu * np.cos(phi) * np.sin(lam),
                     nu * (1 - e2) * np.sin(phi)])


def _check_latlon(lat: float, lon: float, field: str) -> None:
    if not (np.isfinite(lat) and np.isfinite(lon) and -84.0 <= lat <= 84.0
            and -180.0 <= lon <= 180.0):
        raise InputError(f"latitude {lat} / longitude {lon} out of range (UTM covers "
                         f"84° S to 84° N)", field=field)


def parse_origin(value) -> tuple[float, float]:
    """``"LAT,LON"`` (degrees) or a [lat, lon] list → (lat, lon)."""
    parts = value if isinstance(value, list | tuple) else str(value).split(",")
    try:
        if any(isinstance(p, bool) for p in parts):
            raise TypeError("a boolean is not a degree")
        lat, lon = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise InputError(f"map_origin must be LAT,LON in degrees, got {value!r}",
                         field="map_origin") from None
    return lat, lon


def projector_from_yaml(path: str | Path) -> Projector:
    """Autoware's ``map_projector_info.yaml``: ``projector_type`` MGRS (with ``mgrs_grid``),
    LocalCartesianUTM, TransverseMercator (``scale_factor``, default 0.9996) or LocalCartesian
    (with ``map_origin: {latitude, longitude}``). ``Local`` (the map's local_x/local_y only)
    needs no projector and is refused here."""
    where = str(path)
    try:
        doc = _flat_yaml(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read the projector file ({exc})", file=where) from None
    kind = doc.get("projector_type")
    try:
        if kind == "MGRS":
            if "mgrs_grid" not in doc:
                raise InputError("projector_type MGRS needs mgrs_grid", field="mgrs_grid")
            return mgrs_projector(doc["mgrs_grid"])
        if kind in ("LocalCartesianUTM", "LocalCartesian", "TransverseMercator"):
            try:
                lat, lon = float(doc["map_origin.latitude"]), float(doc["map_origin.longitude"])
                scale = float(doc.get("scale_factor", K0_UTM))
            except (KeyError, ValueError):
                raise InputError("map_origin.latitude and map_origin.longitude (and "
                                 "scale_factor) must be numbers", field="map_origin") from None
            if kind == "TransverseMercator":
                if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]:
                    raise InputError(f"scale_factor must be a number from {SCALE_RANGE[0]:g} "
                                     f"to {SCALE_RANGE[1]:g} (a map scale is near 1; UTM's is "
                                     f"0.9996), got {scale:g}", field="scale_factor")
                return tm_origin_projector(lat, lon, scale)
            return (origin_projector if kind == "LocalCartesianUTM"
                    else local_cartesian_projector)(lat, lon)
    except InputError as exc:
        raise InputError(exc.detail, file=where, field=exc.field) from None
    raise InputError(f"projector_type {kind!r} is not read (MGRS, LocalCartesianUTM, "
                     f"TransverseMercator or LocalCartesian; a Local map needs no projector)",
                     file=where,
                     field="projector_type")


def _flat_yaml(text: str) -> dict[str, str]:
    """``key: value`` lines of a small YAML mapping, one level of nesting as ``outer.inner``
    (all this file format uses); comments and quotes stripped."""
    out: dict[str, str] = {}
    parent = None
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].rstrip()
        if not line.strip() or line.strip() == "---":
            continue
        key, _, val = line.strip().partition(":")
        val = val.strip().strip("'\"")
        if line[0] in " \t" and parent is not None:
            out[f"{parent}.{key}"] = val
        elif val:
            out[key], parent = val, None
        else:
            parent = key
    return out
