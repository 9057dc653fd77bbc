"""What a virtual CBR test will cost, estimated before anything is allocated.

:func:`estimate_run` gives the number of balls (eq. 11-17 at the preset's scale), the memory,
the time step (the engine's rule: ``dt_safety`` x the critical step of the smallest, stiffest
ball), the number of steps of forming and penetration, and the wall time. :func:`check_run`
refuses what cannot run here and asks for ``yes`` above :data:`CONFIRM_WALL_TIME_S` or
:data:`CONFIRM_MEMORY_FRACTION` of the memory.

The cost figures are measurements on 2 CPU cores (README, "Presets and their cost"): a step
costs about :data:`STEP_OVERHEAD_S` plus :data:`BALL_STEP_S` per ball (fast gradation one,
2711 balls: 2.3e-4 s per step; a bed of 8000 balls: 4.7e-4 s), and the engine holds about
:data:`BYTES_PER_BALL` per ball (ball fields, 24 neighbour slots of 152 bytes, wall-contact
slots) over a fixed :data:`BASE_MEMORY_BYTES` (Python, Taichi, NumPy). The forming time
counts every stage at its longest (settling to ``settle_max_time_s``) and
:data:`COMPACTION_TIME_S` per layer (0.13-0.41 s measured with tiny), so it is an upper
estimate; the figures are good to a factor of about 2.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, replace

import numpy as np

from taichi_cbr.core import catalogue
from taichi_cbr.lab.penetration import MAX_WALL_STEP_FRACTION

STEP_OVERHEAD_S = 1.2e-4
BALL_STEP_S = 4.4e-8
BYTES_PER_BALL = 5000.0
BASE_MEMORY_BYTES = 0.6e9
COMPACTION_TIME_S = 0.3  # simulated seconds per layer for compaction, hold and lift-off
SURCHARGE_AND_APPROACH_S = 0.1  # simulated seconds before the indenter's first contact (upper estimate)
#: a run estimated above this wall time needs an explicit yes (--yes) [s]
CONFIRM_WALL_TIME_S = 3600.0
#: ... or above this fraction of the machine's memory; above all of it, it is refused
CONFIRM_MEMORY_FRACTION = 0.5
#: the fastest penetration accepted, as a multiple of the quasi-static speed of the balls' density
#: (PenetrationConfig.speed_m_s): beyond it the piston's force is mostly the balls' inertia, not the
#: packing's bearing (tiny single-9.5 seed 1, one formed specimen: CBR 3.0 % at the default 6 mm/s,
#: 225 % at 3000 mm/s, inertial number 0.15; docs/validation.md, "Penetration speed")
MAX_SPEED_FACTOR = 10.0
MAX_BALLS = 2**31 - 1  # the engine indexes balls with 32-bit integers
#: cost of a step of each contact model relative to the linear one, from the catalogue's laws
#: (taichi_cbr.core.catalogue.model_cost; docs/performance.md, "What the physics options cost")
MODEL_STEP_COST = {name: catalogue.model_cost(name) for name in catalogue.contact_models()}


def model_step_cost(name: str) -> float:
    """Cost of a step of contact model ``name`` relative to the linear one (the catalogue's)."""
    return catalogue.model_cost(name)


class RunRefused(ValueError):
    """A run that cannot be done here, or needs ``yes``; the message has the figures."""


@dataclass(frozen=True)
class RunEstimate:
    """``dt_s``: the time step of the penetration (the run's contact model); ``forming_dt_s``: that
    of the forming (``FormingProtocol.forming_contact_model``'s, else the same);
    ``segment_speeds_m_s``: (label, speed [m/s]) of the segments with a speed of their own."""

    n_balls: int
    memory_bytes: float
    dt_s: float
    r_min_m: float
    forming_steps: int
    penetration_steps: int
    wall_time_s: float
    speed_m_s: float
    forming_dt_s: float | None = None
    quasi_static_speed_m_s: float | None = None
    segment_speeds_m_s: tuple = ()

    @property
    def steps(self) -> int:
        return self.forming_steps + self.penetration_steps

    @property
    def indenter_step_m(self) -> float:
        """How far the indenter moves per step at the penetration speed [m]."""
        return self.speed_m_s * self.dt_s

    def to_dict(self) -> dict:
        d = asdict(self)
        d["steps"] = self.steps
        return d

    def summary(self) -> str:
        return (f"estimate: {self.n_balls:,} balls, {_bytes(self.memory_bytes)} of memory, time step {self.dt_s:.3g} s, "
                f"{self.forming_steps:,} forming + {self.penetration_steps:,} penetration steps, "
                f"about {_duration(self.wall_time_s)} of wall time on 2 cores")


def _bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "forever"
    for unit, size in (("years", 3.15e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


def machine_memory_bytes() -> float | None:
    """Physical memory of this machine [bytes], None where the system does not say."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _critical_step(params, mass, inertia, kn, ks, radius, damping_ratio: float) -> float:
    """The engine's critical step (Simulation.critical_timestep: the contact model's rule) for
    balls with these arrays, without allocating the model's Taichi fields (no ti.init here)."""
    from taichi_cbr.contact import critical_timestep

    return critical_timestep(params.contact_model, params.contact_parameters(), mass, inertia, kn, ks, radius,
                             damping_ratio)


def _cost(n: int, forming_s: float, penetration_s: float, dt: float, speed: float, r_min: float,
          forming_dt: float | None = None, forming_cost: float = 1.0, penetration_cost: float = 1.0,
          quasi_static_speed: float | None = None) -> RunEstimate:
    forming_dt = dt if forming_dt is None else forming_dt
    forming_steps = int(math.ceil(forming_s / forming_dt))
    penetration_steps = int(math.ceil(penetration_s / dt))
    step = STEP_OVERHEAD_S + BALL_STEP_S * n
    wall = forming_steps * step * forming_cost + penetration_steps * step * penetration_cost
    return RunEstimate(int(n), BASE_MEMORY_BYTES + BYTES_PER_BALL * n, dt, r_min, forming_steps, penetration_steps,
                       wall, speed, forming_dt, quasi_static_speed)


def _penetration_time_s(penetration, speed: float) -> float:
    """Simulated time of the penetration stage [s]: surcharge and approach, the push, its hold and
    the segments after it (taichi_cbr.lab.segments.segment_time_s, each at its nominal travel)."""
    from taichi_cbr.lab.segments import segment_time_s

    total = SURCHARGE_AND_APPROACH_S + penetration.max_depth_mm * 1e-3 / speed + penetration.hold_time_s
    depth = penetration.max_depth_mm
    for seg in penetration.segments:
        total += segment_time_s(seg, speed * 1e3, depth)
        if seg.depth_mm is not None:
            depth = seg.depth_mm
    return total


def estimate_run(spec, protocol, params, penetration) -> RunEstimate:
    """Cost of forming ``spec`` with ``protocol`` and ``params`` and penetrating it with
    ``penetration`` (a PenetrationConfig); pure arithmetic, nothing allocated per ball."""
    from taichi_cbr.lab.gradation import particle_counts
    from taichi_cbr.lab.specimen import scaled_spec

    sspec = scaled_spec(spec, protocol)
    n = int(sum(particle_counts(sspec)))
    classes = sspec.size_classes(stiffness=params.ball_stiffness_N_per_m, friction=params.ball_friction)
    rho = params.density_kg_m3 * protocol.density_scaling
    r = np.array([c.r_min_m for c in classes])
    kn = np.array([c.kn_N_per_m for c in classes])
    mass = rho * 4.0 / 3.0 * math.pi * r**3
    cfg = protocol.engine_config()
    forming_params = params if protocol.forming_contact_model in (None, params.contact_model) else \
        params.with_values({"contact_model": protocol.forming_contact_model})
    dt, forming_dt = (cfg.dt_safety * _critical_step(p, mass, 0.4 * mass * r**2, kn, kn * params.ball_shear_ratio, r,
                                                     cfg.normal_damping_ratio) for p in (params, forming_params))
    layer = protocol.settle_max_time_s + COMPACTION_TIME_S
    if protocol.vibration_cycles:
        layer += 2.0 * protocol.vibration_cycles / protocol.vibration_frequency_hz + protocol.settle_max_time_s
    speed = penetration.speed_for_density(rho)
    return _with_segment_speeds(penetration, _cost(n, 3.0 * layer, _penetration_time_s(penetration, speed), dt, speed, float(r.min()), forming_dt,
                 model_step_cost(forming_params.contact_model), model_step_cost(params.contact_model),
                 replace(penetration, speed_m_s=None).speed_for_density(rho)))


def estimate_penetration(snapshot: dict, protocol, penetration, params, ball_stiffness_N_per_m=None,
                         shear_ratio: float = 1.0) -> RunEstimate:
    """Cost of penetrating a formed specimen (a checkpoint's snapshot) with ``penetration`` and the
    contact model of ``params``; ``ball_stiffness_N_per_m``: one stiffness given for every ball
    (None: the snapshot's)."""
    mass = np.asarray(snapshot["ball_mass"], dtype=float)
    radius = np.asarray(snapshot["ball_radius"], dtype=float)
    kn, ks = np.asarray(snapshot["ball_kn"], dtype=float), np.asarray(snapshot["ball_ks"], dtype=float)
    if isinstance(ball_stiffness_N_per_m, (int, float)):
        kn = np.full_like(kn, float(ball_stiffness_N_per_m))
        ks = kn * shear_ratio
    cfg = protocol.engine_config()
    dt = cfg.dt_safety * _critical_step(params, mass, snapshot["ball_inertia"], kn, ks, radius, cfg.normal_damping_ratio)
    rho = float(np.mean(mass / (4.0 / 3.0 * math.pi * (radius * radius * radius))))
    speed = penetration.speed_for_density(rho)
    return _with_segment_speeds(penetration, _cost(
        len(radius), 0.0, _penetration_time_s(penetration, speed), dt, speed, float(radius.min()),
        penetration_cost=model_step_cost(params.contact_model),
        quasi_static_speed=replace(penetration, speed_m_s=None).speed_for_density(rho)))


def _with_segment_speeds(penetration, est: RunEstimate) -> RunEstimate:
    """``est`` with the speeds of the segments that have their own (checked by :func:`check_run`)."""
    speeds = tuple((seg.label, seg.speed_mm_s * 1e-3) for seg in penetration.segments if seg.speed_mm_s is not None)
    return replace(est, segment_speeds_m_s=speeds)


def check_run(est: RunEstimate, *, yes: bool = False, memory_bytes: float | None = None) -> None:
    """Refuse a run that cannot be done on this machine, or that needs ``yes`` and has none.

    Raises :class:`RunRefused` naming the figures: more than :data:`MAX_BALLS` balls or more
    memory than the machine has (always refused); an indenter moving more than
    :data:`MAX_WALL_STEP_FRACTION` of the smallest radius per step (always refused);
    more than :data:`CONFIRM_WALL_TIME_S` or :data:`CONFIRM_MEMORY_FRACTION` of the memory
    without ``yes``.
    """
    memory = machine_memory_bytes() if memory_bytes is None else memory_bytes
    if est.n_balls > MAX_BALLS or (memory is not None and est.memory_bytes > memory):
        have = f"this machine has {_bytes(memory)}" if memory is not None else "the engine holds at most 2^31 balls"
        raise RunRefused(f"cannot run here: {est.summary()}; {have}. Choose coarser sizes (the finest sieve sets "
                         f"the count), a higher --porosity or a smaller preset")
    step_limit = MAX_WALL_STEP_FRACTION * est.r_min_m
    jump_fastest = step_limit / est.dt_s
    rate_fastest = MAX_SPEED_FACTOR * est.quasi_static_speed_m_s if est.quasi_static_speed_m_s else math.inf
    allowed = f"the allowed range is (0, {min(jump_fastest, rate_fastest) * 1e3:.4g}] mm/s here"
    if est.indenter_step_m > step_limit:
        raise RunRefused(f"--speed {est.speed_m_s * 1e3:.4g} mm/s moves the indenter {est.indenter_step_m * 1e6:.3g} um "
                         f"per time step ({est.dt_s:.3g} s), more than {MAX_WALL_STEP_FRACTION:.1%} of the smallest "
                         f"ball radius ({est.r_min_m * 1e3:.3g} mm): {allowed}")
    if est.speed_m_s > rate_fastest * (1 + 1e-9):
        raise RunRefused(f"--speed {est.speed_m_s * 1e3:.4g} mm/s is {est.speed_m_s / est.quasi_static_speed_m_s:.0f} x "
                         f"the quasi-static {est.quasi_static_speed_m_s * 1e3:.3g} mm/s of these balls "
                         f"(more than {MAX_SPEED_FACTOR:g} x): the piston's force would be mostly the balls' inertia, "
                         f"not the packing's bearing; {allowed}")
    for label, speed in est.segment_speeds_m_s:  # the same limits for a segment's own speed
        if speed * est.dt_s > step_limit or speed > rate_fastest * (1 + 1e-9):
            raise RunRefused(f"--segment {label}: {speed * 1e3:.4g} mm/s is beyond the fastest piston speed of this "
                             f"run (a step limit of {MAX_WALL_STEP_FRACTION:.1%} of the smallest ball radius and "
                             f"{MAX_SPEED_FACTOR:g} x the quasi-static speed): {allowed}")
    big_memory = memory is not None and est.memory_bytes > CONFIRM_MEMORY_FRACTION * memory
    if not yes and (est.wall_time_s > CONFIRM_WALL_TIME_S or big_memory):
        why = []
        if est.wall_time_s > CONFIRM_WALL_TIME_S:
            why.append(f"more than {_duration(CONFIRM_WALL_TIME_S)} of wall time")
        if big_memory:
            why.append(f"more than {CONFIRM_MEMORY_FRACTION:.0%} of this machine's {_bytes(memory)}")
        raise RunRefused(f"{est.summary()}: {' and '.join(why)}; give --yes to run it anyway")
