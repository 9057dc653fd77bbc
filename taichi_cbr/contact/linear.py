"""The linear normal law: the paper's model (Hu et al. 2023, eq. 1-4, 8-10; PFC linear).

Normal force Fn = kn delta (+ an optional dashpot 2 beta sqrt(m* kn)), tangential stiffness ks:
with the shared shear spring (incremental shear force Fs += ks Vs dt limited by |Fs| <= mu Fn,
:class:`~taichi_cbr.contact.base.ContactModel`) it is the ``linear`` contact model. Pair
stiffnesses are the balls' in series (eq. 8-9), the pair friction the smaller of the two.
No parameters of its own: the balls' and walls' kn, ks and friction.
"""

import taichi as ti

from taichi_cbr.contact.base import NormalLaw, vec3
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
class LinearNormal(NormalLaw):
    """Linear springs: Fn = kn delta - c vn, k_t = ks (no parameters beyond the balls' and walls')."""

    name = "linear"

    @ti.func
    def normal_force(self, model: ti.template(), overlap, vn, r_eff, m_eff, kn, ks, damping_ratio,
                     wall: ti.template()):
        """``(fn [N], k_n [N/m], k_t [N/m])``: :func:`linear_normal_force` with the dashpot of
        ``damping_ratio``, the pair's kn and ks (see :class:`~taichi_cbr.contact.base.NormalLaw`)."""
        c = 0.0
        if damping_ratio > 0.0:
            c = viscous_damping_coefficient(damping_ratio, m_eff, kn)
        return linear_normal_force(kn, overlap, c, vn), kn, ks
