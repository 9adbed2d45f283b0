"""Local metric frame <-> GPS: an equirectangular projection about the world's origin.

Exact inverse of each other, and within centimetres of the WGS-84 geodesic over the few kilometres a
mission spans: x = R_E * dlon * cos(lat0), y = R_E * dlat, with R_E the mean Earth radius.
"""

from __future__ import annotations

import functools
import math

from geomav.worldgen.portable import unit

EARTH_RADIUS_M = 6_371_008.8


@functools.cache
def _cos_lat(lat0: float) -> float:
    return unit(math.radians(lat0))[0]


def to_geo(origin: tuple[float, float], xy: tuple[float, float]) -> tuple[float, float]:
    lat0, lon0 = origin
    lat = lat0 + math.degrees(xy[1] / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(xy[0] / (EARTH_RADIUS_M * _cos_lat(lat0)))
    return lat, lon


def to_local(origin: tuple[float, float], latlon: tuple[float, float]) -> tuple[float, float]:
    lat0, lon0 = origin
    x = math.radians(latlon[1] - lon0) * EARTH_RADIUS_M * _cos_lat(lat0)
    y = math.radians(latlon[0] - lat0) * EARTH_RADIUS_M
    return x, y
