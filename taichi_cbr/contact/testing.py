"""Kernels that call each contact law and model function once, for tests (Taichi compiles
lazily: a ``ti.func`` that no kernel calls is never checked)."""

import taichi as ti

from taichi_cbr.contact.common import pair_friction, series_stiffness
from taichi_cbr.contact.geometry import closest_point_on_triangle
from taichi_cbr.contact.linear import linear_slip_contact
from taichi_cbr.contact.servo_law import servo_wall_speed

vec3 = ti.types.vector(3, ti.f64)


@ti.kernel
def eval_closest_point(p: vec3, a: vec3, b: vec3, c: vec3) -> vec3:
    """:func:`~taichi_cbr.contact.geometry.closest_point_on_triangle`."""
    return closest_point_on_triangle(p, a, b, c)


@ti.kernel
def eval_pair_rules(k_a: ti.f64, k_b: ti.f64, mu_a: ti.f64, mu_b: ti.f64) -> vec3:
    """(series stiffness, pair friction, 0)."""
    return vec3(series_stiffness(k_a, k_b), pair_friction(mu_a, mu_b), 0.0)


@ti.kernel
def eval_linear_slip_contact(overlap: ti.f64, normal: vec3, relative_velocity: vec3, kn: ti.f64, ks: ti.f64,
                             friction: ti.f64, damping: ti.f64, shear_old: vec3, dt: ti.f64) -> ti.types.matrix(2, 3, ti.f64):
    """:func:`~taichi_cbr.contact.linear.linear_slip_contact`: rows (force, shear)."""
    f, s, fn = linear_slip_contact(overlap, normal, relative_velocity, kn, ks, friction, damping, shear_old, dt)
    return ti.Matrix.rows([f, s])


@ti.kernel
def eval_servo_wall_speed(stress: ti.f64, target: ti.f64, contacts: ti.f64, kn_sum: ti.f64, area: ti.f64,
                          alpha: ti.f64, dt_update: ti.f64, max_speed: ti.f64) -> ti.f64:
    """:func:`~taichi_cbr.contact.servo_law.servo_wall_speed`."""
    return servo_wall_speed(stress, target, contacts, kn_sum, area, alpha, dt_update, max_speed)


@ti.kernel
def _eval_model_contact(model: ti.template(), wall: ti.template(), overlap: ti.f64, normal: vec3, vrel: vec3,
                        wrel: vec3, r_eff: ti.f64, m_eff: ti.f64, kn: ti.f64, ks: ti.f64, mu: ti.f64,
                        damping_ratio: ti.f64, dt: ti.f64, history: ti.types.ndarray(dtype=ti.f64, ndim=1),
                        out: ti.types.ndarray(dtype=ti.f64, ndim=1)):
    h = ti.Vector([history[c] for c in ti.static(range(model.history_size))], dt=ti.f64)
    f, couple, fn, h_new, k_contact = model.contact(overlap, normal, vrel, wrel, r_eff, m_eff, kn, ks, mu,
                                                    damping_ratio, h, dt, wall)
    for c in ti.static(range(3)):
        out[c] = f[c]
        out[3 + c] = couple[c]
    out[6] = fn
    out[7] = k_contact
    for c in ti.static(range(model.history_size)):
        history[c] = h_new[c]


def eval_model_contact(model, *, overlap, normal, vrel=(0.0, 0.0, 0.0), wrel=(0.0, 0.0, 0.0), r_eff, m_eff=0.0,
                       kn=1e7, ks=1e7, mu=0.5, damping_ratio=0.0, dt=1e-6, history=None, wall=False):
    """One call of ``model.contact``; returns ``(force, couple, fn, k_contact, new_history)`` as numpy."""
    import numpy as np

    h = np.zeros(model.history_size) if history is None else np.array(history, dtype=np.float64)
    out = np.zeros(8)
    _eval_model_contact(model, bool(wall), overlap, list(normal), list(vrel), list(wrel), r_eff, m_eff, kn, ks, mu,
                        damping_ratio, dt, h, out)
    return out[:3], out[3:6], out[6], out[7], h
