"""Stress servo for a wall body (paper section 3.3, eq. 18-23).

The wall velocity is u = G (sigma_required - sigma_measured) along the loading axis, with
G = alpha A / (kn_avg N_c dt_update) recomputed from the current wall contacts, so that one
update changes the wall stress by at most alpha times the error (eq. 21-23). The paper
writes u = G (sigma_measured - sigma_required) with the velocity counted away from the
balls; here the axis points into the balls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ServoConfig:
    """target_stress_Pa: stress to hold [Pa]; area_m2: loaded area A [m^2];
    axis: unit direction in which the wall moves to load the balls (default down, -z);
    alpha: safety factor of eq. 21, in (0, 1); tolerance: relative stress error at which
    the stress counts as held, (0, 1); max_speed_m_s: speed limit (also the approach speed
    while the wall touches nothing) [m/s]; update_interval: steps between velocity updates
    (G uses dt x update_interval).

    mass_kg: None = the stress servo above; a mass [kg] = a dead weight instead (a surcharge of
    load blocks, which holds its stress on average however few balls it rests on): the wall is a
    free body of this mass, loaded with target_stress_Pa x area_m2 along the axis and pushed back
    by the balls, its velocity integrated every step, undamped, and clipped at max_speed_m_s
    (choose it so high that it does not bind: a bound speed would carry part of the weight, and
    so would a damping: Cundall's local damping 0.7 on the ring gave a mean of 2.42 kPa against
    3.15 kPa where the undamped ring gave 3.16 kPa); the updates every update_interval steps only
    report its state."""

    target_stress_Pa: float
    area_m2: float
    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    alpha: float = 0.5
    tolerance: float = 0.02
    max_speed_m_s: float = 0.1
    update_interval: int = 1
    mass_kg: float | None = None

    def __post_init__(self):
        if not (math.isfinite(self.target_stress_Pa) and self.target_stress_Pa >= 0):
            raise ValueError(f"target_stress_Pa must be >= 0 Pa, got {self.target_stress_Pa!r}")
        if not (math.isfinite(self.area_m2) and self.area_m2 > 0):
            raise ValueError(f"area_m2 must be > 0 m^2, got {self.area_m2!r}")
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must be in (0, 1) (paper eq. 21), got {self.alpha!r}")
        if not 0.0 < self.tolerance < 1.0:
            raise ValueError(f"tolerance must be in (0, 1), got {self.tolerance!r}")
        if not (math.isfinite(self.max_speed_m_s) and self.max_speed_m_s > 0):
            raise ValueError(f"max_speed_m_s must be > 0 m/s, got {self.max_speed_m_s!r}")
        if self.mass_kg is not None and not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"mass_kg must be None or > 0 kg, got {self.mass_kg!r}")
        if int(self.update_interval) < 1:
            raise ValueError(f"update_interval must be >= 1 step, got {self.update_interval!r}")
        a = np.asarray(self.axis, dtype=float)
        if a.shape != (3,) or not np.isclose(np.linalg.norm(a), 1.0):
            raise ValueError(f"axis must be a unit 3-vector, got {self.axis!r}")


@dataclass(frozen=True)
class ServoState:
    measured_stress_Pa: float
    target_stress_Pa: float
    velocity_m_s: float          # along the axis (positive = loading)
    contacts: int
    held: bool


class StressServo:
    """Drives the wall body ``role`` of ``sim`` toward ``config.target_stress_Pa``."""

    def __init__(self, sim, role: str, config: ServoConfig):
        self.sim = sim
        self.role = role
        self.config = config
        self.axis = np.asarray(config.axis, dtype=float)
        self.target_stress_Pa = float(config.target_stress_Pa)
        self.state = ServoState(0.0, self.target_stress_Pa, 0.0, 0, False)
        self.speed_limit_m_s = config.max_speed_m_s
        self.engaged = False  # True while the stepping kernels run this servo (engage/release)
        sim.body_index(role)  # fail early on an unknown role

    def measured_stress(self, load=None) -> tuple[float, int, float]:
        """(stress the balls exert against the axis [Pa], contacts, mean contact kn [N/m]).

        ``load``: the body's (Fx, Fy, Fz, contacts, sum kn) as recorded by
        :meth:`Simulation.run_recording` after the last step; None = ask the simulation.
        """
        if load is None:
            load = self.sim.body_load(self.role)
            return float(-load.force_N @ self.axis) / self.config.area_m2, load.contacts, load.mean_kn_N_per_m
        contacts = int(round(load[3]))
        mean_kn = float(load[4]) / contacts if contacts else 0.0
        return float(-np.asarray(load[:3]) @ self.axis) / self.config.area_m2, contacts, mean_kn

    def gain(self, contacts: int, mean_kn: float) -> float:
        """G = alpha A / (kn_avg N_c dt_update), eq. 23 [m^3/(N s)]; inf without contacts."""
        if contacts == 0 or mean_kn <= 0:
            return math.inf
        dt_update = self.sim.dt * self.config.update_interval
        return self.config.alpha * self.config.area_m2 / (mean_kn * contacts * dt_update)

    def evaluate(self, load=None) -> ServoState:
        """The servo's state for the current wall load (or ``load``, see :meth:`measured_stress`),
        without changing anything."""
        sigma, nc, kn = self.measured_stress(load)
        error = self.target_stress_Pa - sigma
        g = self.gain(nc, kn)
        speed = self.speed_limit_m_s if math.isinf(g) else g * error
        speed = float(np.clip(speed, -self.speed_limit_m_s, self.speed_limit_m_s))
        held = nc > 0 and abs(error) <= self.config.tolerance * max(self.target_stress_Pa, 1e-12)
        return ServoState(sigma, self.target_stress_Pa, speed, nc, held)

    def update(self, load=None) -> ServoState:
        """Read the wall stress (or take ``load``, see :meth:`measured_stress`) and set the wall
        velocity for the next steps."""
        self.state = self.evaluate(load)
        self.sim.set_body_velocity(self.role, self.state.velocity_m_s * self.axis)
        return self.state

    def stop(self) -> None:
        self.release()
        self.sim.set_body_velocity(self.role, (0.0, 0.0, 0.0))

    # -- the same control loop run by the stepping kernels (no launch per update) --------
    def engage(self, travel_limit_m: float = math.inf) -> ServoState:
        """Set the velocity from the current load, then hand the loop to the stepping kernels:
        they update the velocity every ``update_interval`` steps (the same law, in
        :func:`taichi_cbr.contact.servo_law.servo_wall_speed`) and never move the wall further than
        ``travel_limit_m`` along the axis [m]. A dead weight (``mass_kg``) starts at rest."""
        if self.config.mass_kg is not None:
            self.sim.set_body_velocity(self.role, (0.0, 0.0, 0.0))
            self.state = self.evaluate()
        state = self.state if self.config.mass_kg is not None else self.update()
        self.sim.set_servo(self.role, self.config, travel_limit_m)
        self.engaged = True
        return state

    def release(self) -> None:
        """Stop the kernels' servo (the wall keeps its last velocity)."""
        if self.engaged:
            self.sim.clear_servo()
            self.engaged = False

    def read(self) -> ServoState:
        """State after the kernels' last update (engaged servo only)."""
        out = self.sim.servo_state()
        self.state = ServoState(out["stress_Pa"], self.target_stress_Pa, out["speed_m_s"], out["contacts"],
                                out["held"])
        return self.state

    def travel(self) -> float:
        """Distance the engaged wall has moved along the axis since engage() [m]."""
        return self.sim.servo_state()["travel_m"]

    def peak_stress(self) -> float:
        """Highest stress measured at an update since engage() [Pa]."""
        return self.sim.servo_state()["peak_stress_Pa"]

    def run(self, n_steps: int) -> ServoState:
        """Advance ``n_steps`` steps under servo control (update every ``update_interval``
        steps, inside the stepping kernels); the state after the last update."""
        if not self.engaged:
            self.engage()
        self.sim.run(n_steps)
        return self.read()
