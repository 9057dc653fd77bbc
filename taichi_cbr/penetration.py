"""Stage 2: the CBR penetration test on a formed specimen (paper 3.4, design.md section 1).

An annular surcharge plate (outer D 150 mm, hole D 52 mm, 36 segments) is put on the
specimen and held by the servo at the stress of its 5 kg of load blocks (49.05 N on
0.01555 m^2 = 3.15 kPa). A closed-cylinder indenter (D 50 mm, H 50 mm) is lowered onto the
centre, and from its first contact with the specimen it is pushed at constant speed to 8 mm
penetration. The force the balls exert on it is recorded every step.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import walls
from .progress import Progress
from .servo import ServoConfig, StressServo

G = 9.81
SURCHARGE_CHECK_UPDATES = 10  # servo updates between the host's checks of the surcharge ring (a held state is caught sooner)
APPROACH_CHUNK_STEPS = 100  # steps per launch while the indenter approaches (its load recorded at every step)


@dataclass(frozen=True)
class PenetrationConfig:
    """Settings of the penetration stage (lengths in m, speeds in m/s, mass in kg).

    speed_m_s: constant indenter speed once it touches the specimen (default 0.05 m/s). It is
        NOT quasi-static for the built-in presets: measured on gradation one (fast preset, seed
        1) the force at 5 mm was 0.229, 0.122, 0.069 and 0.054 kN at 50, 25, 12.5 and 6.25 mm/s
        (inertial number 7.8e-3 to 2.0e-3), and on the tiny preset half the speed gave 3 to 6
        times less force; slow speeds also let the mass-scaled specimens creep under the
        indenter. The inertial number is reported with a warning above 1e-3. The paper's
        2 mm/min (3.3e-5 m/s) is accepted but costs ~1500 times more steps.
    approach_speed_m_s: speed while the indenter approaches the surface.
    scale: diameter scale of the mould (the forming preset's diameter_scale); the surcharge ring's
        outer diameter follows it, the hole and the 50 mm indenter keep their size.
    record_interval_steps: steps between force records (1 = every step).
    diagnostics_interval_steps: steps between the costlier columns of the per-step table
        (kinetic energy, contact count, unbalanced-force ratio; NaN in the rows between); also
        the steps run per stepping launch (forces are recorded at every step inside it).
        Measured on 2 cores: with 100, the host's work between launches made each step 1.4x
        slower (the stepping threads restart late after the host has been busy).
    observe_interval_steps: steps between calls of the observer during the penetration (the
        observer itself decides whether a frame is due, by simulated time).
    """

    surcharge_mass_kg: float = 5.0
    surcharge_outer_diameter_m: float = 0.150
    surcharge_hole_diameter_m: float = 0.052
    surcharge_segments: int = 36
    indenter_diameter_m: float = 0.050
    indenter_height_m: float = 0.050
    indenter_resolution: int = 36
    speed_m_s: float = 0.05
    approach_speed_m_s: float = 0.05
    max_depth_mm: float = 8.0
    surcharge_settle_time_s: float = 0.01
    servo_update_steps: int = 10
    record_interval_steps: int = 1
    scale: float = 1.0
    diagnostics_interval_steps: int = 1000
    observe_interval_steps: int = 100

    def __post_init__(self):
        for name in ("surcharge_outer_diameter_m", "surcharge_hole_diameter_m", "indenter_diameter_m",
                     "indenter_height_m", "speed_m_s", "approach_speed_m_s", "max_depth_mm", "scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.surcharge_mass_kg < 0:
            raise ValueError(f"surcharge_mass_kg must be >= 0 kg, got {self.surcharge_mass_kg}")
        if self.surcharge_hole_diameter_m >= self.surcharge_outer_diameter_m:
            raise ValueError("surcharge_hole_diameter_m must be smaller than surcharge_outer_diameter_m")
        if self.surcharge_hole_diameter_m >= self.surcharge_outer_diameter_m * self.scale:
            raise ValueError("the surcharge hole must be smaller than the (scaled) mould")
        if self.indenter_diameter_m >= self.surcharge_hole_diameter_m:
            raise ValueError("indenter_diameter_m must be smaller than the surcharge hole")
        if self.max_depth_mm < 5.0:
            raise ValueError(f"max_depth_mm must be >= 5 mm (the CBR needs the 5 mm point), got {self.max_depth_mm}")
        if int(self.record_interval_steps) < 1:
            raise ValueError("record_interval_steps must be >= 1")
        for name in ("diagnostics_interval_steps", "observe_interval_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1")

    @property
    def surcharge_area_m2(self) -> float:
        """Nominal area of the surcharge ring (paper: 0.01555 m^2 at full scale)."""
        return math.pi / 4.0 * ((self.surcharge_outer_diameter_m * self.scale) ** 2 - self.surcharge_hole_diameter_m ** 2)

    @property
    def surcharge_stress_Pa(self) -> float:
        """Stress of the load blocks on the ring: m g / A (paper: 3.15 kPa)."""
        return self.surcharge_mass_kg * G / (math.pi / 4.0 * (self.surcharge_outer_diameter_m ** 2
                                                              - self.surcharge_hole_diameter_m ** 2))


@dataclass
class PenetrationResult:
    depth_mm: np.ndarray
    force_kN: np.ndarray
    time_s: np.ndarray
    surcharge_stress_Pa: np.ndarray
    contact_height_m: float
    speed_m_s: float
    inertial_number: float
    sim_time_s: float
    wall_time_s: float
    steps: int
    stages: list = field(default_factory=list)
    # per-step record, one array per column (names with units, see taichi_cbr.export.STEP_COLUMNS)
    table: dict = field(default_factory=dict)

    def summary(self) -> dict:
        d = asdict(self)
        for key in ("depth_mm", "force_kN", "time_s", "surcharge_stress_Pa", "table"):
            d.pop(key)
        d["records"] = int(len(self.depth_mm))
        d["mean_surcharge_stress_Pa"] = float(np.mean(self.surcharge_stress_Pa)) if len(self.surcharge_stress_Pa) else 0.0
        return d


def force_at_depth(depth_mm: np.ndarray, force_kN: np.ndarray, at_mm: float, window_mm: float = 0.1) -> float:
    """Mean force in a window around ``at_mm`` [kN] (smooths the per-step record)."""
    sel = np.abs(depth_mm - at_mm) <= window_mm / 2
    if not np.any(sel):
        return float(np.interp(at_mm, depth_mm, force_kN))
    return float(np.mean(force_kN[sel]))


def binned_curve(depth_mm: np.ndarray, force_kN: np.ndarray, step_mm: float = 0.02):
    """Average the per-step record in bins of ``step_mm``; returns (depth_mm, force_kN) from (0, 0)."""
    edges = np.arange(0.0, float(depth_mm.max()) + step_mm, step_mm)
    idx = np.digitize(depth_mm, edges) - 1
    d, f = [0.0], [0.0]
    for k in range(len(edges) - 1):
        sel = idx == k
        if np.any(sel):
            d.append(float(np.mean(depth_mm[sel])))
            f.append(max(float(np.mean(force_kN[sel])), 0.0))
    d = np.asarray(d)
    f = np.asarray(f)
    keep = np.concatenate([[True], np.diff(d) > 0])
    return d[keep], f[keep]


def particle_density(sim) -> float:
    """Mean particle density of the balls of ``sim`` [kg/m^3] (mass-scaled where the preset scales)."""
    r = sim.radii()
    return float(np.mean(sim._field("mass") / (4.0 / 3.0 * math.pi * r**3)))


def _highest_top(sim, r_min: float, r_max: float) -> float:
    pos = sim.positions()
    rad = sim.radii()
    rxy = np.hypot(pos[:, 0], pos[:, 1])
    sel = (rxy + rad >= r_min) & (rxy - rad <= r_max)
    return float(np.max(pos[sel, 2] + rad[sel])) if np.any(sel) else float(np.max(pos[:, 2] + rad))


def run_penetration(sim, config: PenetrationConfig, *, mould_radius_m: float, wall_params: dict,
                    observer=None, progress: bool = True) -> PenetrationResult:
    """Surcharge + indenter penetration on the specimen held by ``sim``."""
    t_wall = time.perf_counter()
    t_sim0 = sim.time_s
    bar = Progress(progress)
    s = config.scale
    ro = min(config.surcharge_outer_diameter_m * s / 2.0, mould_radius_m - 5e-4)
    ri = config.surcharge_hole_diameter_m / 2.0
    rind = config.indenter_diameter_m / 2.0
    stages = []

    def observe(stage, caption):
        if observer is not None:
            observer.observe(stage, sim.time_s, sim.snapshot, caption, movie="penetration")

    # surcharge ring, held by the servo at m g / A
    z_ring = _highest_top(sim, ri, ro) + 5e-4
    sim.add_wall_body("surcharge", walls.annulus(ro, ri, z_ring, config.surcharge_segments), **wall_params)
    servo = StressServo(sim, "surcharge", ServoConfig(
        target_stress_Pa=config.surcharge_stress_Pa, area_m2=config.surcharge_area_m2, alpha=0.5,
        tolerance=0.1, max_speed_m_s=0.05, update_interval=config.servo_update_steps))
    t0 = sim.time_s
    max_wait = max(5.0 * config.surcharge_settle_time_s, 0.05)
    bar.stage("surcharge", max_wait)
    servo.engage()
    while True:
        st = servo.run(config.servo_update_steps * SURCHARGE_CHECK_UPDATES)
        bar.advance_to(sim.time_s - t0)
        held_long = st.held and sim.time_s - t0 >= config.surcharge_settle_time_s
        if held_long or sim.time_s - t0 >= max_wait:
            break
    stages.append({"stage": "surcharge", "sim_time_s": sim.time_s - t0, "stress_Pa": st.measured_stress_Pa,
                   "held": bool(st.held)})
    observe("surcharge", f"surcharge · {st.measured_stress_Pa / 1e3:.2f} kPa")

    # indenter: approach, then constant speed from first contact
    z_ind = _highest_top(sim, 0.0, rind) + 5e-4
    sim.add_wall_body("indenter", walls.closed_cylinder(rind, z_ind, config.indenter_height_m,
                                                        config.indenter_resolution), **wall_params)
    dt = sim.dt
    va, v = config.approach_speed_m_s, config.speed_m_s
    update_every = int(config.servo_update_steps)
    rec = int(config.record_interval_steps)
    depth, force, times, surcharge = [], [], [], []
    extra = {"surcharge_stress_kPa": [], "servo_velocity_mm_s": [], "servo_held": [], "kinetic_energy_J": [],
             "contact_count": [], "unbalanced_force_ratio": []}
    track = {"z": z_ind, "contact_z": None, "servo_steps": 0, "sv": servo.state, "done": 0, "recorded": 0}

    def take(loads, speed, n_total):
        """Per-step records after first contact: depth, force, the surcharge servo's states
        re-evaluated on the host from the recorded ring loads (the kernels ran the servo)."""
        t_end = sim.time_s
        for j, (step_load, surcharge_load) in enumerate(loads):
            track["done"] += 1
            track["servo_steps"] += 1
            track["z"] -= speed * dt
            if track["servo_steps"] % update_every == 0:
                track["sv"] = servo.evaluate(surcharge_load)
                surcharge.append(track["sv"].measured_stress_Pa)
            if track["done"] % rec and track["done"] < n_total:
                continue
            sv = track["sv"]
            depth.append((track["contact_z"] - track["z"]) * 1e3)
            force.append(step_load[2] / 1e3)
            times.append(t_end - (len(loads) - 1 - j) * dt)  # the engine's clock at that step
            extra["surcharge_stress_kPa"].append(sv.measured_stress_Pa / 1e3)
            extra["servo_velocity_mm_s"].append(sv.velocity_m_s * 1e3)
            extra["servo_held"].append(int(sv.held))
            for key in ("kinetic_energy_J", "contact_count", "unbalanced_force_ratio"):
                extra[key].append(math.nan)
            track["recorded"] = track["done"]

    # approach in launches of APPROACH_CHUNK_STEPS steps, loads recorded at every step: the
    # depth counts from the first step with an indenter contact; the rest of that launch (at
    # most APPROACH_CHUNK_STEPS - 1 steps at the approach speed) opens the curve
    sim.set_body_velocity("indenter", (0.0, 0.0, -va))
    t0 = sim.time_s
    bar.stage("indenter approach", None)
    while True:
        loads = sim.run_recording(APPROACH_CHUNK_STEPS, "indenter", "surcharge")
        touching = np.flatnonzero(loads[:, 0, 3] > 0)
        if touching.size:
            first = int(touching[0])
            track["z"] -= va * dt * (first + 1)
            track["contact_z"] = track["z"]
            tail = loads[first + 1:]
            break
        track["z"] -= va * dt * APPROACH_CHUNK_STEPS
        if z_ind - track["z"] > 0.05:
            raise RuntimeError("the indenter found no specimen surface within 50 mm")
    contact_z = track["contact_z"]
    stages.append({"stage": "approach", "sim_time_s": sim.time_s - t0 - len(tail) * dt})
    track["servo_steps"] = sim.servo_state()["steps"] - len(tail)  # the kernels' servo steps at first contact
    tail_depth = len(tail) * va * dt
    n_steps = len(tail) + int(math.ceil(max(config.max_depth_mm * 1e-3 - tail_depth, 0.0) / (v * dt)))
    take(tail, va, n_steps)

    # penetration at constant speed
    sim.set_body_velocity("indenter", (0.0, 0.0, -v))
    bar.stage(f"penetration at {v * 1000:.3g} mm/s", n_steps * dt)
    t0 = sim.time_s
    diag_every, observe_every = int(config.diagnostics_interval_steps), int(config.observe_interval_steps)
    while track["done"] < n_steps:
        done = track["done"]
        k = min(diag_every - done % diag_every, n_steps - done)  # one launch per diagnostics interval
        take(sim.run_recording(k, "indenter", "surcharge"), v, n_steps)
        done = track["done"]
        if done % diag_every == 0 and track["recorded"] == done:  # diagnostics of the state after this step
            extra["kinetic_energy_J"][-1] = sim.kinetic_energy()
            extra["contact_count"][-1] = sim.contact_count()
            extra["unbalanced_force_ratio"][-1] = sim.unbalanced_force_ratio()
        if done % 2000 < k:
            bar.advance_to(sim.time_s - t0, depth_mm=f"{depth[-1]:.2f}", force_kN=f"{force[-1]:.3f}")
        if done % observe_every < k:
            observe("penetration", f"penetration · depth {depth[-1]:.2f} mm · F = {force[-1]:.2f} kN")
    bar.close()
    servo.stop()
    sim.set_body_velocity("indenter", (0.0, 0.0, 0.0))
    depth_a, force_a = np.asarray(depth), np.asarray(force)
    stages.append({"stage": "penetration", "sim_time_s": sim.time_s - t0 + len(tail) * dt})
    # inertial number I = (v / (D/2)) d_mean sqrt(rho / p) at 5 mm
    snap_r = sim.radii()
    rho = particle_density(sim)
    p5 = max(force_at_depth(depth_a, force_a, 5.0), 1e-9) * 1e3 / (math.pi * rind**2)
    inertial = (v / rind) * 2.0 * float(np.mean(snap_r)) * math.sqrt(rho / p5)
    table = {"time_s": np.asarray(times), "depth_mm": depth_a, "force_kN": force_a,
             **{key: np.asarray(val, dtype=np.int32 if key == "servo_held" else np.float64)
                for key, val in extra.items()}}
    return PenetrationResult(depth_a, force_a, np.asarray(times), np.asarray(surcharge), contact_z, v, inertial,
                             sim.time_s - t_sim0, time.perf_counter() - t_wall, track["done"], stages, table)
