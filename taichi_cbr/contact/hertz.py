"""Hertz-Mindlin contact (no-slip tangential stiffness) with Coulomb slip.

From the shear modulus G and Poisson ratio nu of balls and walls (E = 2 G (1 + nu)):

    E* = 1 / ((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j),   G* = 1 / ((2 - nu_i)/G_i + (2 - nu_j)/G_j)
    R* = r_i r_j / (r_i + r_j)   (r_i against a wall)
    Fn = 4/3 E* sqrt(R*) delta^1.5                    (Hertz 1882; Johnson, Contact Mechanics, 1985)
    k_n = dFn/d delta = 2 E* sqrt(R* delta),   k_t = 8 G* sqrt(R* delta)   (Mindlin 1949, no slip)
    Fs += k_t Vs dt (history turned into the tangent plane),   |Fs| <= mu Fn

with an optional normal dashpot 2 beta sqrt(m* k_n). The balls' and walls' linear kn and ks
are not used; their friction is. History: the shear force [N].

Time step: the contact stiffens with overlap, so the stable step is taken from the stiffness
at the largest overlap expected, delta_ref = ``reference_overlap_ratio`` x r (default 1 % of
the radius), for a ball against a wall (the stiffest contact): k = 2 E*_wall sqrt(r delta_ref),
dt_crit = min( sqrt(m / k), sqrt(I / (8 G*_wall sqrt(r delta_ref) r^2)) ) reduced for damping.
Overlaps beyond delta_ref make the step less safe: keep loads such that delta / r stays below it.
"""


import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from taichi_cbr.contact.base import ContactModel, vec3
from taichi_cbr.contact.common import coulomb_limit, incremental_shear_force, viscous_damping_coefficient
from taichi_cbr.core.declarations import check_declared, declared


@dataclass(frozen=True)
class HertzParameters:
    """Parameters of the Hertz-Mindlin model (each field declared with unit, range and stage)."""

    shear_modulus_Pa: float = declared(2.0e10, unit="Pa", stage="both", low=1e6, high=1e12,
                                       doc="shear modulus G of the balls (limestone about 2e10)")
    poisson_ratio: float = declared(0.25, unit="-", stage="both", low=0.0, high=0.5, high_open=True,
                                    doc="Poisson ratio of the balls")
    wall_shear_modulus_Pa: float = declared(8.0e10, unit="Pa", stage="both", low=1e6, high=1e12,
                                            doc="shear modulus G of the walls (steel about 8e10)")
    wall_poisson_ratio: float = declared(0.3, unit="-", stage="both", low=0.0, high=0.5, high_open=True,
                                         doc="Poisson ratio of the walls")
    reference_overlap_ratio: float = declared(0.01, unit="-", stage="both", low=0.0, high=0.2, low_open=True,
                                              doc="largest expected overlap / radius, sets the time step")

    def __post_init__(self):
        check_declared(self)

    def effective_moduli(self, wall: bool) -> tuple[float, float]:
        """(E*, G*) [Pa] of a ball-ball (``wall`` False) or ball-wall contact."""
        g1, n1 = self.shear_modulus_Pa, self.poisson_ratio
        g2, n2 = (self.wall_shear_modulus_Pa, self.wall_poisson_ratio) if wall else (g1, n1)
        e1, e2 = 2.0 * g1 * (1.0 + n1), 2.0 * g2 * (1.0 + n2)
        e_star = 1.0 / ((1.0 - n1 * n1) / e1 + (1.0 - n2 * n2) / e2)
        g_star = 1.0 / ((2.0 - n1) / g1 + (2.0 - n2) / g2)
        return e_star, g_star


@ti.func
def hertz_normal_force(e_star: ti.f64, r_eff: ti.f64, overlap: ti.f64) -> ti.f64:
    """Elastic Hertz force Fn = 4/3 E* sqrt(R*) delta^1.5 [N] (E* [Pa], R* [m], delta [m])."""
    return 4.0 / 3.0 * e_star * ti.sqrt(r_eff) * overlap * ti.sqrt(overlap)


@ti.func
def hertz_mindlin_contact(overlap: ti.f64, normal: vec3, relative_velocity: vec3, e_star: ti.f64, g_star: ti.f64,
                          r_eff: ti.f64, friction: ti.f64, damping_ratio: ti.f64, m_eff: ti.f64, shear_old: vec3,
                          dt: ti.f64):
    """Hertz-Mindlin contact with Coulomb slip (module docstring).

    Returns ``(force_on_i [N], shear_new [N], normal_force [N], normal_stiffness k_n [N/m])``.
    """
    root = ti.sqrt(r_eff * overlap)
    k_n = 2.0 * e_star * root
    k_t = 8.0 * g_star * root
    vn = relative_velocity.dot(normal)
    c = 0.0
    if damping_ratio > 0.0:
        c = viscous_damping_coefficient(damping_ratio, m_eff, k_n)
    fn = ti.max(hertz_normal_force(e_star, r_eff, overlap) - c * vn, 0.0)
    vt = relative_velocity - vn * normal
    shear = coulomb_limit(incremental_shear_force(shear_old, normal, vt, k_t, dt), friction, fn)
    return -fn * normal + shear, shear, fn, k_n


@ti.data_oriented
class HertzModel(ContactModel):
    """Hertz-Mindlin with Coulomb slip, from G and nu of balls and walls."""

    name = "hertz"
    Parameters = HertzParameters

    def kernel_values(self, p: HertzParameters) -> list[float]:
        e_bb, g_bb = p.effective_moduli(False)
        e_bw, g_bw = p.effective_moduli(True)
        return [e_bb, g_bb, e_bw, g_bw]

    def critical_timestep(self, mass, inertia, kn, ks, radius, damping_ratio: float) -> float:
        """Module docstring: the ball-wall Hertz stiffness at delta_ref = ratio x r."""
        p = self.parameters
        e_bw, g_bw = p.effective_moduli(True)
        root = np.sqrt(radius * p.reference_overlap_ratio * radius)
        t_trans = np.sqrt(mass / (2.0 * e_bw * root))
        t_rot = np.sqrt(inertia / (8.0 * g_bw * root * radius * radius))
        b = damping_ratio
        return float(min(t_trans.min(), t_rot.min()) * (math.sqrt(1.0 + b * b) - b))

    @ti.func
    def contact(self, overlap, normal, vrel, wrel, r_eff, m_eff, kn, ks, mu, damping_ratio, history, dt,
                wall: ti.template()):
        """See :meth:`taichi_cbr.contact.linear.LinearModel.contact` (kn and ks are not used)."""
        slot = ti.static(2 if wall else 0)
        fc, shear, fn, k_n = hertz_mindlin_contact(overlap, normal, vrel, self.values[slot], self.values[slot + 1],
                                                   r_eff, mu, damping_ratio, m_eff, history, dt)
        return fc, vec3(0.0), fn, shear, k_n
