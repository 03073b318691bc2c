"""Latitude/longitude <-> local east/north metres about a datum (WGS-84 local tangent plane)."""

from __future__ import annotations

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray


def to_local(lat: ArrayLike, lon: ArrayLike, datum: tuple[float, float]) -> NDArray[np.float64]:
    """East/north metres of (lat, lon) about ``datum`` = (lat0, lon0); shape (..., 2)."""
    lat_a = np.asarray(lat, dtype=np.float64)
    lon_a = np.asarray(lon, dtype=np.float64)
    east, north, _up = pymap3d.geodetic2enu(lat_a, lon_a, 0.0, datum[0], datum[1], 0.0)
    return np.stack([np.asarray(east, dtype=np.float64), np.asarray(north, dtype=np.float64)], -1)


def to_geodetic(
    east: ArrayLike, north: ArrayLike, datum: tuple[float, float]
) -> NDArray[np.float64]:
    """Latitude/longitude (degrees) of local east/north metres about ``datum``; shape (..., 2)."""
    e = np.asarray(east, dtype=np.float64)
    n = np.asarray(north, dtype=np.float64)
    lat, lon, _h = pymap3d.enu2geodetic(e, n, 0.0, datum[0], datum[1], 0.0)
    return np.stack([np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)], -1)
