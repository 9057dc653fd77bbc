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
