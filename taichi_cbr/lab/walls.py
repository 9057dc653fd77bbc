"""Builders of triangle-facet walls (numpy arrays of shape (F, 3, 3), metres).

Triangles are returned with consistent winding; the engine's ball-facet contact is
two-sided (closest point), so the winding only matters for rendering.
"""

from __future__ import annotations

import math

import numpy as np

from taichi_cbr.engine.portable_math import round_to_grid, unit_circle


def _check(resolution: int, name: str = "resolution", minimum: int = 3) -> int:
    if int(resolution) != resolution or resolution < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {resolution!r}")
    return int(resolution)


def _ring(radius: float, z: float, n: int, centre=(0.0, 0.0), phase: float = 0.0) -> np.ndarray:
    cos, sin = unit_circle(n, phase)  # the same bits on every CPU
    return np.stack([centre[0] + radius * cos, centre[1] + radius * sin, np.full(n, z)], axis=1)


def polygon_inradius_factor(resolution: int) -> float:
    """Ratio of the inscribed radius of a regular ``resolution``-gon to its corner radius."""
    return float(round_to_grid(math.cos(math.pi / resolution)))  # the same bits on every CPU


def cylinder_side(radius_m: float, z_min_m: float, z_max_m: float, resolution: int = 48,
                  centre_xy_m=(0.0, 0.0), inscribed: bool = True) -> np.ndarray:
    """Side wall of a vertical cylinder from 2 x ``resolution`` triangles.

    With ``inscribed=True`` the flat facets touch the circle of ``radius_m`` from outside (the
    polygon's inscribed radius is ``radius_m``), so the free inner diameter is the nominal one
    (150 mm for the CBR mould) everywhere.
    """
    n = _check(resolution)
    if not (radius_m > 0 and z_max_m > z_min_m):
        raise ValueError(f"cylinder_side needs radius_m > 0 and z_max_m > z_min_m, got {radius_m}, {z_min_m}, {z_max_m}")
    rc = radius_m / polygon_inradius_factor(n) if inscribed else radius_m
    lo = _ring(rc, z_min_m, n, centre_xy_m)
    hi = _ring(rc, z_max_m, n, centre_xy_m)
    tris = []
    for i in range(n):
        j = (i + 1) % n
        tris.append([lo[i], lo[j], hi[j]])
        tris.append([lo[i], hi[j], hi[i]])
    return np.asarray(tris)


def disc(radius_m: float, z_m: float, resolution: int = 36, centre_xy_m=(0.0, 0.0)) -> np.ndarray:
    """Horizontal disc (fan of ``resolution`` triangles) whose corner radius is ``radius_m``."""
    n = _check(resolution)
    if not radius_m > 0:
        raise ValueError(f"disc radius_m must be > 0, got {radius_m}")
    ring = _ring(radius_m, z_m, n, centre_xy_m)
    c = np.array([centre_xy_m[0], centre_xy_m[1], z_m])
    return np.asarray([[c, ring[i], ring[(i + 1) % n]] for i in range(n)])


def annulus(outer_radius_m: float, inner_radius_m: float, z_m: float, segments: int = 36,
            centre_xy_m=(0.0, 0.0)) -> np.ndarray:
    """Horizontal ring with a hole (2 x ``segments`` triangles), e.g. the CBR surcharge plate."""
    n = _check(segments, "segments")
    if not (outer_radius_m > inner_radius_m > 0):
        raise ValueError(f"annulus needs outer_radius_m > inner_radius_m > 0, got {outer_radius_m}, {inner_radius_m}")
    out = _ring(outer_radius_m, z_m, n, centre_xy_m)
    inn = _ring(inner_radius_m, z_m, n, centre_xy_m)
    tris = []
    for i in range(n):
        j = (i + 1) % n
        tris.append([inn[i], out[i], out[j]])
        tris.append([inn[i], out[j], inn[j]])
    return np.asarray(tris)


def closed_cylinder(radius_m: float, z_bottom_m: float, height_m: float, resolution: int = 36,
                    centre_xy_m=(0.0, 0.0)) -> np.ndarray:
    """Closed cylinder (side + bottom disc + top disc), e.g. the 50 mm CBR indenter."""
    n = _check(resolution)
    if not height_m > 0:
        raise ValueError(f"closed_cylinder height_m must be > 0, got {height_m}")
    side = cylinder_side(radius_m, z_bottom_m, z_bottom_m + height_m, n, centre_xy_m, inscribed=False)
    return np.concatenate([side, disc(radius_m, z_bottom_m, n, centre_xy_m),
                           disc(radius_m, z_bottom_m + height_m, n, centre_xy_m)])


def flat_base(half_size_m: float, z_m: float = 0.0, centre_xy_m=(0.0, 0.0)) -> np.ndarray:
    """Square horizontal floor of two triangles, side 2 x ``half_size_m``."""
    if not half_size_m > 0:
        raise ValueError(f"flat_base half_size_m must be > 0, got {half_size_m}")
    x0, y0 = centre_xy_m
    h = half_size_m
    a, b, c, d = ([x0 - h, y0 - h, z_m], [x0 + h, y0 - h, z_m], [x0 + h, y0 + h, z_m], [x0 - h, y0 + h, z_m])
    return np.asarray([[a, b, c], [a, c, d]], dtype=np.float64)


def rectangle(corner_m, edge_a_m, edge_b_m) -> np.ndarray:
    """Planar rectangle of two triangles from a corner and two edge vectors [m] (inclines, tests)."""
    p = np.asarray(corner_m, dtype=np.float64)
    a = np.asarray(edge_a_m, dtype=np.float64)
    b = np.asarray(edge_b_m, dtype=np.float64)
    return np.asarray([[p, p + a, p + a + b], [p, p + a + b, p + b]])
