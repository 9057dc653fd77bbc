"""Pieces every contact model shares, as small pure Taichi functions.

Every function takes plain values (stiffnesses, overlap, normal, relative velocity, history)
and returns plain values; nothing here reads global state. The contact models
(:mod:`~taichi_cbr.contact.linear`, :mod:`~taichi_cbr.contact.rolling`,
:mod:`~taichi_cbr.contact.hertz`) are built from them.

Sign convention: ``normal`` is the unit vector from the centre of ball *i* towards the other
body, ``relative_velocity`` is the velocity of the other body's contact point minus that of
ball *i*, and the returned force is the force **on ball i**. Swapping the two bodies negates
``normal`` and ``relative_velocity`` and every formula here then returns exactly the negated
force (IEEE rounding is symmetric), so Newton's third law holds to the last bit.
"""

import taichi as ti

vec3 = ti.types.vector(3, ti.f64)


@ti.func
def series_stiffness(k_a: ti.f64, k_b: ti.f64) -> ti.f64:
    """Contact stiffness of two entities in series, paper eq. 8-9: k = kA kB / (kA + kB) [N/m]."""
    return k_a * k_b / (k_a + k_b)


@ti.func
def pair_friction(mu_a: ti.f64, mu_b: ti.f64) -> ti.f64:
    """Friction coefficient of a ball-ball contact: the smaller of the two (PFC linear model) [-]."""
    return ti.min(mu_a, mu_b)


@ti.func
def viscous_damping_coefficient(damping_ratio: ti.f64, effective_mass: ti.f64, kn: ti.f64) -> ti.f64:
    """Normal dashpot c = 2 beta sqrt(m_eff kn) [N s/m] for a critical-damping ratio beta [-].

    With a linear spring the restitution is e = exp(-pi beta / sqrt(1 - beta^2)).
    """
    c = 0.0
    if damping_ratio > 0.0:
        c = 2.0 * damping_ratio * ti.sqrt(effective_mass * kn)
    return c


@ti.func
def rotate_shear_history(shear: vec3, normal: vec3) -> vec3:
    """Rotate a stored shear force into the current tangent plane, keeping its magnitude [N].

    The contact normal turns between steps (and between neighbour-list rebuilds); the shear
    force accumulated so far is projected onto the plane normal to ``normal`` and rescaled
    to its old length, as PFC and LIGGGHTS do.
    """
    old_sq = shear.dot(shear)
    result = vec3(0.0)
    if old_sq > 0.0:
        projected = shear - shear.dot(normal) * normal
        new_sq = projected.dot(projected)
        if new_sq > 0.0:
            result = projected * ti.sqrt(old_sq / new_sq)
    return result


@ti.func
def incremental_shear_force(shear_old: vec3, normal: vec3, tangential_velocity: vec3, ks: ti.f64, dt: ti.f64) -> vec3:
    """Shear force after one step, paper eq. 2-4: Fs += ks * Vs * dt (history rotated first) [N]."""
    return rotate_shear_history(shear_old, normal) + ks * tangential_velocity * dt


@ti.func
def coulomb_limit(shear: vec3, friction: ti.f64, normal_force: ti.f64) -> vec3:
    """Slip model, paper eq. 10: |Fs| <= mu |Fn|; a larger shear force is scaled back [N]."""
    limit = friction * normal_force
    magnitude_sq = shear.dot(shear)
    result = shear
    if magnitude_sq > limit * limit:
        result = shear * (limit / ti.sqrt(magnitude_sq))
    return result
