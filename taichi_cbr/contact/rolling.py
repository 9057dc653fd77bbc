"""The type C rolling law: elastic-plastic rolling resistance (Ai et al. 2011; PFC ``rrlinear``).

Added to a normal law (the ``rolling`` model: the linear law + this; ``hertz+rolling``), each
contact carries, besides the forces of the normal law, a rolling moment, a spring on the relative rolling rotation limited by a plastic
moment (Ai, Chen, Rotter & Ooi 2011, Powder Technol. 206:269, model type C; Iwashita & Oda
1998), and optionally a twisting moment about the normal of the same form:

    M_r <- M_r (projected on the tangent plane) - k_r omega_r dt,  |M_r| <= mu_r R Fn
    M_t <- M_t - k_t omega_t dt,                                    |M_t| <= mu_t R Fn
    k_r = k_t = f ks R^2

with omega_r and omega_t the rolling (tangential) and twisting (normal) parts of the relative
angular velocity omega_i - omega_j, R the effective radius r_i r_j / (r_i + r_j) (r_i against
a wall), ks the contact's tangential stiffness (the normal law's k_t: the pair's ks for the linear
law, 8 G* sqrt(R* delta) for Hertz-Mindlin), f the rolling stiffness factor (1 as PFC), mu_r the
rolling friction and mu_t the twisting friction (0: no twisting resistance). The couple acts
on ball i and its opposite on the other body. No rolling dashpot is needed with local damping
(Wensrich & Katterfeld 2012). History (after the shear force's 3): rolling moment (3), twisting
moment (1).
"""


from dataclasses import dataclass

import taichi as ti

from taichi_cbr.contact.base import RollingLaw, vec3
from taichi_cbr.contact.common import coulomb_limit
from taichi_cbr.core.declarations import Candidacy, check_declared, declared


@dataclass(frozen=True)
class RollingParameters:
    """Parameters of the rolling law (each field declared with unit, range and stage)."""

    # 0.15: the crushed-stone default, chosen in docs/validation.md ("A virtual crushed stone")
    rolling_friction: float = declared(0.15, unit="-", stage="both", low=0.0, high=1.0,
                                       doc="rolling friction mu_r: the limiting rolling moment is mu_r R Fn",
                                       scale="log", coarse=(0.05, 0.1, 0.2, 0.4), off=0.0)
    rolling_stiffness_factor: float = declared(1.0, unit="-", stage="both", low=0.0, high=10.0, low_open=True,
                                               doc="f in the rolling stiffness k_r = f k_t R^2, k_t the normal law's tangential stiffness (ks for linear; 1 as PFC rrlinear)")
    # twisting resists the balls' spin about the contact normal: the rolling candidate's signature
    twisting_friction: float = declared(0.0, unit="-", stage="both", low=0.0, high=1.0,
                                        doc="twisting friction mu_t: limiting twisting moment mu_t R Fn (0: off)",
                                        off=0.0, candidate=Candidacy("twisting_friction", "twisting resistance",
                                                                     (0.1, 0.3), 0.0, 0.3, "penetration",
                                                                     signature={"ratio_5_2.5": 1, "log_level": 1}))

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
class TypeCRolling(RollingLaw):
    """Type C rolling (and optional twisting) resistance."""

    name = "rolling"
    Parameters = RollingParameters
    kernel_names = ("rolling_friction", "rolling_stiffness_factor", "twisting_friction")
    history_names = ("rolling_moment_x", "rolling_moment_y", "rolling_moment_z", "twisting_moment")

    def kernel_values(self, p: RollingParameters) -> dict[str, float]:
        return {n: getattr(p, n) for n in self.kernel_names}

    @staticmethod
    def rotational_stiffness_factor(p: RollingParameters) -> float:
        return p.rolling_stiffness_factor

    @ti.func
    def moment(self, model: ti.template(), history, base: ti.template(), normal, wrel, r_eff, k_t, fn, dt):
        """``(M_r + M_t n [N m], (M_r, M_t) to keep)`` after one step (module docstring); the stored
        moments are ``history[base:base + 4]``."""
        k_roll = model.value("rolling_stiffness_factor") * k_t * r_eff * r_eff
        w_twist = wrel.dot(normal)
        w_roll = wrel - w_twist * normal
        roll = elastic_plastic_moment(vec3(history[base], history[base + 1], history[base + 2]), normal, w_roll,
                                      k_roll, model.value("rolling_friction") * r_eff * fn, dt)
        twist = 0.0
        if model.value("twisting_friction") > 0.0:  # the same branch for every contact: twisting on or off
            twist = twisting_moment(history[base + 3], w_twist, k_roll, model.value("twisting_friction") * r_eff * fn,
                                    dt)
        return roll + twist * normal, ti.Vector([roll[0], roll[1], roll[2], twist], dt=ti.f64)
