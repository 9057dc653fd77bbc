"""Servo law of a loading wall (paper eq. 18-23) as a pure Taichi function."""

import taichi as ti


@ti.func
def servo_wall_speed(stress: ti.f64, target: ti.f64, contacts: ti.f64, kn_sum: ti.f64, area: ti.f64,
                     alpha: ti.f64, dt_update: ti.f64, max_speed: ti.f64) -> ti.f64:
    """Speed of a servo-controlled wall along its loading axis, paper eq. 18-23 [m/s].

    u = G (sigma_target - sigma_measured) with G = alpha A / (kn_avg N_c dt_update)
    (kn_avg N_c = the sum of the wall's contact stiffnesses ``kn_sum`` [N/m]), so one update
    changes the wall stress by at most alpha times the error; clipped to +-max_speed, and
    max_speed (approach) while the wall touches nothing. Same law as
    :meth:`taichi_cbr.engine.servo.StressServo.update` on the host.
    """
    speed = max_speed
    if contacts > 0.0 and kn_sum > 0.0:
        speed = alpha * area / (kn_sum * dt_update) * (target - stress)
    return ti.min(ti.max(speed, -max_speed), max_speed)
