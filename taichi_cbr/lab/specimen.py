"""Stage 1: the virtual specimen (paper 3.1-3.3).

Gradation -> particle counts (eq. 11-17) -> three layers, each generated at random in its
zone of the mould, settled under gravity, vibrated (5 Hz; 5 cm/s in z with 1 cm/s in x,
then in y), compacted by a plate to its target height (40, 80, 120 mm), and released by
lifting the plate slowly until it no longer touches.

Two compaction modes (``FormingProtocol.compaction``, :data:`COMPACTION_MODES`):

* ``"stress"``: a servo-controlled plate with the stress capped at the lab's 15 kN on
  150 mm (0.85 MPa); it never goes below the target height and the forming fails when it
  stalls at the cap above the target (beyond the height tolerance).
* ``"height"``: the plate is driven at constant speed to the target height, whatever the
  stress (paper 3.2.2: "until the particles are pressed to the specified height"); the
  stress on it is recorded at every step (peak and end of hold), with no cap.

``FormingProtocol.forming_friction`` gives the balls another friction while the layers are
generated, settled, vibrated and compacted (lubricated genesis: a low friction gives a
denser packing, as the frictionless or low-friction generation of PFC samples, Itasca,
and the radius expansion with friction decrease, REFD, of Yade's triaxial scripts); the
run's ball friction (``MicroParameters.ball_friction``) is put back on every ball at the
end of forming, before the specimen is saved and before any surcharge.
``FormingProtocol.forming_contact_model`` forms the layers with another contact model (e.g.
lubricated linear spheres, cheaper per step and with a longer stable step than the rolling
model); at the end of forming the specimen is carried over, positions, velocities and shear
forces kept, into a simulation of the run's contact model.

``form_specimen(spec, protocol, params, seed)`` returns the :class:`Simulation` holding the
formed specimen and a :class:`FormingResult`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from taichi_cbr.core.declarations import check_declared, declared
from taichi_cbr.lab import walls
from taichi_cbr.io.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.portable_math import round_scalar_to_grid
from taichi_cbr.engine.quantities import packing_state
from taichi_cbr.io.files import json_default
from taichi_cbr.lab.gradation import DEFAULT_POROSITY, SpecimenSpec, layer_split, particle_counts, sample_radii
from taichi_cbr.lab.params import CONTACT_MODEL_NAMES, GRAVITY_M_S2, MicroParameters
from taichi_cbr.lab.placement import place_random_nonoverlapping
from taichi_cbr.io.progress import Progress
from taichi_cbr.engine.servo import ServoConfig, StressServo

LAB_COMPACTION_STRESS_PA = 15e3 / (math.pi * 0.075**2)  # 15 kN on the 150 mm face, paper 4.1.2
PAPER_MOULD_HEIGHT_M = 0.194  # paper 3.1 (1.6 x the 120 mm specimen, rounded up by the authors)
# servo updates between the host's checks of a compacting plate (measured, fast preset layer 1
# on 2 cores: 10 made the compaction 2.1x slower than 50, the stepping threads restarting late
# after each check)
COMPACTION_CHECK_UPDATES = 50
LIFT_CHUNK_STEPS = 100  # steps per launch while the plate is lifted off (loads recorded at every step)
# FormingProtocol.compaction: "stress" (servo, stress capped) or "height" (plate driven to the height)
COMPACTION_MODES = ("stress", "height")
# Lower-layer jams: a lower layer (1 or 2) whose plate jams at the stress cap above its target height is accepted as
# long as it stays below the next layer's target (minus the height tolerance): the next layer is
# compacted onto it and presses it further, and only the last layer must reach the specimen height.
# Measured (fast, lubricated forming without vibration, 2026-12-20): layer 1 jams 2.0-2.9 mm above
# its 40 mm on every specimen (gradation one seeds 1-3 at 41.9-42.2 mm, within a ball radius;
# single-4.75 seeds 1-3 and gradation two seed 2 at 42.5-42.9 mm, just beyond it), while layers 2
# and 3 reach 80 and 120 mm; gradation one formed to porosity 0.368 with and without vibration.
# Top-up: the number of balls of a layer follows from the target porosity (eq. 17), but how
# densely a seed's balls pack varies; a layer whose surface ends short of its target with the
# plate touching nothing gets more balls of the same classes, in the layer's proportions, for the
# missing height (_Former.top_up; as a lab adds material to a short layer), is settled and
# compacted again. Measured (tiny, frictional, 2026-12-20, benchmarks/forming_seeds.py,
# seeds 1-10): 74 of 80 formings succeeded without it; all six failures were layer 3 ending
# 2.5-11 mm short ("too few balls"). The balls added are recorded (LayerResult.top_up_balls).


class FormingError(RuntimeError):
    """The specimen cannot be formed as asked (placement, or the compaction stalls)."""


class ShortLayerError(FormingError):
    """A layer's surface ended below its target height with the plate touching nothing: too few balls."""

    def __init__(self, message: str, surface_m: float, target_m: float):
        super().__init__(message)
        self.surface_m, self.target_m = surface_m, target_m


