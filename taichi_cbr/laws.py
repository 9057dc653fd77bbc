"""Contact laws as small pure Taichi functions.

Every law takes plain values (overlap, normal, relative velocity, parameters, history) and
returns the force and the new history; nothing here reads global state. Ball-ball and
ball-wall contacts share them. New physics (rolling resistance, Hertz-Mindlin, breakage)
goes beside these functions and is selected by a switch in
:class:`~taichi_cbr.config.EngineConfig`, not by globals.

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
def linear_normal_force(kn: ti.f64, overlap: ti.f64, damping: ti.f64, normal_velocity: ti.f64) -> ti.f64:
    """Magnitude of the repulsive normal force, paper eq. 1 plus an optional dashpot [N].

    Fn = kn * overlap - c * vn, never tensile (clipped at 0); ``normal_velocity`` vn is the
    relative normal velocity (negative while the bodies approach) [m/s].
    """
    return ti.max(kn * overlap - damping * normal_velocity, 0.0)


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


@ti.func
def linear_slip_contact(
    overlap: ti.f64,
    normal: vec3,
    relative_velocity: vec3,
    kn: ti.f64,
    ks: ti.f64,
    friction: ti.f64,
    damping: ti.f64,
    shear_old: vec3,
    dt: ti.f64,
):
    """Linear contact with Coulomb slip (paper eq. 1-4, 8-10).

    Returns ``(force_on_i, shear_new, normal_force)``: the total contact force on ball i
    [N], the shear force to store as this contact's history [N] and the magnitude of the
    normal force [N].
    """
    vn = relative_velocity.dot(normal)
    fn = linear_normal_force(kn, overlap, damping, vn)
    vt = relative_velocity - vn * normal
    shear = coulomb_limit(incremental_shear_force(shear_old, normal, vt, ks, dt), friction, fn)
    return -fn * normal + shear, shear, fn


@ti.func
def closest_point_on_triangle(p: vec3, a: vec3, b: vec3, c: vec3) -> vec3:
    """Closest point to ``p`` on triangle abc (face, edge or vertex region) [m].

    Voronoi-region method (Ericson, Real-Time Collision Detection, sec. 5.1.5).
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab.dot(ap)
    d2 = ac.dot(ap)
    result = vec3(0.0)
    done = False
    if d1 <= 0.0 and d2 <= 0.0:
        result = a
        done = True
    bp = p - b
    d3 = ab.dot(bp)
    d4 = ac.dot(bp)
    if not done and d3 >= 0.0 and d4 <= d3:
        result = b
        done = True
    vc = d1 * d4 - d3 * d2
    if not done and vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        result = a + (d1 / (d1 - d3)) * ab
        done = True
    cp = p - c
    d5 = ab.dot(cp)
    d6 = ac.dot(cp)
    if not done and d6 >= 0.0 and d5 <= d6:
        result = c
        done = True
    vb = d5 * d2 - d1 * d6
    if not done and vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        result = a + (d2 / (d2 - d6)) * ac
        done = True
    va = d3 * d6 - d5 * d4
    if not done and va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        result = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b)
        done = True
    if not done:
        denom = 1.0 / (va + vb + vc)
        result = a + ab * (vb * denom) + ac * (vc * denom)
    return result


@ti.func
def servo_wall_speed(stress: ti.f64, target: ti.f64, contacts: ti.f64, kn_sum: ti.f64, area: ti.f64,
                     alpha: ti.f64, dt_update: ti.f64, max_speed: ti.f64) -> ti.f64:
    """Speed of a servo-controlled wall along its loading axis, paper eq. 18-23 [m/s].

    u = G (sigma_target - sigma_measured) with G = alpha A / (kn_avg N_c dt_update)
    (kn_avg N_c = the sum of the wall's contact stiffnesses ``kn_sum`` [N/m]), so one update
    changes the wall stress by at most alpha times the error; clipped to +-max_speed, and
    max_speed (approach) while the wall touches nothing. Same law as
    :meth:`taichi_cbr.servo.StressServo.update` on the host.
    """
    speed = max_speed
    if contacts > 0.0 and kn_sum > 0.0:
        speed = alpha * area / (kn_sum * dt_update) * (target - stress)
    return ti.min(ti.max(speed, -max_speed), max_speed)
