"""Pure reductions over snapshot arrays (numpy in, numbers out)."""

from __future__ import annotations

import math

import numpy as np


def kinetic_energy(mass_kg, velocity_m_s, inertia_kg_m2=None, angular_velocity_rad_s=None) -> float:
    """E = sum 1/2 m v^2 + 1/2 I w^2 [J]."""
    e = 0.5 * float(np.sum(np.asarray(mass_kg) * np.sum(np.asarray(velocity_m_s) ** 2, axis=1)))
    if inertia_kg_m2 is not None and angular_velocity_rad_s is not None:
        e += 0.5 * float(np.sum(np.asarray(inertia_kg_m2) * np.sum(np.asarray(angular_velocity_rad_s) ** 2, axis=1)))
    return e


def unbalanced_force_ratio(contact_force_N, mass_kg, gravity_m_s2, contact_force_sum_N, contacts) -> float:
    """PFC's ratio: mean |F_contact + m g| over balls / mean contact-force magnitude [-].

    ``contact_force_sum_N[i]`` is the sum of the magnitudes of ball i's contact forces and
    ``contacts[i]`` their number. Returns inf when there is no contact.
    """
    f = np.asarray(contact_force_N) + np.asarray(mass_kg)[:, None] * np.asarray(gravity_m_s2)[None, :]
    mean_unbalanced = float(np.mean(np.linalg.norm(f, axis=1))) if len(f) else 0.0
    total_contacts = float(np.sum(contacts))
    if total_contacts == 0:
        return math.inf
    mean_contact = float(np.sum(contact_force_sum_N)) / total_contacts
    return mean_unbalanced / mean_contact if mean_contact > 0 else math.inf


def sphere_slab_volume(radius_m, centre_z_m, z_min_m: float, z_max_m: float) -> np.ndarray:
    """Volume of each sphere between two horizontal planes [m^3] (exact, spherical caps)."""
    r = np.asarray(radius_m, dtype=np.float64)
    zc = np.asarray(centre_z_m, dtype=np.float64)
    a = np.clip(z_min_m - zc, -r, r)
    b = np.clip(z_max_m - zc, -r, r)
    # integral of pi (r^2 - t^2) dt from a to b
    return math.pi * (r * r * (b - a) - (b**3 - a**3) / 3.0)


def porosity_in_cylinder(position_m, radius_m, cylinder_radius_m: float, z_min_m: float, z_max_m: float,
                         centre_xy_m=(0.0, 0.0)) -> float:
    """Porosity n = 1 - V_solid / V_cylinder of a vertical cylinder [-].

    Each ball whose centre lies inside the cylinder's radius counts with its exact volume
    between the two planes (spherical caps); balls are not cut radially, which is exact for
    balls inside a mould of that radius.
    """
    if not (z_max_m > z_min_m and cylinder_radius_m > 0):
        raise ValueError("porosity_in_cylinder needs z_max_m > z_min_m and cylinder_radius_m > 0")
    p = np.asarray(position_m, dtype=np.float64)
    r = np.asarray(radius_m, dtype=np.float64)
    rxy = np.hypot(p[:, 0] - centre_xy_m[0], p[:, 1] - centre_xy_m[1]) if len(p) else np.zeros(0)
    inside = rxy <= cylinder_radius_m
    solid = float(np.sum(sphere_slab_volume(r[inside], p[inside, 2], z_min_m, z_max_m)))
    return 1.0 - solid / (math.pi * cylinder_radius_m**2 * (z_max_m - z_min_m))


def packing_state(snap: dict, mould_radius_m: float, specimen_height_m: float, mould_role_index: int | None = None,
                  base_role_index: int | None = None) -> dict:
    """How a formed specimen packs, from a snapshot (numpy only).

    * ``rattler_fraction``: balls with fewer than 2 contacts (ball or wall; they carry no load) [-];
    * ``load_bearing_coordination``: mean contacts of the other balls [-] (the mechanical
      coordination number, Thornton 2000, without the correction for one-contact balls);
    * ``overlap_max_over_radius`` / ``overlap_mean_over_radius``: ball-ball overlap
      delta = r_i + r_j - |x_i - x_j| over the smaller radius, largest and mean over touching pairs [-];
    * ``mould_radial_stress_Pa``: the balls' outward normal force on the mould side over the
      specimen's side area 2 pi R H [Pa] (the stress locked in by compaction once the plate is off);
    * ``base_stress_Pa`` and ``weight_stress_Pa``: the vertical force on the base and the
      specimen's weight over the section pi R^2 [Pa] (base < weight: the mould wall carries the rest).

    ``mould_role_index`` / ``base_role_index``: the body slots of the mould side and the base
    (default: looked up by role in ``snap["body_roles"]``).
    """
    pos = np.asarray(snap["ball_position"], dtype=np.float64)
    rad = np.asarray(snap["ball_radius"], dtype=np.float64)
    n = len(rad)
    pairs = np.asarray(snap["contact_pairs"], dtype=np.int64).reshape(-1, 2)
    if len(pairs):
        gap = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1) - rad[pairs[:, 0]] - rad[pairs[:, 1]]
        touching = gap < 0.0
        pairs, overlap = pairs[touching], -gap[touching] / np.minimum(rad[pairs[touching, 0]], rad[pairs[touching, 1]])
    else:
        overlap = np.zeros(0)
    contacts = np.bincount(pairs.ravel(), minlength=n).astype(float) if n else np.zeros(0)
    wall_force = np.asarray(snap["wall_contact_force"], dtype=np.float64).reshape(n, -1, 3)
    on_wall = np.linalg.norm(wall_force, axis=2) > 0.0
    contacts += on_wall.sum(axis=1)
    roles = list(snap.get("body_roles", []))
    mould = mould_role_index if mould_role_index is not None else (roles.index("mould") if "mould" in roles else None)
    base = base_role_index if base_role_index is not None else (roles.index("base") if "base" in roles else None)
    bearing = contacts >= 2
    out = {
        "rattler_fraction": float(1.0 - bearing.mean()) if n else 0.0,
        "load_bearing_coordination": float(contacts[bearing].mean()) if bearing.any() else 0.0,
        "overlap_max_over_radius": float(overlap.max()) if len(overlap) else 0.0,
        "overlap_mean_over_radius": float(overlap.mean()) if len(overlap) else 0.0,
        "mould_radial_stress_Pa": math.nan, "base_stress_Pa": math.nan,
        "weight_stress_Pa": float(np.sum(np.asarray(snap["ball_mass"])) * np.linalg.norm(snap.get("gravity", (0, 0, -9.8)))
                                  / (math.pi * mould_radius_m**2)),
    }
    if mould is not None:
        radial = pos[:, :2] / np.maximum(np.linalg.norm(pos[:, :2], axis=1, keepdims=True), 1e-12)
        outward = -np.sum(wall_force[:, mould, :2] * radial, axis=1)  # the wall pushes the ball inward
        out["mould_radial_stress_Pa"] = float(outward.sum() / (2 * math.pi * mould_radius_m * specimen_height_m))
    if base is not None:
        out["base_stress_Pa"] = float(wall_force[:, base, 2].sum() / (math.pi * mould_radius_m**2))
    return out
