"""Linear contact with elastic-plastic rolling resistance (type C of Ai et al. 2011; PFC ``rrlinear``).

Forces as the linear model (:mod:`taichi_cbr.contact.linear`). Besides them each contact
carries a rolling moment, a spring on the relative rolling rotation limited by a plastic
moment (Ai, Chen, Rotter & Ooi 2011, Powder Technol. 206:269, model type C; Iwashita & Oda
1998), and optionally a twisting moment about the normal of the same form:

    M_r <- M_r (projected on the tangent plane) - k_r omega_r dt,  |M_r| <= mu_r R Fn
    M_t <- M_t - k_t omega_t dt,                                    |M_t| <= mu_t R Fn
    k_r = k_t = f ks R^2

with omega_r and omega_t the rolling (tangential) and twisting (normal) parts of the relative
angular velocity omega_i - omega_j, R the effective radius r_i r_j / (r_i + r_j) (r_i against
a wall), ks the contact's shear stiffness, f the rolling stiffness factor (1 as PFC), mu_r the
rolling friction and mu_t the twisting friction (0: no twisting resistance). The couple acts
on ball i and its opposite on the other body. No rolling dashpot is needed with local damping
(Wensrich & Katterfeld 2012). History: shear force (3), rolling moment (3), twisting moment (1).
"""


from dataclasses import dataclass

import taichi as ti

from taichi_cbr.contact.base import ContactModel, vec3
from taichi_cbr.contact.common import coulomb_limit, viscous_damping_coefficient
from taichi_cbr.contact.linear import linear_slip_contact
from taichi_cbr.core.declarations import check_declared, declared


@dataclass(frozen=True)
class RollingParameters:
    """Parameters of the rolling model (each field declared with unit, range and stage)."""

    # 0.15: the crushed-stone default, chosen in docs/validation.md ("A virtual crushed stone")
    rolling_friction: float = declared(0.15, unit="-", stage="both", low=0.0, high=1.0,
                                       doc="rolling friction mu_r: the limiting rolling moment is mu_r R Fn")
    rolling_stiffness_factor: float = declared(1.0, unit="-", stage="both", low=0.0, high=10.0, low_open=True,
                                               doc="f in the rolling stiffness k_r = f ks R^2 (1 as PFC rrlinear)")
    twisting_friction: float = declared(0.0, unit="-", stage="both", low=0.0, high=1.0,
                                        doc="twisting friction mu_t: limiting twisting moment mu_t R Fn (0: off)")

    def __post_init__(self):
        check_declared(self)


@ti.func
def elastic_plastic_moment(moment_old: vec3, normal: vec3, rotation_rate: vec3, stiffness: ti.f64,
                           limit: ti.f64, dt: ti.f64) -> vec3:
    """Rolling moment after one step, type C (Ai et al. 2011, eq. 13-15) [N m].

    M = P(M_old) - k_r omega_r dt, scaled back to |M| <= ``limit`` (the plastic moment
    mu_r R Fn [N m]); P projects the stored moment onto the current tangent plane (the normal
    turns by a small angle per step: P changes |M| only to second order in it; unlike the
    shear force the moment is not rescaled, which saves a square root per contact).
    ``rotation_rate`` [rad/s], ``stiffness`` [N m/rad].
    """
    moment = moment_old - moment_old.dot(normal) * normal - stiffness * rotation_rate * dt
    return coulomb_limit(moment, limit, 1.0)


@ti.func
def twisting_moment(moment_old: ti.f64, twist_rate: ti.f64, stiffness: ti.f64, limit: ti.f64, dt: ti.f64) -> ti.f64:
    """Twisting moment about the normal after one step [N m]: M_t - k_t omega_t dt, |M_t| <= limit."""
    m = moment_old - stiffness * twist_rate * dt
    return ti.min(ti.max(m, -limit), limit)


@ti.data_oriented
class RollingModel(ContactModel):
    """Linear contact + type C rolling (and optional twisting) resistance."""

    name = "rolling"
    Parameters = RollingParameters
    history_size = 7
    has_couple = True
    history_names = ("shear_x", "shear_y", "shear_z", "rolling_moment_x", "rolling_moment_y",
                     "rolling_moment_z", "twisting_moment")

    def kernel_values(self, p: RollingParameters) -> list[float]:
        return [p.rolling_friction, p.rolling_stiffness_factor, p.twisting_friction]

    def rotational_stiffness_factor(self) -> float:
        return self.parameters.rolling_stiffness_factor

    @ti.func
    def contact(self, overlap, normal, vrel, wrel, r_eff, m_eff, kn, ks, mu, damping_ratio, history, dt,
                wall: ti.template()):
        """See :meth:`taichi_cbr.contact.linear.LinearModel.contact`; the couple is M_r + M_t n."""
        c = 0.0
        if damping_ratio > 0.0:
            c = viscous_damping_coefficient(damping_ratio, m_eff, kn)
        shear_old = vec3(history[0], history[1], history[2])
        fc, shear, fn = linear_slip_contact(overlap, normal, vrel, kn, ks, mu, c, shear_old, dt)
        k_roll = self.values[1] * ks * r_eff * r_eff
        w_twist = wrel.dot(normal)
        w_roll = wrel - w_twist * normal
        roll = elastic_plastic_moment(vec3(history[3], history[4], history[5]), normal, w_roll, k_roll,
                                      self.values[0] * r_eff * fn, dt)
        twist = 0.0
        if self.values[2] > 0.0:  # the same branch for every contact: twisting resistance on or off
            twist = twisting_moment(history[6], w_twist, k_roll, self.values[2] * r_eff * fn, dt)
        new_history = ti.Vector([shear[0], shear[1], shear[2], roll[0], roll[1], roll[2], twist], dt=ti.f64)
        return fc, roll + twist * normal, fn, new_history, kn
