"""Random non-overlapping placement of balls in a vertical cylinder (paper 3.2.2).

The paper generates each layer's balls at random in a zone of the mould with a
bounded number of tries per ball (PFC ``ball generate ... tries``). This module
does the same, in pure Python/numpy, largest balls first.

Units: metres throughout. The cylinder is centred on the z axis.

Speed: a uniform hash grid. Each placed ball is registered in every cell its
bounding box touches, so a candidate only has to look at the cells its own
bounding box touches (at most 8 when it is no larger than a cell). The cell
edge is the median ball diameter: for a single size class that is close to the
classic "cell = largest diameter" choice, and for a wide gradation (4.75 to
26.5 mm) it keeps the cells from filling with hundreds of small balls.
"""

from __future__ import annotations

import math

import numpy as np

from taichi_cbr.engine.portable_math import round_scalar_to_grid

__all__ = ["PlacementError", "place_random_nonoverlapping"]


class PlacementError(ValueError):
    """A ball could not be placed without overlap within its tries.

    Attributes:
        label: the caller's label (e.g. ``"layer 2"``), may be empty.
        placed: balls placed before the failure.
        total: balls asked for.
        radius_m: radius of the ball that failed (m).
        class_index: its size-class index, or ``None`` when not given.
    """

    def __init__(self, message: str, *, label: str = "", placed: int = 0, total: int = 0,
                 radius_m: float = float("nan"), class_index: int | None = None):
        super().__init__(message)
        self.label = label
        self.placed = placed
        self.total = total
        self.radius_m = radius_m
        self.class_index = class_index


_RANDOM_BLOCK = 4096  # candidates drawn from the rng at a time


