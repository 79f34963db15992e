"""Local NED <-> geodetic, about an origin, for GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION.

Equirectangular (flat-earth) projection on the WGS-84 mean radius: exact enough within a few km of
the origin, which is where simulated swarms fly (error below 1e-3 relative over 10 km).
"""
from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_008.8


def ned_to_geodetic(north: float, east: float, down: float, lat0_deg: float, lon0_deg: float,
                    alt0_m: float) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a point ``(north, east, down)`` metres from the origin."""
    lat = lat0_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - down


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float,
                    alt0_m: float) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_geodetic`."""
    north = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north, east, alt0_m - alt_m