@dataclass(frozen=True)
class FormingProtocol:
    """How a specimen is formed; presets in :data:`PRESETS`. Times in s, speeds in m/s.

    diameter_scale / height_scale: geometric scale of the mould and specimen diameter and
        height (particles keep their size); 1 = the paper.
    mould_resolution: facets around the mould side wall (2 triangles each).
    mould_height_factor: mould height / specimen height (paper: 194 / 120).
    generation_tops: top of each layer's generation zone as a fraction of the mould height.
    settle_max_time_s / settle_speed_m_s: gravity stage ends when the fastest ball is slower
        than settle_speed_m_s, or after settle_max_time_s.
    vibration_*: sinusoidal velocity of mould and base; cycles per direction (x, then y).
    compaction: how the plate compacts each layer, one of :data:`COMPACTION_MODES`:
        "stress" (servo up to compaction_stress_cap_Pa, default) or "height" (driven to the
        target height at compaction_speed_m_s, the stress recorded, no cap).
    compaction_stress_cap_Pa: the servo's stress limit (lab: 15 kN on the 150 mm face);
        "stress" mode only.
    compaction_speed_m_s: fastest plate speed ("height": the constant drive speed);
        hold_time_s: time held at the target height;
    stall_time_s: compaction fails when the plate sits at the stress cap this long without
        progress; lift_speed_m_s: speed at which the plate is lifted off.
    forming_friction: ball friction coefficient [-] (>= 0) while the layers are formed,
        restored to the run's ball friction at the end of forming; None = the run's ball
        friction throughout.
    forming_contact_model: contact model of the balls while the layers are formed (one of
        taichi_cbr.contact's models), the run's model put in at the end of forming; None = the
        run's model throughout.
    density_scaling: multiplies the particle density (mass scaling, larger stable time step,
        quasi-static stages only; 1 = none).
    servo_update_steps: steps between servo velocity updates.
    dt_safety: time step as a fraction of the critical estimate, (0, 1] (see PRESET_DT_SAFETY).
    height_tolerance_m: the last layer counts as formed when the plate jams at most this far
        above the specimen height, or the surface lies at most this far below it [m]; None =
        the smallest ball radius of the specimen ("within a ball radius"). A lower layer that
        jams higher at the stress cap is accepted where it leaves room for the next layer's
        target (see "Lower-layer jams" above): the next layer is compacted onto it and presses it further.
    top_up_rounds: a layer whose surface ends more than the height tolerance below its target
        (too few balls for this seed's packing) is topped up this many times at most (see "Top-up"
        above); 0: such a layer fails with FormingError, as asking for too few balls did.
    verlet_skin_fraction: the neighbour list's skin in smallest radii (cost only: results do
        not depend on it). Measured: 1.0 forms a tiny specimen 1.3-1.4x faster than 0.3 (a third of
        the rebuilds), while with fast the larger lists cost more than the rebuilds they save.
    """

    name: str = "custom"
    diameter_scale: float = 1.0
    height_scale: float = 1.0
    mould_resolution: int = 48
    mould_height_factor: float = PAPER_MOULD_HEIGHT_M / 0.12
    generation_tops: tuple[float, float, float] = (0.5, 0.75, 1.0)
    placement_tries: int = 2000
    settle_max_time_s: float = 0.4
    settle_min_time_s: float = 0.05
    settle_speed_m_s: float = 0.02
    vibration_frequency_hz: float = 5.0
    vibration_vertical_m_s: float = 0.05
    vibration_lateral_m_s: float = 0.01
    vibration_cycles: int = 2
    compaction_stress_cap_Pa: float = LAB_COMPACTION_STRESS_PA
    compaction_speed_m_s: float = 0.1
    servo_alpha: float = 0.5
    hold_time_s: float = 0.01
    stall_time_s: float = 0.03
    lift_speed_m_s: float = 0.02
    density_scaling: float = 1.0
    dt_safety: float = 0.3
    local_damping: float = 0.7
    servo_update_steps: int = 10
    height_tolerance_m: float | None = None
    verlet_skin_fraction: float = 0.3
    top_up_rounds: int = 8
    # declared (taichi_cbr.core.declarations) but not registered in taichi_cbr.lab.registry: --set, sweeps
    # and calibration route only the micro and contact groups so far
    compaction: str = declared("stress", unit="", stage="forming", choices=COMPACTION_MODES,
                               doc="layer compaction: stress (servo capped at compaction_stress_cap_Pa) or height "
                                   "(plate driven to the target height, stress recorded, no cap)")
    forming_friction: float | None = declared(
        None, unit="-", stage="forming", low=0.0, high=10.0, optional=True,
        doc="ball friction while the layers are formed, the run's ball friction restored at the end of forming; "
            "None: the run's ball friction throughout")
    forming_contact_model: str | None = declared(
        None, unit="", stage="forming", choices=CONTACT_MODEL_NAMES, optional=True,
        doc="contact model while the layers are formed, the run's model put in at the end of forming; "
            "None: the run's model throughout")

    def __post_init__(self):
        check_declared(self)
        def positive(name):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")

        if self.height_tolerance_m is not None and not self.height_tolerance_m >= 0:
            raise ValueError(f"height_tolerance_m must be >= 0 m, got {self.height_tolerance_m!r}")
        for name in ("diameter_scale", "height_scale", "mould_height_factor", "settle_max_time_s", "settle_speed_m_s",
                     "vibration_frequency_hz", "compaction_stress_cap_Pa", "compaction_speed_m_s", "hold_time_s",
                     "stall_time_s", "lift_speed_m_s", "density_scaling", "dt_safety", "verlet_skin_fraction"):
            positive(name)
        if self.mould_height_factor <= 1.0:
            raise ValueError(f"mould_height_factor must be > 1, got {self.mould_height_factor}")
        tops = self.generation_tops
        if len(tops) != 3 or not (0 < tops[0] < tops[1] < tops[2] <= 1):
            raise ValueError(f"generation_tops must be 3 increasing fractions of the mould height in (0, 1], got {tops}")
        for name in ("vibration_cycles", "top_up_rounds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if not 0 < self.servo_alpha < 1:
            raise ValueError(f"servo_alpha must be in (0, 1), got {self.servo_alpha}")
        if not 0 <= self.local_damping < 1:
            raise ValueError(f"local_damping must be in [0, 1), got {self.local_damping}")
        if not self.dt_safety <= 1:
            raise ValueError(f"dt_safety must be in (0, 1], got {self.dt_safety}")

    def engine_config(self, params=None) -> EngineConfig:
        """Engine settings of this protocol (also for penetrating a specimen it formed), with the
        contact model of ``params`` (a :class:`~taichi_cbr.lab.params.MicroParameters`; None: linear)."""
        model = dict(contact_model=params.contact_model, contact_parameters=params.contact_parameters()) \
            if params is not None else {}
        return EngineConfig(local_damping=self.local_damping, dt_safety=self.dt_safety,
                            gravity_m_s2=(0.0, 0.0, -GRAVITY_M_S2), neighbours_per_ball=24,
                            skin_fraction=self.verlet_skin_fraction, **model)


# Time step of the paper and fast presets as a fraction of the engine's critical estimate
# (Simulation.critical_timestep, itself ~0.6 x the stable limit of one contact). Measured on a formed
# gradation-one specimen pressed to 0.85 MPa, local damping off: 0.05 s of motion at 0.3, 0.5, 0.7,
# 0.85 and 1.0 x the estimate (the largest step the engine accepts) gave the same kinetic energy,
# without growth; 0.5 keeps a factor 2 to that and resolves a ball-ball impact in ~10 steps. The tiny preset keeps
# the engine default 0.3 (its default porosities were found by trial at that step).
PRESET_DT_SAFETY = 0.5

# Dense forming of the full-size presets: the layers are formed with lubricated linear spheres (ball
# friction 0, as the frictionless genesis of PFC samples) and the run's friction and contact model put
# in at the end of forming. Frictional forming leaves spheres at porosity 0.47-0.59, far looser than
# compacted crushed stone; pressing harder only stores overlap that springs back (docs/porosities.md).
DENSE_FORMING = dict(forming_friction=0.0, forming_contact_model="linear")

PRESETS = {
    # the paper's protocol (3.2.2) at unscaled masses, without its two cycles of vibration per
    # direction (lubricated spheres do not need them: fast formed gradation one to 0.368 with and
    # without; paper without them formed gradation one seed 1 to 0.368 in 296 s, 2026-12-20).
    # --vibration-cycles 2 gives the protocol as written.
    "paper": FormingProtocol(name="paper", vibration_cycles=0, settle_max_time_s=0.5, compaction_speed_m_s=0.05,
                             hold_time_s=0.02, lift_speed_m_s=0.01, dt_safety=PRESET_DT_SAFETY, **DENSE_FORMING),
    # no vibration (lubricated spheres reach the same porosity without it: gradation one seed 1 0.368
    # with one cycle per direction and without, in 200 and 87 s), settled-state criteria, mass scaling
    # x10 for the quasi-static stages
    "fast": FormingProtocol(name="fast", vibration_cycles=0, settle_max_time_s=0.3, settle_speed_m_s=0.05,
                            compaction_speed_m_s=0.1, density_scaling=10.0, hold_time_s=0.01, stall_time_s=0.02,
                            dt_safety=PRESET_DT_SAFETY, **DENSE_FORMING),
    # tests and demos: mould of half the diameter, no vibration, mass scaling x100, frictional forming
    # with the linear model (loose; its CBR is not a prediction)
    "tiny": FormingProtocol(name="tiny", diameter_scale=0.5, mould_resolution=24, vibration_cycles=0, settle_max_time_s=0.2,
                            settle_speed_m_s=0.05, compaction_speed_m_s=0.2, density_scaling=100.0,
                            hold_time_s=0.005, stall_time_s=0.02, lift_speed_m_s=0.05, verlet_skin_fraction=1.0,
                            forming_contact_model="linear"),
}


# Default target porosity (eq. 17 input) of each named specimen per preset, found by trial with
# benchmarks/find_porosity.py (seed 1): a porosity whose three layers reach their target
# heights within a ball radius at the 0.85 MPa cap (each value re-checked with seed 1). The tiny preset's narrow mould
# (75 mm) packs much looser than the paper's. Presets not listed use gradation.DEFAULT_POROSITY.
PRESET_DEFAULT_POROSITY = {
    "tiny": {"gradation-one": 0.59, "gradation-two": 0.62, "gradation-three": 0.62, "single-4.75": 0.56,
             "single-9.5": 0.61, "single-13.2": 0.60, "single-16": 0.66, "single-19": 0.70},
    # fast forms without vibration: its single-4.75 at 0.42 jammed 3.3 mm above the specimen height in
    # layer 3 at the stress cap (seed 1, 2026-12-20; 1 - 0.58 x 120 / 123.3 = 0.436 would just fill
    # 120 mm), 0.45 formed seeds 1-3; the other specimens keep gradation.DEFAULT_POROSITY
    "fast": {**DEFAULT_POROSITY, "single-4.75": 0.45},
}
# paper forms without vibration as fast does (the same dense random packing, unscaled masses)
PRESET_DEFAULT_POROSITY["paper"] = PRESET_DEFAULT_POROSITY["fast"]


def default_porosity(specimen: str, preset: str) -> float:
    """Default target porosity of a named specimen under a preset [-]."""
    table = PRESET_DEFAULT_POROSITY.get(preset, DEFAULT_POROSITY)
    if specimen not in table:
        raise ValueError(f"no default porosity for {specimen!r}; give one (--porosity)")
    return table[specimen]


def get_protocol(preset: str, **overrides) -> FormingProtocol:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return replace(PRESETS[preset], **overrides) if overrides else PRESETS[preset]


@dataclass
class StageRecord:
    layer: int
    stage: str
    sim_time_s: float
    wall_time_s: float
    note: str = ""


@dataclass
class LayerResult:
    """One formed layer. Heights in m from the base, stresses in Pa (plate force / mould section).

    compacted_height_m: the plate's height at the end of the compaction (or the layer's
        surface when the plate touched nothing there); rebound_height_m: the plate's height at
        the first step without contact while it is lifted off (the surface when it touched
        nothing); spring_back_m = rebound - compacted, the layer's elastic recovery.
    peak_plate_stress_Pa: highest plate stress during the compaction ("stress": at the servo's
        updates; "height": at every step); end_plate_stress_Pa: the stress at the servo's last
        update ("stress") or the last step ("height") before the plate is lifted.
    """

    layer: int
    balls_placed: int
    generation_zone_m: tuple[float, float]
    target_height_m: float
    compacted_height_m: float
    rebound_height_m: float
    peak_plate_stress_Pa: float
    porosity: float
    end_plate_stress_Pa: float
    spring_back_m: float
    top_up_balls: int = 0  # balls added because the layer ended short of its target ("Top-up")


@dataclass
class FormingResult:
    specimen: str
    preset: str
    seed: int
    mould_radius_m: float
    mould_height_m: float
    specimen_height_m: float
    target_porosity: float
    classes: list[str]
    counts_planned: list[int]
    counts_placed: list[int]
    layers: list[LayerResult] = field(default_factory=list)
    stages: list[StageRecord] = field(default_factory=list)
    porosity: float = float("nan")
    coordination_number: float = float("nan")
    n_balls: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    dt_s: float = 0.0
    resumed_from_layer: int = 0
    compaction: str = "stress"
    forming_friction: float | None = None
    ball_friction_after_forming: list[float] = field(default_factory=list)  # distinct values on the balls
    forming_contact_model: str | None = None
    # rattlers, load-bearing coordination, overlaps and locked-in stresses at the end of forming
    # (taichi_cbr.engine.quantities.packing_state)
    packing: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def scaled_spec(spec: SpecimenSpec, protocol: FormingProtocol) -> SpecimenSpec:
    """The specimen at the protocol's geometric scale (particles keep their size)."""
    if protocol.diameter_scale == 1.0 and protocol.height_scale == 1.0:
        return spec
    return replace(spec, diameter_m=spec.diameter_m * protocol.diameter_scale,
                   height_m=spec.height_m * protocol.height_scale)


class _Former:
    def __init__(self, spec, protocol, params, seed, observer, progress, arch, threads):
        self.spec = scaled_spec(spec, protocol)
        self.protocol = protocol
        self.params = params
        self.arch, self.threads = arch, threads
        model = protocol.forming_contact_model
        # the micro-parameters the layers are formed with (another contact model: its defaults)
        self.forming_params = params if model in (None, params.contact_model) else \
            params.with_values({"contact_model": model})
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.checkpoint_dir = None
        self.run_id = None  # the run folder's run id, kept in the layer checkpoints (io/run_folder.py)
        self.resumed_from_layer = 0
        self.observer = observer
        self.progress = Progress(progress)
        self.radius = self.spec.diameter_m / 2.0
        self.mould_height = self.spec.height_m * protocol.mould_height_factor
        self.classes = self.spec.size_classes(stiffness=params.ball_stiffness_N_per_m, friction=params.ball_friction)
        self.counts = list(particle_counts(self.spec))
        self.height_tolerance = (protocol.height_tolerance_m if protocol.height_tolerance_m is not None
                                 else min(c.r_min_m for c in self.classes))
        n_total = sum(self.counts)
        res = protocol.mould_resolution
        self.sim = Simulation(protocol.engine_config(self.forming_params), ball_capacity=max(n_total, 1),
                              facet_capacity=6 * res + 400, arch=arch, threads=threads)
        wall = dict(kn=params.wall_stiffness_N_per_m, ks=params.wall_stiffness_N_per_m, friction=params.wall_friction)
        self.wall = wall
        corner = self.radius / walls.polygon_inradius_factor(res)
        self.sim.add_wall_body("base", walls.disc(corner * 1.02, 0.0, res), **wall)
        self.sim.add_wall_body("mould", walls.cylinder_side(self.radius, -0.002, self.mould_height, res), **wall)
        self.result = FormingResult(
            specimen=spec.name, preset=protocol.name, seed=seed, mould_radius_m=self.radius,
            mould_height_m=self.mould_height, specimen_height_m=self.spec.height_m, target_porosity=spec.porosity,
            classes=[c.label for c in self.classes], counts_planned=self.counts, counts_placed=[0] * len(self.counts),
            compaction=protocol.compaction, forming_friction=protocol.forming_friction,
            forming_contact_model=protocol.forming_contact_model,
        )

    # -------------------------------------------------------------- helpers
    def observe(self, stage: str, layer: int, extra: str = ""):
        if self.observer is not None:
            caption = f"layer {layer} · {stage} · t = {self.sim.time_s:.3f} s" + (f" · {extra}" if extra else "")
            self.observer.observe(f"layer {layer} {stage}", self.sim.time_s, self.sim.snapshot, caption,
                                  movie="forming")

    def record(self, layer, stage, t0_sim, t0_wall, note=""):
        self.result.stages.append(StageRecord(layer, stage, self.sim.time_s - t0_sim, time.perf_counter() - t0_wall,
                                              note))

    def top_of_balls(self) -> float:
        if self.sim.n == 0:
            return 0.0
        return float(np.max(self.sim.positions()[:, 2] + self.sim.radii()))

    def steps_for(self, seconds: float) -> int:
        return max(1, int(math.ceil(seconds / self.sim.dt)))

    # -------------------------------------------------------------- stages
    def generate(self, layer: int, per_layer: tuple[int, ...], bottom: float | None = None, top: float | None = None,
                 stage: str = "generation"):
        t0s, t0w = self.sim.time_s, time.perf_counter()
        p = self.protocol
        if bottom is None:
            bottom = 0.0 if layer == 1 else self.top_of_balls()
        if top is None:
            top = p.generation_tops[layer - 1] * self.mould_height
        radii, cls, kn, ks, mu = [], [], [], [], []
        for c, (sc, n) in enumerate(zip(self.classes, per_layer)):
            radii.append(sample_radii(sc, n, self.rng))
            cls.append(np.full(n, c))
            kn.append(np.full(n, sc.kn_N_per_m))
            ks.append(np.full(n, sc.kn_N_per_m * self.params.ball_shear_ratio))
            mu.append(np.full(n, sc.friction if p.forming_friction is None else p.forming_friction))
        radii, cls = np.concatenate(radii), np.concatenate(cls)
        existing = (self.sim.positions(), self.sim.radii()) if self.sim.n else (None, None)
        try:
            pos = place_random_nonoverlapping(
                radii, cylinder_radius_m=self.radius, z_min_m=bottom, z_max_m=top, rng=self.rng,
                existing_positions_m=existing[0], existing_radii_m=existing[1],
                max_tries_per_ball=p.placement_tries, wall_gap_m=1e-4, label=f"layer {layer}", class_indices=cls)
        except ValueError as exc:
            raise FormingError(f"{self.spec.name}: {exc}") from exc
        self.sim.add_balls(pos, radii, density_kg_m3=self.params.density_kg_m3 * p.density_scaling,
                           kn=np.concatenate(kn), ks=np.concatenate(ks), friction=np.concatenate(mu), size_class=cls)
        for c, n in enumerate(per_layer):
            self.result.counts_placed[c] += int(n)
        self.record(layer, stage, t0s, t0w, f"{len(radii)} balls in z {bottom:.4f}-{top:.4f} m")
        self.observe(stage, layer)
        return bottom, top

    def top_up(self, layer: int, short: ShortLayerError, per_layer: tuple[int, ...]) -> int:
        """Add balls to a layer that ended short of its target ("Top-up" above): as many as the
        layer's balls so far, N, in proportion to the missing height plus the height tolerance t,
        N (z_target + t - z_surface) / (z_surface - z_bottom) (z_bottom the layer's lower target
        height), in the proportions of the layer's classes, placed just above the surface. The
        layer is compacted once the plate reaches it, so a round may leave it short again; each
        round measures afresh. Returns the number of balls added (at least one)."""
        t0s, t0w = self.sim.time_s, time.perf_counter()
        bottom = self.spec.height_m * (layer - 1) / 3.0
        in_layer = int(np.count_nonzero(self.sim.positions()[:, 2] > bottom))
        missing = short.target_m - short.surface_m
        # aimed at the height tolerance above the target, where the plate presses the excess in: the
        # plate's first touch compacts the layer, and aiming at the target alone fell short again and
        # again (tiny gradation three, seed 5: 51 balls in 8 rounds, still 3.1 mm short)
        aim = missing + self.height_tolerance
        n_total = max(1, int(round(in_layer * aim / max(short.surface_m - bottom, 1e-9))))
        share = np.asarray(per_layer, dtype=float) / max(1, sum(per_layer))
        exact = share * n_total
        counts = np.floor(exact).astype(int)
        for c in np.argsort(-(exact - counts))[: n_total - int(counts.sum())]:  # largest remainders
            counts[c] += 1
        # on top of the room already kept for the planned balls of the layers still to come
        self.sim.reserve_balls(self.sim.ball_capacity + n_total)
        r_max = max(c.r_max_m for c in self.classes)
        # just above the surface (three times the missing height and two ball diameters high), so that
        # the balls land within a settling stage
        zone_top = min(self.protocol.generation_tops[layer - 1] * self.mould_height,
                       short.surface_m + 3.0 * missing + 4.0 * r_max)
        self.generate(layer, tuple(int(n) for n in counts), bottom=short.surface_m, top=zone_top,
                      stage="top-up placement")
        self.record(layer, "top-up", t0s, t0w, f"{n_total} balls for the {missing * 1000:.1f} mm below the target "
                                               f"({in_layer} balls in the layer)")
        return n_total

    def settle(self, layer: int, label: str = "gravity"):
        t0s, t0w = self.sim.time_s, time.perf_counter()
        p = self.protocol
        chunk = self.steps_for(0.005)
        self.progress.stage(f"layer {layer} · {label}", p.settle_max_time_s)
        while True:
            self.sim.run(chunk)
            elapsed = self.sim.time_s - t0s
            vmax = self.sim.max_speed()
            self.progress.advance_to(elapsed, v_max=f"{vmax:.3f} m/s")
            self.observe(label, layer, f"v_max {vmax:.3f} m/s")
            if (elapsed >= p.settle_min_time_s and vmax < p.settle_speed_m_s) or elapsed >= p.settle_max_time_s:
                break
        self.record(layer, label, t0s, t0w, f"max speed {vmax:.4f} m/s")

    def vibrate(self, layer: int):
        p = self.protocol
        if p.vibration_cycles == 0:
            return
        period = 1.0 / p.vibration_frequency_hz
        for axis, name in ((0, "x"), (1, "y")):
            t0s, t0w = self.sim.time_s, time.perf_counter()
            duration = p.vibration_cycles * period
            self.progress.stage(f"layer {layer} · vibration z+{name}", duration)
            n_steps = self.steps_for(duration)
            dt = self.sim.dt
            update = max(1, n_steps // max(1, int(200 * p.vibration_cycles)))  # 200 velocity updates per cycle
            done = 0
            while done < n_steps:
                k = min(update, n_steps - done)
                t_mid = (done + 0.5 * k) * dt
                phase = round_scalar_to_grid(math.sin(2.0 * math.pi * p.vibration_frequency_hz * t_mid))
                v = np.zeros(3)
                v[2] = p.vibration_vertical_m_s * phase
                v[axis] = p.vibration_lateral_m_s * phase
                self.sim.set_body_velocity("mould", v)
                self.sim.set_body_velocity("base", v)
                self.sim.run(k)
                done += k
                if done % (20 * update) < update:
                    self.progress.advance_to(done * dt)
                    self.observe(f"vibration z+{name}", layer)
            self.sim.set_body_velocity("mould", (0, 0, 0))
            self.sim.set_body_velocity("base", (0, 0, 0))
            self.record(layer, f"vibration z+{name}", t0s, t0w)
        # the mould returns to its start (whole cycles); put it back exactly
        self._reset_mould()

    def _reset_mould(self):
        res = self.protocol.mould_resolution
        for role, facets in (("base", walls.disc(self.radius / walls.polygon_inradius_factor(res) * 1.02, 0.0, res)),
                             ("mould", walls.cylinder_side(self.radius, -0.002, self.mould_height, res))):
            shift = facets[0, 0] - self.sim.body_facets(role)[0, 0]
            if np.any(shift != 0):
                self.sim.translate_body(role, shift)

    def compact(self, layer: int) -> LayerResult:
        p = self.protocol
        sim = self.sim
        target = self.spec.height_m * layer / 3.0
        t0s, t0w = sim.time_s, time.perf_counter()
        plate_z = self.top_of_balls() + 1e-3
        plate_radius = self.radius - 5e-4
        sim.add_wall_body("plate", walls.disc(plate_radius, plate_z, self.protocol.mould_resolution), **self.wall)
        area = math.pi * self.radius**2
        self.progress.stage(f"layer {layer} · compaction to {target * 1000:.0f} mm", None)
        press = self._press_to_height if p.compaction == "height" else self._press_by_servo
        plate_z, peak, end_stress = press(layer, target, plate_z, area)
        jam = plate_z - target
        self.record(layer, "compaction", t0s, t0w, f"{p.compaction}: peak stress {peak / 1e6:.3f} MPa, "
                                                   f"{end_stress / 1e6:.3f} MPa before the lift"
                    + (f"; jammed {jam * 1000:.2f} mm above the target at the stress cap, the next layer "
                       "presses it further" if jam > self.height_tolerance else ""))
        compacted = plate_z
        top = self.top_of_balls()
        if sim.body_load("plate").contacts == 0 and target - top > self.height_tolerance:
            short = ShortLayerError(
                f"{self.spec.name}, layer {layer}: too few balls to reach the target height {target * 1000:.1f} mm "
                f"(the layer's surface is at {top * 1000:.1f} mm and the plate touches nothing there); the target "
                f"porosity {self.spec.porosity:.3f} is too high for this packing: choose a lower --porosity",
                top, target)
            sim.remove_wall_body("plate")
            raise short
        touching = sim.body_load("plate").contacts > 0
        if not touching:  # the surface lies within the tolerance below the target
            compacted = top
        # lift slowly until the plate no longer touches, then remove it
        t0s, t0w = sim.time_s, time.perf_counter()
        sim.set_body_velocity("plate", (0.0, 0.0, p.lift_speed_m_s))
        while touching:
            plate_contacts = sim.run_recording(LIFT_CHUNK_STEPS, "plate")[:, 0, 3]
            free = np.flatnonzero(plate_contacts == 0)
            if free.size:  # the height at the first step without contact (the plate goes on upwards)
                plate_z += p.lift_speed_m_s * sim.dt * (free[0] + 1)
                break
            plate_z += p.lift_speed_m_s * sim.dt * LIFT_CHUNK_STEPS
            if plate_z > compacted + 0.02:
                raise FormingError(f"layer {layer}: the plate still touches balls 20 mm above the compacted height")
        rebound = plate_z if touching else top
        sim.remove_wall_body("plate")
        self.record(layer, "plate removal", t0s, t0w, f"released at {rebound * 1000:.2f} mm")
        self.observe("plate removal", layer)
        porosity = sim.porosity_in_cylinder(self.radius, 0.0, rebound)
        return LayerResult(layer, 0, (0.0, 0.0), target, compacted, rebound, peak, porosity, end_stress,
                           rebound - compacted)

    def _press_by_servo(self, layer, target, plate_z, area):
        """Stress-capped compaction: the servo drives the plate toward compaction_stress_cap_Pa
        and never below the target height. Returns (plate height [m], peak stress [Pa],
        stress at the last update [Pa])."""
        p = self.protocol
        sim = self.sim
        servo = StressServo(sim, "plate", ServoConfig(target_stress_Pa=p.compaction_stress_cap_Pa, area_m2=area,
                                                      alpha=p.servo_alpha, max_speed_m_s=p.compaction_speed_m_s,
                                                      update_interval=p.servo_update_steps))
        t0s = sim.time_s
        # the stepping kernels run the servo; it never takes the plate below the target height.
        # The host looks at it every COMPACTION_CHECK_UPDATES updates (hold, stall, progress).
        plate_z0 = plate_z
        servo.engage(travel_limit_m=max(plate_z0 - target, 0.0))
        best_z, stall_since = plate_z, sim.time_s
        at_target_since = None
        while True:
            sim.run(p.servo_update_steps * COMPACTION_CHECK_UPDATES)
            state = servo.read()
            plate_z = plate_z0 - servo.travel()
            if plate_z <= target + 1e-9:
                at_target_since = at_target_since if at_target_since is not None else sim.time_s
                if sim.time_s - at_target_since >= p.hold_time_s:
                    break
            if plate_z < best_z - 1e-5:
                best_z, stall_since = plate_z, sim.time_s
            elif state.held and sim.time_s - stall_since > p.stall_time_s:
                if plate_z - target <= self.height_tolerance:
                    break  # jammed within the tolerance: the layer is formed at plate_z
                if layer < 3 and plate_z < self.spec.height_m * (layer + 1) / 3.0 - self.height_tolerance:
                    break  # a lower layer jammed above its target ("Lower-layer jams"): the next presses it
                servo.release()
                porosity = sim.porosity_in_cylinder(self.radius, 0.0, plate_z)
                raise FormingError(
                    f"{self.spec.name}, layer {layer}: compaction stalled at {plate_z * 1000:.1f} mm (target "
                    f"{target * 1000:.1f} mm) with the plate at the stress cap {p.compaction_stress_cap_Pa / 1e6:.3f} MPa; "
                    f"porosity reached {porosity:.3f} (target {self.spec.porosity:.3f}). The packing cannot reach "
                    f"this porosity: choose a higher --porosity, more vibration or a higher stress cap"
                )
            self.progress.advance_to(sim.time_s - t0s, plate_mm=f"{plate_z * 1000:.1f}",
                                     stress_kPa=f"{state.measured_stress_Pa / 1e3:.0f}")
            self.observe("compaction", layer, f"plate {plate_z * 1000:.1f} mm")
        peak = servo.peak_stress()
        servo.release()
        return plate_z, peak, state.measured_stress_Pa

    def _press_to_height(self, layer, target, plate_z, area):
        """Height-controlled compaction: the plate is driven down at constant speed v (at most
        compaction_speed_m_s, chosen so that n whole steps end exactly at the target:
        v = (z0 - target) / (n dt)), then held there hold_time_s, whatever the stress. The
        stress sigma = F_z / A (F_z the balls' force on the plate [N], A the mould section
        [m^2]) is recorded at every step. Returns (plate height [m], peak stress [Pa],
        stress at the end of the hold [Pa])."""
        p = self.protocol
        sim = self.sim
        t0s = sim.time_s
        distance = max(plate_z - target, 0.0)
        n_drive = int(math.ceil(distance / (p.compaction_speed_m_s * sim.dt))) if distance > 0 else 0
        n_hold = self.steps_for(p.hold_time_s)
        chunk = p.servo_update_steps * COMPACTION_CHECK_UPDATES
        peak, stress, done = 0.0, 0.0, 0
        if n_drive:
            sim.set_body_velocity("plate", (0.0, 0.0, -distance / (n_drive * sim.dt)))
        while done < n_drive + n_hold:
            k = min(chunk, (n_drive if done < n_drive else n_drive + n_hold) - done)
            fz = sim.run_recording(k, "plate")[:, 0, 2]
            done += k
            if done == n_drive:
                sim.set_body_velocity("plate", (0.0, 0.0, 0.0))
            peak, stress = max(peak, float(np.max(fz)) / area), float(fz[-1]) / area
            plate_z = float(np.mean(sim.body_facets("plate")[:, :, 2]))
            self.progress.advance_to(sim.time_s - t0s, plate_mm=f"{plate_z * 1000:.1f}", stress_kPa=f"{stress / 1e3:.0f}")
            self.observe("compaction", layer, f"plate {plate_z * 1000:.1f} mm")
        return plate_z, peak, stress

    # -------------------------------------------------------------- layer checkpoints
    def _checkpoint_key(self) -> dict:
        return {"specimen": self.spec.name, "porosity": self.spec.porosity, "diameter_m": self.spec.diameter_m,
                "height_m": self.spec.height_m, "sieve_mm": list(self.spec.gradation.sieve_mm),
                "passing_percent": list(self.spec.gradation.passing_percent), "protocol": asdict(self.protocol),
                "params": self.params.to_dict(), "seed": self.seed}

    def _layer_path(self, layer: int):
        return None if self.checkpoint_dir is None else Path(self.checkpoint_dir) / f"forming_layer{layer}.npz"

    def _save_layer(self, layer: int) -> None:
        path = self._layer_path(layer)
        if path is None:
            return
        meta = {"key": self._checkpoint_key(), "layer": layer, "rng_state": self.rng.bit_generator.state,
                "result": self.result.to_dict(), "run_id": self.run_id}
        save_checkpoint(path, self.sim.snapshot(), meta)

    def _resume(self) -> int:
        """Restore the last layer checkpoint made with the same inputs; returns the next layer."""
        key = json.loads(json.dumps(self._checkpoint_key(), default=json_default))
        for layer in (3, 2, 1):
            path = self._layer_path(layer)
            if path is None or not path.exists():
                continue
            try:
                snap, meta = load_checkpoint(path)
            except CheckpointError as exc:
                print(f"taichi-cbr: warning: not resuming from {path.name}: {exc}", flush=True)
                continue
            if meta.get("key") != key:
                continue
            self.sim.restore(snap)
            self.rng.bit_generator.state = meta["rng_state"]
            done = meta["result"]
            self.result.counts_placed = list(done["counts_placed"])
            self.result.layers = [LayerResult(**{**L, "generation_zone_m": tuple(L["generation_zone_m"])})
                                  for L in done["layers"]]
            self.result.stages = [StageRecord(**st) for st in done["stages"]]
            self.resumed_from_layer = layer
            more = f"; forming goes on with layer {layer + 1}" if layer < 3 else "; forming is complete"
            print(f"resumed: layer{'s 1-' if layer > 1 else ' '}{layer} of this specimen read from {path}{more}", flush=True)
            return layer + 1
        return 1

    def _restore_run_friction(self) -> None:
        """Give every ball its size class's friction (the run's ball friction) again."""
        if self.protocol.forming_friction is not None:
            cls = np.asarray(self.sim.snapshot()["ball_class"], dtype=int)
            self.sim.set_ball_parameters(friction=np.asarray([c.friction for c in self.classes])[cls])
        self.result.ball_friction_after_forming = sorted({float(mu) for mu in self.sim.snapshot()["ball_friction"]})

    def _put_in_run_contact_model(self) -> None:
        """Carry the formed specimen into a simulation of the run's contact model (see
        ``FormingProtocol.forming_contact_model``); nothing to do when the models are the same."""
        if self.forming_params is self.params:
            return
        snap = self.sim.snapshot()
        self.sim = Simulation.from_snapshot(snap, self.protocol.engine_config(self.params), arch=self.arch,
                                            threads=self.threads, facet_capacity=len(snap["facet_body"]) + 600)

    def run(self):
        t_start = time.perf_counter()
        per_layer = layer_split(self.counts, 3)
        first = self._resume()
        try:
            for layer in range(first, 4):
                zone = self.generate(layer, per_layer[layer - 1])
                self.settle(layer)
                if self.protocol.vibration_cycles:
                    self.vibrate(layer)
                    self.settle(layer, "settling after vibration")
                added = 0
                for round_ in range(self.protocol.top_up_rounds + 1):
                    try:
                        res = self.compact(layer)
                        break
                    except ShortLayerError as short:
                        if round_ == self.protocol.top_up_rounds:
                            if added:
                                raise ShortLayerError(f"{short} (after {round_} top-ups of {added} balls in all)",
                                                      short.surface_m, short.target_m) from None
                            raise
                        added += self.top_up(layer, short, per_layer[layer - 1])
                        self.settle(layer, "settling after top-up")
                res.balls_placed = int(sum(per_layer[layer - 1])) + added
                res.top_up_balls = added
                res.generation_zone_m = zone
                self.result.layers.append(res)
                self._save_layer(layer)
        finally:
            self.progress.close()
        self._restore_run_friction()
        r = self.result
        r.n_balls = self.sim.n
        r.porosity = self.sim.porosity_in_cylinder(self.radius, 0.0, self.spec.height_m)
        self.sim.run(1)
        r.coordination_number = self.sim.coordination_number()
        r.packing = packing_state(self.sim.snapshot(), self.radius, self.spec.height_m)
        r.sim_time_s = self.sim.time_s
        self._put_in_run_contact_model()
        r.wall_time_s = time.perf_counter() - t_start
        r.dt_s = self.sim.dt
        r.resumed_from_layer = self.resumed_from_layer
        return self.sim, r


def form_specimen(spec: SpecimenSpec, protocol: FormingProtocol | str = "fast", params: MicroParameters | None = None,
                  seed: int = 1, *, observer=None, progress: bool = True, arch: str = "cpu",
                  threads: int | None = None, checkpoint_dir=None, run_id: str | None = None):
    """Form the three-layer specimen; returns ``(simulation, FormingResult)``.

    With ``checkpoint_dir`` each finished layer is saved there (``forming_layer<k>.npz``) and
    a new call with the same inputs resumes after the last saved layer, continuing exactly as
    the interrupted run would have (the engine and the random generator are restored).
    ``run_id``: the run folder's id (:mod:`taichi_cbr.io.run_folder`), kept in every layer checkpoint.

    Raises :class:`FormingError` when a layer's balls do not fit in their generation zone or
    the compaction stalls above the target height (porosity too low for the packing).
    """
    if isinstance(protocol, str):
        protocol = get_protocol(protocol)
    params = params or MicroParameters()
    former = _Former(spec, protocol, params, seed, observer, progress, arch, threads)
    former.checkpoint_dir = checkpoint_dir
    former.run_id = run_id
    return former.run()


from taichi_cbr.engine.simulation import Simulation  # noqa: E402  (kept last: engine imports nothing from here)
