"""Linear contact with Coulomb slip: the paper's model (Hu et al. 2023, eq. 1-4, 8-10; PFC linear).

Normal force Fn = kn delta (+ an optional dashpot), incremental shear force Fs += ks Vs dt
limited by |Fs| <= mu Fn. Pair stiffnesses are the balls' in series (eq. 8-9), the pair
friction the smaller of the two. History: the shear force [N].
"""

import taichi as ti

from taichi_cbr.contact.base import ContactModel, vec3
from taichi_cbr.contact.common import coulomb_limit, incremental_shear_force, viscous_damping_coefficient


@ti.func
def linear_normal_force(kn: ti.f64, overlap: ti.f64, damping: ti.f64, normal_velocity: ti.f64) -> ti.f64:
    """Magnitude of the repulsive normal force, paper eq. 1 plus an optional dashpot [N].

    Fn = kn * overlap - c * vn, never tensile (clipped at 0); ``normal_velocity`` vn is the
    relative normal velocity (negative while the bodies approach) [m/s].
    """
    return ti.max(kn * overlap - damping * normal_velocity, 0.0)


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


@ti.data_oriented
class LinearModel(ContactModel):
    """The paper's linear model: no parameters beyond the balls' and walls' kn, ks and friction."""

    name = "linear"

    @ti.func
    def contact(self, overlap, normal, vrel, wrel, r_eff, m_eff, kn, ks, mu, damping_ratio, history, dt,
                wall: ti.template()):
        """One contact, the same signature for every model.

        Arguments: overlap [m] (> 0), unit ``normal`` from ball i towards the other body,
        ``vrel`` velocity of the other body's contact point minus ball i's [m/s], ``wrel``
        angular velocity of ball i minus the other body's [rad/s], effective radius ``r_eff``
        [m] (r_i r_j / (r_i + r_j); r_i for a wall), effective mass ``m_eff`` [kg] (0 when no
        dashpot is asked for), the pair's (or ball-wall) series stiffnesses ``kn``, ``ks``
        [N/m] and friction ``mu`` [-], the dashpot's ``damping_ratio`` [-], the contact's
        ``history`` (``history_size`` values), the step ``dt`` [s]; ``wall`` (compile-time)
        whether the other body is a wall.

        Returns ``(force_on_i [N], couple_on_i [N m], normal_force [N], new_history,
        normal_stiffness [N/m])``; the couple acts on ball i and its opposite on the other body
        (zero here); the normal stiffness is what the wall servo's gain sums.
        """
        c = 0.0
        if damping_ratio > 0.0:
            c = viscous_damping_coefficient(damping_ratio, m_eff, kn)
        fc, shear, fn = linear_slip_contact(overlap, normal, vrel, kn, ks, mu, c, history, dt)
        return fc, vec3(0.0), fn, shear, kn