def place_random_nonoverlapping(
    radii_m,
    *,
    cylinder_radius_m: float,
    z_min_m: float,
    z_max_m: float,
    rng: np.random.Generator,
    existing_positions_m=None,
    existing_radii_m=None,
    max_tries_per_ball: int = 2000,
    wall_gap_m: float = 0.0,
    label: str = "",
    class_indices=None,
) -> np.ndarray:
    """Place balls at random, without overlap, inside a vertical cylinder.

    Balls are placed largest first (stable order for equal radii); each gets up
    to ``max_tries_per_ball`` uniformly random candidate centres in its feasible
    region: ``sqrt(x^2 + y^2) + r + wall_gap <= cylinder_radius`` and
    ``z_min + r + wall_gap <= z <= z_max - r - wall_gap``. A candidate is kept
    when it overlaps neither a ball placed before nor an ``existing`` ball
    (touching, distance == r_i + r_j, is allowed).

    Args:
        radii_m: (n,) ball radii (m), > 0.
        cylinder_radius_m: inner radius of the mould R (m).
        z_min_m, z_max_m: the generation zone (m), z_min < z_max.
        rng: numpy Generator; the result is a deterministic function of its state.
        existing_positions_m: (m, 3) centres of balls already in the mould (m).
        existing_radii_m: (m,) their radii (m).
        max_tries_per_ball: candidate centres tried per ball before giving up.
        wall_gap_m: clearance (m) kept from the side wall, z_min and z_max.
        label: named in errors, e.g. ``"layer 2"``.
        class_indices: optional (n,) size-class index per ball, named in errors.

    Returns:
        (n, 3) ball centres (m), in the order of ``radii_m``.

    Raises:
        PlacementError: a ball found no free spot in its tries (the zone is too
            full), or a ball cannot fit the zone at all.
        ValueError: bad arguments.
    """
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    n = radii.size
    if n and (not np.all(np.isfinite(radii)) or np.any(radii <= 0.0)):
        raise ValueError("radii_m must be finite and > 0")
    R = float(cylinder_radius_m)
    z_lo, z_hi = float(z_min_m), float(z_max_m)
    gap = float(wall_gap_m)
    if not (math.isfinite(R) and R > 0.0):
        raise ValueError(f"cylinder_radius_m must be > 0, got {cylinder_radius_m!r}")
    if not (math.isfinite(z_lo) and math.isfinite(z_hi) and z_hi > z_lo):
        raise ValueError(f"z_max_m must be greater than z_min_m, got z_min_m={z_lo:g}, z_max_m={z_hi:g}")
    if not (math.isfinite(gap) and gap >= 0.0):
        raise ValueError(f"wall_gap_m must be >= 0, got {wall_gap_m!r}")
    if isinstance(max_tries_per_ball, bool) or int(max_tries_per_ball) != max_tries_per_ball or max_tries_per_ball < 1:
        raise ValueError(f"max_tries_per_ball must be an integer >= 1, got {max_tries_per_ball!r}")
    max_tries = int(max_tries_per_ball)
    if class_indices is not None:
        class_indices = np.asarray(class_indices).reshape(-1)
        if class_indices.size != n:
            raise ValueError(f"class_indices must have one entry per ball: {class_indices.size} for {n} radii")

    if (existing_positions_m is None) != (existing_radii_m is None):
        raise ValueError("give both existing_positions_m and existing_radii_m, or neither")
    if existing_positions_m is not None:
        ex_pos = np.asarray(existing_positions_m, dtype=float).reshape(-1, 3)
        ex_rad = np.asarray(existing_radii_m, dtype=float).reshape(-1)
        if ex_pos.shape[0] != ex_rad.size:
            raise ValueError(
                f"existing_positions_m has {ex_pos.shape[0]} rows but existing_radii_m has {ex_rad.size} radii"
            )
        if not (np.all(np.isfinite(ex_pos)) and np.all(np.isfinite(ex_rad)) and np.all(ex_rad > 0)):
            raise ValueError("existing balls must have finite positions and radii > 0")
    else:
        ex_pos = np.zeros((0, 3))
        ex_rad = np.zeros(0)

    out = np.zeros((n, 3))
    if n == 0:
        return out

    prefix = f"{label}: " if label else ""

    def where(i: int) -> str:
        txt = f"radius {radii[i] * 1e3:.3f} mm"
        if class_indices is not None:
            txt += f", size class {int(class_indices[i])}"
        return txt

    # --- hash grid: cell edge = median diameter; a ball sits in every cell its box touches
    h = 2.0 * float(np.median(radii))
    inv_h = 1.0 / h
    grid: dict[tuple[int, int, int], list[int]] = {}
    px: list[float] = []
    py: list[float] = []
    pz: list[float] = []
    pr: list[float] = []
    floor = math.floor

    def register(x: float, y: float, z: float, r: float) -> None:
        k = len(px)
        px.append(x)
        py.append(y)
        pz.append(z)
        pr.append(r)
        i0, i1 = floor((x - r) * inv_h), floor((x + r) * inv_h)
        j0, j1 = floor((y - r) * inv_h), floor((y + r) * inv_h)
        k0, k1 = floor((z - r) * inv_h), floor((z + r) * inv_h)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for kk in range(k0, k1 + 1):
                    cell = grid.get((i, j, kk))
                    if cell is None:
                        grid[(i, j, kk)] = [k]
                    else:
                        cell.append(k)

    for (x, y, z), r in zip(ex_pos.tolist(), ex_rad.tolist()):
        register(x, y, z, r)

    # --- random candidates, drawn in blocks (deterministic given the rng)
    block: list[list[float]] = []
    cursor = _RANDOM_BLOCK

    order = np.argsort(-radii, kind="stable")
    for placed, idx in enumerate(order.tolist()):
        r = float(radii[idx])
        rho_max = R - r - gap
        zb, zt = z_lo + r + gap, z_hi - r - gap
        if rho_max < 0.0 or zt < zb:
            raise PlacementError(
                f"{prefix}ball {placed + 1} of {n} ({where(idx)}) does not fit the generation "
                f"zone at all (cylinder radius {R * 1e3:g} mm, zone {z_lo * 1e3:g}-{z_hi * 1e3:g} mm, "
                f"wall gap {gap * 1e3:g} mm); placed {placed} of {n}. "
                f"Use a taller generation zone or a wider mould.",
                label=label, placed=placed, total=n, radius_m=r,
                class_index=None if class_indices is None else int(class_indices[idx]),
            )
        dz = zt - zb
        ok = False
        for _ in range(max_tries):
            if cursor == _RANDOM_BLOCK:
                block = rng.random((_RANDOM_BLOCK, 3)).tolist()
                cursor = 0
            u, v, w = block[cursor]
            cursor += 1
            rho = rho_max * math.sqrt(u)
            theta = 2.0 * math.pi * v
            x = rho * round_scalar_to_grid(math.cos(theta))  # the same bits on every CPU
            y = rho * round_scalar_to_grid(math.sin(theta))
            z = zb + dz * w
            i0, i1 = floor((x - r) * inv_h), floor((x + r) * inv_h)
            j0, j1 = floor((y - r) * inv_h), floor((y + r) * inv_h)
            k0, k1 = floor((z - r) * inv_h), floor((z + r) * inv_h)
            free = True
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    for kk in range(k0, k1 + 1):
                        cell = grid.get((i, j, kk))
                        if cell is None:
                            continue
                        for q in cell:
                            ddx = px[q] - x
                            ddy = py[q] - y
                            ddz = pz[q] - z
                            s = pr[q] + r
                            if ddx * ddx + ddy * ddy + ddz * ddz < s * s:
                                free = False
                                break
                        if not free:
                            break
                    if not free:
                        break
                if not free:
                    break
            if free:
                ok = True
                break
        if not ok:
            raise PlacementError(
                f"{prefix}could not place ball {placed + 1} of {n} ({where(idx)}) without overlap "
                f"in {max_tries} tries; placed {placed} of {n}. The generation zone is too full: "
                f"use a taller generation zone or a higher porosity (fewer balls).",
                label=label, placed=placed, total=n, radius_m=r,
                class_index=None if class_indices is None else int(class_indices[idx]),
            )
        out[idx] = (x, y, z)
        register(x, y, z, r)
    return out
