"""The Hertz normal law, with Mindlin's no-slip tangential stiffness (the ``hertz`` model's).

From the shear modulus G and Poisson ratio nu of balls and walls (E = 2 G (1 + nu)):

    E* = 1 / ((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j),   G* = 1 / ((2 - nu_i)/G_i + (2 - nu_j)/G_j)
    R* = r_i r_j / (r_i + r_j)   (r_i against a wall)
    Fn = 4/3 E* sqrt(R*) delta^1.5                    (Hertz 1882; Johnson, Contact Mechanics, 1985)
    k_n = dFn/d delta = 2 E* sqrt(R* delta),   k_t = 8 G* sqrt(R* delta)   (Mindlin 1949, no slip)

with the shared shear spring Fs += k_t Vs dt (history turned into the tangent plane),
|Fs| <= mu Fn (:class:`~taichi_cbr.contact.base.ContactModel`), and an optional normal dashpot 2 beta sqrt(m* k_n). The balls' and walls' linear kn and ks
are not used; their friction is.

Time step: the contact stiffens with overlap, so the stable step is taken from the stiffness
at the largest overlap expected, delta_ref = ``reference_overlap_ratio`` x r (default 1 % of
the radius), for a ball against a wall (the stiffest contact): k = 2 E*_wall sqrt(r delta_ref),
dt_crit = min( sqrt(m / k), sqrt(I / (8 G*_wall sqrt(r delta_ref) r^2)) ) reduced for damping.
Overlaps beyond delta_ref make the step less safe: keep loads such that delta / r stays below it.
A rolling law's rotational springs (f k_t r^2) stiffen the rotational term by (1 + f).
"""


import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from taichi_cbr.contact.base import NormalLaw
from taichi_cbr.contact.common import viscous_damping_coefficient
from taichi_cbr.core.declarations import check_declared, declared


@dataclass(frozen=True)
class HertzParameters:
    """Parameters of the Hertz-Mindlin model (each field declared with unit, range and stage)."""

    shear_modulus_Pa: float = declared(2.0e10, unit="Pa", stage="both", low=1e6, high=1e12,
                                       doc="shear modulus G of the balls (limestone about 2e10)",
                                       scale="log", coarse=(1e8, 1e9, 1e10, 1e11), aliases=("shear_modulus",))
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
def hertz_mindlin_normal(e_star: ti.f64, g_star: ti.f64, r_eff: ti.f64, overlap: ti.f64, vn: ti.f64,
                         damping_ratio: ti.f64, m_eff: ti.f64):
    """Hertz normal force with a dashpot, and the Mindlin stiffnesses (module docstring).

    Returns ``(fn [N], k_n [N/m], k_t [N/m])``: fn = max(4/3 E* sqrt(R*) delta^1.5 - c vn, 0),
    k_n = 2 E* sqrt(R* delta), k_t = 8 G* sqrt(R* delta), c = 2 beta sqrt(m* k_n); ``vn`` the
    relative normal velocity [m/s].
    """
    root = ti.sqrt(r_eff * overlap)
    k_n = 2.0 * e_star * root
    k_t = 8.0 * g_star * root
    c = 0.0
    if damping_ratio > 0.0:
        c = viscous_damping_coefficient(damping_ratio, m_eff, k_n)
    fn = ti.max(hertz_normal_force(e_star, r_eff, overlap) - c * vn, 0.0)
    return fn, k_n, k_t


@ti.data_oriented
class HertzNormal(NormalLaw):
    """Hertz-Mindlin from G and nu of balls and walls (the balls' linear kn and ks are not used)."""

    name = "hertz"
    Parameters = HertzParameters
    kernel_names = ("e_star_ball", "g_star_ball", "e_star_wall", "g_star_wall")

    def kernel_values(self, p: HertzParameters) -> dict[str, float]:
        e_bb, g_bb = p.effective_moduli(False)
        e_bw, g_bw = p.effective_moduli(True)
        return {"e_star_ball": e_bb, "g_star_ball": g_bb, "e_star_wall": e_bw, "g_star_wall": g_bw}

    @staticmethod
    def critical_timestep(p: HertzParameters, mass, inertia, kn, ks, radius, damping_ratio: float,
                          rotational_factor: float = 0.0) -> float:
        """Module docstring: the ball-wall Hertz stiffness at delta_ref = ratio x r."""
        e_bw, g_bw = p.effective_moduli(True)
        root = np.sqrt(radius * p.reference_overlap_ratio * radius)
        t_trans = np.sqrt(mass / (2.0 * e_bw * root))
        t_rot = np.sqrt(inertia / ((1.0 + rotational_factor) * 8.0 * g_bw * root * radius * radius))
        b = damping_ratio
        return float(min(t_trans.min(), t_rot.min()) * (math.sqrt(1.0 + b * b) - b))

    @ti.func
    def normal_force(self, model: ti.template(), overlap, vn, r_eff, m_eff, kn, ks, damping_ratio,
                     wall: ti.template()):
        """``(fn, k_n, k_t)`` of :func:`hertz_mindlin_normal` with the ball-ball or ball-wall moduli."""
        if ti.static(wall):
            return hertz_mindlin_normal(model.value("e_star_wall"), model.value("g_star_wall"), r_eff, overlap, vn,
                                        damping_ratio, m_eff)
        else:
            return hertz_mindlin_normal(model.value("e_star_ball"), model.value("g_star_ball"), r_eff, overlap, vn,
                                        damping_ratio, m_eff)
