"""Stage 2: the CBR penetration test on a formed specimen (paper 3.4).

An annular surcharge plate (outer D 150 mm, hole D 52 mm, 36 segments) is put on the
specimen as a dead weight, as the lab's load blocks are: a free body loaded with their weight
(5 kg: 49 N on 0.01555 m^2 = 3.15 kPa; the tiny preset's narrower ring carries the same stress),
moved every step by that weight and the balls' push (taichi_cbr.engine.servo, ServoConfig.mass_kg).
It settles with the blocks' mass, then presses the same weight with a small inertia
(PenetrationConfig.surcharge_inertia): the lab's ring moves at 1 mm/min, the virtual one 1000
times faster, and with the blocks' mass its inertial force m a was 10-400 % of its weight over a
millimetre or the hold where the heaving surface kicked it. The stress it exerts is checked over
every millimetre of penetration and over the hold: each mean must lie within SURCHARGE_TOLERANCE
of the target (``surcharge_check`` of the result).
A closed-cylinder indenter (D 50 mm, H 50 mm) is lowered onto the
centre, and from its first contact with the specimen it is pushed at constant speed to 8 mm
penetration. The force the balls exert on it is recorded every step, and with it the balls'
push on the mould's base and the ring's heave. After the hold, PenetrationConfig.segments go on
(taichi_cbr.lab.segments: hold, unload, reload, push on at another speed), recorded alike.

With a crushing config (:mod:`taichi_cbr.engine.crushing`) the balls are checked for crushing
every ``check_interval_steps`` steps of the penetration and of the hold after it (not while the
surcharge settles or the indenter approaches): a ball over its strength is replaced by its
fragments, the per-step record gets the column ``crushed_balls`` and the result the counts.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from taichi_cbr.lab import walls
from taichi_cbr.io.progress import Progress
from taichi_cbr.engine.servo import ServoConfig, StressServo
from taichi_cbr.lab.segments import Segment, check_sequence, segment_measures

# Default penetration speed at the reference particle density, scaled by sqrt(2700 / density) so
# that mass-scaled presets run at the same inertial number (speed x sqrt(density) is what the
# dynamic part of the force depends on). Measured on the crushed-stone default (rolling, dense
# forming), fast preset, gradation one seed 1, one formed specimen penetrated at 6.32 / 12.64 /
# 18.96 mm/s (the base speeds 0.02 / 0.04 / 0.06 m/s): force at 5 mm 48.5 / 48.3 / 50.6 kN, CBR
# 248.6 / 240.4 / 259.6 %, static fraction 0.98 / 0.95 / 0.94, inertial number 6.8e-5 at the
# slowest; a second specimen (formed without vibration) gave CBR 186.5 and 190.3 % at 6.32 and
# 18.96 mm/s. Tripling the speed moves the CBR by 2-4 %, a tenth of the seed scatter (CV of the force at 5 mm 0.2-0.3), and
# cuts the penetration's steps by 3. Loose specimens (the paper's frictional linear spheres, the
# tiny preset) carry 100-1000 x less, their inertial number is ~30 x higher at the same speed and
# above the quasi-static bound of 1e-3: the run says so in a note (docs/validation.md, "Speed").
QUASI_STATIC_SPEED_M_S = 0.06
REFERENCE_DENSITY_KG_M3 = 2700.0
# the load blocks weigh their mass times standard gravity; the balls fall at the paper's 9.8 m/s^2
# (lab.params.GRAVITY_M_S2): the ring presses 0.1 % more than blocks at 9.8 would
G = 9.81
SURCHARGE_CHECK_UPDATES = 10  # servo updates between the host's checks of the settling surcharge ring
APPROACH_CHUNK_STEPS = 100  # steps per launch while the indenter approaches (its load recorded at every step)
LAUNCH_DEPTH_MM = 0.25  # most depth per stepping launch during the penetration (progress and movie frames)
UNLOAD_LAUNCH_DEPTH_MM = 0.01  # most piston travel per launch while unloading (it stops after the launch that reached its force)
# The surcharge ring was a stress servo (eq. 18-23) until the tiny and fast runs showed it was not held
# (mean stress during penetration 3.8 Pa to 9.4 kPa against 3.15 kPa): the ring rests on 1-3 balls;
# after losing contact it approached at its speed limit and the stress then jumped to 13 x the target,
# and on a ball that gave way the servo's gain (which assumes a rigid support) closed the error only
# slowly. A dead weight has neither problem: its mean push over a window of time T is its weight W
# less m dv / T, and with a small inertia m that is W (docs/validation.md, "Surcharge").
SURCHARGE_TOLERANCE = 0.05  # the mean surcharge stress over every window must be within 5 % of the target
SURCHARGE_WINDOW_MM = 1.0  # windows of penetration depth (the hold is one more window)
SURCHARGE_MODES = ("weight", "servo")  # PenetrationConfig.surcharge_mode
#: a wall moves at most this fraction of the smallest ball radius per step (1 %: far above the
#: quasi-static default speed of every preset, far below a speed that jumps balls); the indenter's
#: speed is refused beyond it, and it is the speed limit of a light surcharge ring
MAX_WALL_STEP_FRACTION = 1e-2
#: a light ring weighs at least this many times the median ball it rests on: lighter, the balls
#: throw it (tiny single-9.5, balls of 0.23 kg: a ring of 0.088 kg was thrown off for the whole
#: hold and missed its weight by 20-40 % over single millimetres; 0.74 kg held it within 0.8-1.3 %)
RING_OVER_BALL_MASS = 3.0
#: speed limit of the light ring [m/s] (and 1 % of the smallest radius a step where that is less):
#: a kicked ring flies (single-13.2 `fast` seed 1 at 7.2 mm: 0.40 m/s over a 13 ms launch) and a
#: bound speed carries the balls' push (0.25 / 0.5 / 1 m/s: that millimetre 69 / 25 / 3.0 % off),
#: while every m/s of it shortens the neighbour lists' life (gradation one `fast`, 1 thread,
#: penetration 79 s with the 5 kg ring at 0.1 m/s, 88 s at 1 m/s, 129 s at 4 m/s)
LIGHT_RING_MAX_SPEED_M_S = 1.0
SURCHARGE_START_GAP_M = 1e-4  # the ring is put this far above the highest ball under it
SURCHARGE_MAX_SPEED_M_S = 0.1  # speed limit of the ring while it settles (and of the servo mode)


@dataclass(frozen=True)
class PenetrationConfig:
    """Settings of the penetration stage (lengths in m, speeds in m/s, mass in kg).

    speed_m_s: constant indenter speed once it touches the specimen [m/s]. None (default) =
        QUASI_STATIC_SPEED_M_S x sqrt(2700 kg/m^3 / particle density): 60 mm/s for unscaled
        particles (paper preset), 19 mm/s with the fast preset's mass scaling x10, 6 mm/s with
        tiny's x100, so every preset runs at the same inertial number (about 2e-4 for the
        crushed-stone default, where a third of this speed changes the CBR by 2-4 %). Loose
        specimens add a dynamic force: on the paper's loose linear gradation one (fast preset,
        seed 1) the force at 5 mm was 0.229, 0.122, 0.069 and 0.054 kN at 50, 25, 12.5 and 6.25
        mm/s. The inertial number is reported with a note above 1e-3, and the hold after the test
        (hold_time_s) reports how much of the force is static. The paper's 2 mm/min (3.3e-5 m/s)
        is accepted but costs ~600 times the steps of the default.
    approach_speed_m_s: speed while the indenter approaches the surface.
    scale: diameter scale of the mould (the forming preset's diameter_scale); the surcharge ring's
        outer diameter follows it, the hole and the 50 mm indenter keep their size.
    record_interval_steps: steps between force records (1 = every step).
    diagnostics_interval_steps: steps between the costlier columns of the per-step table
        (kinetic energy, contact count, unbalanced-force ratio; NaN in the rows between); also
        the most steps run per stepping launch (forces are recorded at every step inside it;
        a launch covers at most LAUNCH_DEPTH_MM of depth, so that progress and frames keep
        coming). Measured on 2 cores: with 100, the host's work between launches made each
        step 1.4x slower (the stepping threads restart late after the host has been busy);
        fast gradation one at the default speed penetrated in 60.4 s with 1000, 57.5 s with 5000.
    observe_interval_steps: steps between calls of the observer during the penetration (the
        observer itself decides whether a frame is due, by simulated time).
    hold_time_s: after the last depth the indenter stops and is held this long (the surcharge
        resting on the specimen); the force at the end of the hold over the force while moving is the
        static fraction of the resistance (1 = the specimen carries the load at rest, near 0 = the
        packing creeps away under a held indenter, as the built-in specimens do: 0.06-0.41 after
        10 ms in the paper study). 0 = no hold.
    surcharge_mode: how the ring presses: "weight" (the default), a dead weight of the load
        blocks' mass, free to ride on the surface; "servo", the ring held at its target stress
        by the wall servo of the plate (paper section 3.3: "the above-mentioned servo method is
        used to simulate the gravity effect of the load block"), at most SURCHARGE_MAX_SPEED_M_S.
        Measured (benchmarks/surcharge.py, 2026-12-23): on tiny single-9.5 seed 1 at 6 mm/s the
        weight held 3.156 kPa (worst millimetre 0.75 % off), the servo 5.71 kPa on average with a
        millimetre 419 % off: the servo's gain follows the few stiff contacts under the ring.
    surcharge_inertia: in weight mode, the ring's mass during the penetration and the hold as a
        fraction of the load blocks' (its weight stays theirs), in (0, 1]. The ring settles with
        their mass (it lands quietly), then takes this fraction, at least what the time step
        integrates stably, and moves at most LIGHT_RING_MAX_SPEED_M_S (1 m/s) and
        MAX_WALL_STEP_FRACTION of the smallest radius a step.
        Over a window of time T the ring presses its weight W less m dv / T: a lab's ring moves
        at 1 mm/min and its inertia is nil, the virtual test is 1000 times faster, and a ring of
        the blocks' mass kicked by the heaving surface misses its weight by 10-400 % over a
        millimetre or the hold (docs/validation.md, "Surcharge"); at 1 % of their mass the same
        twelve runs kept every window within 3 %.
    segments: what follows the push and its hold, in order (:class:`taichi_cbr.lab.segments.Segment`:
        push on at another speed, hold, unload to a force, reload; checked in order by
        :func:`taichi_cbr.lab.segments.check_sequence`). Empty (the default): the test ends after
        the hold, as the CBR test does. The CBR is read from the first push only.
    """

    surcharge_mass_kg: float = 5.0
    surcharge_outer_diameter_m: float = 0.150
    surcharge_hole_diameter_m: float = 0.052
    surcharge_segments: int = 36
    indenter_diameter_m: float = 0.050
    indenter_height_m: float = 0.050
    indenter_resolution: int = 36
    speed_m_s: float | None = None
    approach_speed_m_s: float = 0.05
    max_depth_mm: float = 8.0
    surcharge_settle_time_s: float = 0.01
    servo_update_steps: int = 10
    record_interval_steps: int = 1
    scale: float = 1.0
    diagnostics_interval_steps: int = 5000
    observe_interval_steps: int = 100
    hold_time_s: float = 0.01
    surcharge_mode: str = "weight"
    surcharge_inertia: float = 0.01
    segments: tuple = ()

    def __post_init__(self):
        segments = tuple(Segment(**seg) if isinstance(seg, dict) else seg for seg in (self.segments or ()))
        object.__setattr__(self, "segments", segments)
        if self.surcharge_mode not in SURCHARGE_MODES:
            raise ValueError(f"surcharge_mode must be one of {', '.join(SURCHARGE_MODES)}, got {self.surcharge_mode!r}")
        if not (isinstance(self.surcharge_inertia, (int, float)) and math.isfinite(self.surcharge_inertia)
                and 0.0 < self.surcharge_inertia <= 1.0):
            raise ValueError(f"surcharge_inertia must be in (0, 1], got {self.surcharge_inertia!r}")
        for name in ("surcharge_outer_diameter_m", "surcharge_hole_diameter_m", "indenter_diameter_m",
                     "indenter_height_m", "speed_m_s", "approach_speed_m_s", "max_depth_mm", "scale"):
            v = getattr(self, name)
            if v is None and name == "speed_m_s":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not (isinstance(self.hold_time_s, (int, float)) and math.isfinite(self.hold_time_s)
                and self.hold_time_s >= 0):
            raise ValueError(f"hold_time_s must be >= 0 s, got {self.hold_time_s!r}")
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
        check_sequence(self.segments, self.max_depth_mm)

    def key_record(self) -> dict:
        """The settings as the keys of runs record them (a run folder's configuration, the run
        store's inputs): every field, without ``segments`` when there are none, so that a run
        without segments keeps the key it had before segments existed."""
        d = asdict(self)
        if not d["segments"]:
            d.pop("segments")
        return d

    def speed_for_density(self, particle_density_kg_m3: float) -> float:
        """Penetration speed [m/s] for balls of this (possibly mass-scaled) density."""
        if self.speed_m_s is not None:
            return float(self.speed_m_s)
        return QUASI_STATIC_SPEED_M_S * math.sqrt(REFERENCE_DENSITY_KG_M3 / particle_density_kg_m3)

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
    # per-step record, one array per column (names with units, see taichi_cbr.io.export.STEP_COLUMNS);
    # after the curve's rows come the hold's (depth constant at the last depth), then the segments'
    table: dict = field(default_factory=dict)
    # the hold after the last depth (PenetrationConfig.hold_time_s): force over the last 0.1 mm
    # while moving, mean force over the last tenth of the hold, and their ratio [kN, kN, -]
    moving_force_kN: float = math.nan
    held_force_kN: float = math.nan
    static_fraction: float = math.nan
    # particle crushing (None: off): Crusher.summary() plus the balls before and after, the depth
    # of the first crushing [mm] and the time step at the end [s]; the renumberings of the
    # crushing events, in order (to carry per-ball arrays such as reference positions)
    crushing: dict | None = None
    renumberings: list = field(default_factory=list, repr=False)
    # the surcharge stress during penetration and hold, per window (see check_surcharge)
    surcharge_check: dict = field(default_factory=dict)
    # the segments after the push and its hold (PenetrationConfig.segments), one dict each: index
    # (1, 2, ... as the table's ``segment`` column), label, kind, first and last row of the
    # per-step table, sim time, notes and the measures of taichi_cbr.lab.segments.segment_measures
    segments: list = field(default_factory=list)

    def summary(self) -> dict:
        d = asdict(self)
        for key in ("depth_mm", "force_kN", "time_s", "surcharge_stress_Pa", "table", "renumberings"):
            d.pop(key)
        for key in ("inertial_number", "moving_force_kN", "held_force_kN", "static_fraction"):  # None, not NaN
            d[key] = None if math.isnan(d[key]) else d[key]
        d["records"] = int(len(self.depth_mm))
        d["mean_surcharge_stress_Pa"] = float(np.mean(self.surcharge_stress_Pa)) if len(self.surcharge_stress_Pa) else 0.0
        return d


def check_surcharge(depth_mm, stress_Pa, target_Pa: float, n_curve: int, tolerance: float = SURCHARGE_TOLERANCE,
                    window_mm: float = SURCHARGE_WINDOW_MM) -> dict:
    """Was the surcharge held? The mean per-step stress on the ring over every ``window_mm`` of
    penetration depth (rows ``[:n_curve]``) and over the hold (rows ``[n_curve:]``), against
    ``target_Pa``: held when every window's mean is within ``tolerance`` (relative) of it."""
    depth = np.asarray(depth_mm, dtype=float)
    stress = np.asarray(stress_Pa, dtype=float)
    windows = []
    top = float(depth[:n_curve].max()) if n_curve else 0.0
    n_windows = max(int(round(top / window_mm)), 1)  # the last one takes the remainder (8.0003 mm: 8 windows)
    edges = np.linspace(0.0, top, n_windows + 1)
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        sel = np.zeros(len(depth), bool)
        last = k == n_windows - 1
        sel[:n_curve] = (depth[:n_curve] >= lo) & ((depth[:n_curve] <= hi) if last else (depth[:n_curve] < hi))
        if sel.any():
            windows.append({"from_mm": float(lo), "to_mm": float(hi),
                            "mean_Pa": float(stress[sel].mean()), "min_Pa": float(stress[sel].min()),
                            "max_Pa": float(stress[sel].max())})
    if len(stress) > n_curve:
        hold = stress[n_curve:]
        windows.append({"from_mm": top, "to_mm": top, "hold": True, "mean_Pa": float(hold.mean()),
                        "min_Pa": float(hold.min()), "max_Pa": float(hold.max())})
    errors = [abs(w["mean_Pa"] - target_Pa) / target_Pa for w in windows] if target_Pa > 0 else [0.0]
    worst = int(np.argmax(errors)) if windows else 0
    return {"target_Pa": float(target_Pa), "tolerance": float(tolerance), "window_mm": float(window_mm),
            "mean_Pa": float(stress.mean()) if len(stress) else 0.0,
            "worst_error": float(max(errors)) if windows else 0.0,
            "worst_window": windows[worst] if windows else None,
            "held": bool(windows) and max(errors) <= tolerance, "windows": windows}


def _unload_start(segments: list):
    """(depth mm, force kN) of the first reading of the last unload among ``segments`` (the run's
    segment records so far), or None."""
    for seg in reversed(segments):
        if seg["kind"] == "unload" and seg["rows"]:
            return seg["from_depth_mm"], seg["from_force_kN"]
    return None


def _with_segment_windows(check: dict, stress_Pa, segments: list) -> dict:
    """``check`` (check_surcharge of the push and its hold) with one more window per segment:
    the mean surcharge stress over its rows; held and the worst window over all of them."""
    target = check["target_Pa"]
    windows = list(check["windows"])
    for seg in segments:
        part = np.asarray(stress_Pa[seg["first_row"]:seg["first_row"] + seg["rows"]], dtype=float)
        if len(part):
            windows.append({"segment": seg["segment"], "label": seg["label"], "first_row": seg["first_row"],
                            "rows": seg["rows"], "mean_Pa": float(part.mean()), "min_Pa": float(part.min()),
                            "max_Pa": float(part.max())})
    errors = [abs(w["mean_Pa"] - target) / target for w in windows] if target > 0 else [0.0] * len(windows)
    worst = int(np.argmax(errors)) if windows else 0
    return {**check, "mean_Pa": float(np.mean(stress_Pa)) if len(stress_Pa) else 0.0,
            "worst_error": float(max(errors)) if windows else 0.0, "worst_window": windows[worst] if windows else None,
            "held": bool(windows) and max(errors) <= check["tolerance"], "windows": windows}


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


#: the per-step columns the curve CSV carries after depth_mm and force_kN (binned as they are)
CURVE_COLUMNS = ("time_s", "segment", "surcharge_heave_mm", "base_force_kN")
SEGMENT_BIN_MM = 0.002  # bins of piston travel of the segments after the push in the curve CSV
HOLD_BINS = 50  # a hold segment's rows in the curve CSV: at most this many means over equal numbers of steps


def binned_columns(depth_mm: np.ndarray, columns: dict, step_mm: float = 0.02) -> dict:
    """The means of ``columns`` (per-step arrays beside ``depth_mm``) in the bins of
    :func:`binned_curve`, row for row with it (its first row, (0, 0), takes the first step's values)."""
    edges = np.arange(0.0, float(depth_mm.max()) + step_mm, step_mm)
    idx = np.digitize(depth_mm, edges) - 1
    d = [0.0]
    out = {name: [float(np.asarray(v)[0])] for name, v in columns.items()}
    for k in range(len(edges) - 1):
        sel = idx == k
        if np.any(sel):
            d.append(float(np.mean(depth_mm[sel])))
            for name, v in columns.items():
                out[name].append(float(np.mean(np.asarray(v)[sel])))
    keep = np.concatenate([[True], np.diff(np.asarray(d)) > 0])
    return {name: np.asarray(v)[keep] for name, v in out.items()}


def binned_segment(kind: str, columns: dict, step_mm: float = SEGMENT_BIN_MM, hold_bins: int = HOLD_BINS) -> dict:
    """The rows of one segment after the push, binned for the curve CSV: a move (push, unload,
    reload) in bins of ``step_mm`` of piston travel, in the order it travelled; a hold in at most
    ``hold_bins`` means over equal numbers of steps. ``columns`` holds ``depth_mm``,
    ``force_kN`` (clipped at 0 as the curve's) and any other per-step arrays of the segment."""
    n = len(columns["depth_mm"])
    if n == 0:
        return {name: np.zeros(0) for name in columns}
    if kind == "hold":
        groups = [g for g in np.array_split(np.arange(n), min(n, hold_bins)) if len(g)]
    else:
        travel = np.asarray(columns["depth_mm"], dtype=float) * (-1.0 if kind == "unload" else 1.0)
        idx = np.floor((travel - travel[0]) / step_mm).astype(int)
        groups = [np.flatnonzero(idx == k) for k in np.unique(idx)]
        groups = [g for g in groups if len(g)]
    out = {name: np.array([float(np.mean(np.asarray(v, dtype=float)[g])) for g in groups]) for name, v in columns.items()}
    out["force_kN"] = np.maximum(out["force_kN"], 0.0)
    return out


def curve_table(pen, step_mm: float = 0.02) -> dict:
    """The curve CSV's columns: depth_mm and force_kN of the push binned every ``step_mm`` (as
    :func:`binned_curve`: these two columns are the curve the CBR is read from), then the
    CURVE_COLUMNS binned alike, then the rows of the segments after the push (segment 1, 2, ...;
    :func:`binned_segment`). The hold after the push is not in it (the per-step table has it)."""
    n = len(pen.depth_mm)
    d, f = binned_curve(pen.depth_mm, pen.force_kN, step_mm)
    table = {"depth_mm": d, "force_kN": f}
    extra = [c for c in CURVE_COLUMNS if c != "segment"]
    binned = binned_columns(np.asarray(pen.depth_mm), {c: pen.table[c][:n] for c in extra}, step_mm)
    table.update({"time_s": binned["time_s"], "segment": np.zeros(len(d), dtype=int),
                  **{c: binned[c] for c in extra if c != "time_s"}})
    for seg in pen.segments:
        rows = slice(seg["first_row"], seg["first_row"] + seg["rows"])
        part = binned_segment(seg["kind"], {c: pen.table[c][rows] for c in ("depth_mm", "force_kN", *extra)})
        part["segment"] = np.full(len(part["depth_mm"]), seg["segment"], dtype=int)
        for c in table:
            table[c] = np.concatenate([table[c], part[c]])
    return table


def particle_density(sim) -> float:
    """Mean particle density of the balls of ``sim`` [kg/m^3] (mass-scaled where the preset scales)."""
    r = sim.radii()
    return float(np.mean(sim._field("mass") / (4.0 / 3.0 * math.pi * (r * r * r))))


def _highest_top(sim, r_min: float, r_max: float) -> float:
    pos = sim.positions()
    rad = sim.radii()
    rxy = np.hypot(pos[:, 0], pos[:, 1])
    sel = (rxy + rad >= r_min) & (rxy - rad <= r_max)
    return float(np.max(pos[sel, 2] + rad[sel])) if np.any(sel) else float(np.max(pos[:, 2] + rad))


def _stable_ring_mass(kn_max: float, dt: float, contacts: int) -> float:
    """The lightest ring that the time step integrates stably [kg]: omega dt <= 0.5 with
    omega^2 = N kn / m, on N = max(10, 2 x the contacts it rests on) contacts of the stiffest
    ball (kn_max [N/m], dt [s])."""
    return max(10, 2 * contacts) * kn_max * (2.0 * dt) ** 2


def light_ring_mass(inertia: float, blocks_mass_kg: float, stable_mass_kg: float, median_ball_kg: float) -> float:
    """The ring's mass while it presses [kg]: ``inertia`` x the load blocks' mass, at least the
    lightest stable ring and RING_OVER_BALL_MASS x the median ball it rests on; at most the
    blocks' mass, unless the time step needs a heavier ring."""
    light = max(inertia * blocks_mass_kg, RING_OVER_BALL_MASS * median_ball_kg)
    return max(min(light, blocks_mass_kg), stable_mass_kg)


def _median_mass_under(sim, r_min: float, r_max: float, z_ring: float) -> float:
    """Median mass of the balls the ring rests on [kg]: under the annulus r_min..r_max, their top
    within a quarter of their radius of the ring's face at z_ring; 0 when there are none."""
    pos = sim.positions()
    rad = sim.radii()
    rxy = np.hypot(pos[:, 0], pos[:, 1])
    sel = (rxy + rad >= r_min) & (rxy - rad <= r_max) & (pos[:, 2] + rad >= z_ring - 0.25 * rad)
    return float(np.median(sim._field("mass")[sel])) if np.any(sel) else 0.0


def _balls_replaced(observer, renumbering) -> None:
    """Tell an observer that keeps per-ball arrays (reference positions) how the ids changed."""
    hook = getattr(observer, "balls_replaced", None)
    if hook is not None:
        hook(renumbering)


def run_penetration(sim, config: PenetrationConfig, *, mould_radius_m: float, wall_params: dict,
                    observer=None, progress: bool = True, crushing=None) -> PenetrationResult:
    """Surcharge + indenter penetration on the specimen held by ``sim``.

    ``crushing``: a :class:`~taichi_cbr.engine.crushing.CrushingConfig` (or a ready
    :class:`~taichi_cbr.engine.crushing.Crusher`) to crush balls during the penetration and the
    hold (module docstring); None = no crushing. After a crushing event the time step is read
    again (the automatic step follows the fragments) and the steps left to the last depth
    are counted again.
    """
    from taichi_cbr.engine.crushing import Crusher, CrushingConfig

    if isinstance(crushing, CrushingConfig):
        crushing = Crusher(crushing)
    elif crushing is not None and not isinstance(crushing, Crusher):
        raise TypeError(f"crushing must be a CrushingConfig, a Crusher or None, got {type(crushing).__name__}")
    t_wall = time.perf_counter()
    balls_before = sim.n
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

    # surcharge ring: a dead weight of the load blocks' mass (on the scaled ring: the same stress)
    target = config.surcharge_stress_Pa
    area = config.surcharge_area_m2
    axis = np.array([0.0, 0.0, -1.0])
    z_ring = _highest_top(sim, ri, ro) + (SURCHARGE_START_GAP_M if target > 0 else 0.05)  # no load: a ring kept clear
    sim.add_wall_body("surcharge", walls.annulus(ro, ri, z_ring, config.surcharge_segments), **wall_params)
    # while it settles the ring has the load blocks' mass and approaches at most
    # SURCHARGE_MAX_SPEED_M_S; then (weight mode) it keeps its weight but takes the inertia of
    # config.surcharge_inertia x their mass, at most LIGHT_RING_MAX_SPEED_M_S and a wall step a step
    blocks_mass = target * area / G
    kn_max = float(np.max(sim._field("kn")))
    servo = StressServo(sim, "surcharge", ServoConfig(
        target_stress_Pa=target, area_m2=area, alpha=0.5, tolerance=SURCHARGE_TOLERANCE,
        max_speed_m_s=SURCHARGE_MAX_SPEED_M_S, update_interval=config.servo_update_steps,
        mass_kg=max(blocks_mass, _stable_ring_mass(kn_max, sim.dt, 0)) if config.surcharge_mode == "weight" else None))
    mass = servo.config.mass_kg  # while it settles
    t0 = sim.time_s
    max_wait = max(5.0 * config.surcharge_settle_time_s, 0.05)
    settle_steps = max(int(math.ceil(config.surcharge_settle_time_s / sim.dt)), 10)
    chunk = config.servo_update_steps * SURCHARGE_CHECK_UPDATES
    recent = []  # per-step ring stress of the last settle_steps steps
    settled, mean, contacts = target <= 0, 0.0, 0
    if target > 0:
        bar.stage("surcharge", max_wait)
        servo.engage()
        while True:
            loads = sim.run_recording(chunk, "surcharge")[:, 0]
            recent = (recent + list(-(loads[:, :3] @ axis) / area))[-settle_steps:]
            contacts = max(contacts, int(round(loads[-1, 3])))
            bar.advance_to(sim.time_s - t0)
            mean = float(np.mean(recent))
            settled = len(recent) == settle_steps and abs(mean - target) <= SURCHARGE_TOLERANCE * target
            if settled or sim.time_s - t0 >= max_wait:
                break
        if config.surcharge_mode == "weight" and config.surcharge_inertia < 1.0:
            servo.release()
            under = _median_mass_under(sim, ri, ro, float(sim.body_facets("surcharge")[..., 2].min()))
            servo = StressServo(sim, "surcharge", replace(
                servo.config, mass_kg=light_ring_mass(config.surcharge_inertia, blocks_mass,
                                                      _stable_ring_mass(kn_max, sim.dt, contacts), under),
                max_speed_m_s=min(LIGHT_RING_MAX_SPEED_M_S, MAX_WALL_STEP_FRACTION * float(np.min(sim.radii())) / sim.dt)))
            servo.engage()
    stages.append({"stage": "surcharge", "sim_time_s": sim.time_s - t0, "stress_Pa": mean,
                   "stress_averaged_over_s": len(recent) * sim.dt, "held": bool(settled),
                   "ring_mass_settling_kg": mass if mass is not None else blocks_mass,
                   "ring_mass_kg": servo.config.mass_kg if servo.config.mass_kg is not None else blocks_mass})
    observe("surcharge", f"surcharge · {mean / 1e3:.2f} kPa")

    # indenter: approach, then constant speed from first contact
    z_ind = _highest_top(sim, 0.0, rind) + 5e-4
    sim.add_wall_body("indenter", walls.closed_cylinder(rind, z_ind, config.indenter_height_m,
                                                        config.indenter_resolution), **wall_params)
    dt = sim.dt
    rho = particle_density(sim)
    va, v = config.approach_speed_m_s, config.speed_for_density(rho)
    step_limit = MAX_WALL_STEP_FRACTION * float(np.min(sim.radii()))
    if max(v, va) * dt > step_limit:
        raise ValueError(f"penetration speed {max(v, va) * 1e3:.4g} mm/s moves the indenter {max(v, va) * dt * 1e6:.3g} um "
                         f"per step ({dt:.3g} s), more than {MAX_WALL_STEP_FRACTION:.1%} of the smallest ball radius: "
                         f"the allowed range is (0, {step_limit / dt * 1e3:.4g}] mm/s")
    rec = int(config.record_interval_steps)
    depth, force, times, surcharge = [], [], [], []
    extra = {"surcharge_stress_kPa": [], "servo_velocity_mm_s": [], "servo_held": [], "kinetic_energy_J": [],
             "contact_count": [], "unbalanced_force_ratio": [], "segment": [], "surcharge_heave_mm": [],
             "base_force_kN": []}
    # the piston, the ring and (when the mould has one) the base, recorded after every step
    roles = ("indenter", "surcharge", "base") if "base" in sim.body_roles() else ("indenter", "surcharge")

    def ring_z():
        """Height of the ring's face [m] (read after a launch)."""
        return float(sim.body_facets("surcharge")[..., 2].min())
    if crushing is not None:
        extra["crushed_balls"] = []
    travel = (lambda: servo.travel()) if servo.engaged else (lambda: 0.0)
    track = {"z": z_ind, "contact_z": None, "done": 0, "recorded": 0, "travel": travel(),
             "dt": dt, "crushed_pending": 0, "first_crush_mm": None, "segment": 0, "ring_z": ring_z(),
             "ring_z0": None}

    def take(loads, speed, n_total):
        """Per-step records after first contact: depth, force, the stress on the surcharge ring
        (from the recorded ring loads), the ring's mean velocity over the launch, its heave (its
        height read after the launch, linear in time within it) and the balls' push on the base."""
        k = len(loads)
        if k == 0:
            return
        dt = track["dt"]  # the step of this launch (crushing events change it between launches)
        step = np.arange(1, k + 1)
        done = track["done"] + step
        z = track["z"] - speed * dt * step
        kept = np.flatnonzero((done % rec == 0) | (done >= n_total))
        stress = -(loads[kept, 1, :3] @ axis) / area
        surcharge.extend(stress)
        now = travel()
        stress_kPa = stress / 1e3
        velocity_mm_s = np.full(len(kept), (now - track["travel"]) / (k * dt) * 1e3)
        track["travel"] = now
        z_now = ring_z()
        heave = (track["ring_z"] + (z_now - track["ring_z"]) * (kept + 1) / k - track["ring_z0"]) * 1e3
        track["ring_z"] = z_now
        extra["surcharge_heave_mm"].extend(heave)
        extra["base_force_kN"].extend(-loads[kept, 2, 2] / 1e3 if len(roles) == 3 else [math.nan] * len(kept))
        extra["segment"].extend([track["segment"]] * len(kept))
        held_flags = np.zeros(len(kept), dtype=np.int32)  # set per window after the record (check_surcharge)
        depth.extend((track["contact_z"] - z[kept]) * 1e3)
        force.extend(loads[kept, 0, 2] / 1e3)
        t_end = sim.time_s
        times.extend(t_end - (k - 1 - kept) * dt)  # the engine's clock at those steps
        extra["surcharge_stress_kPa"].extend(stress_kPa)
        extra["servo_velocity_mm_s"].extend(velocity_mm_s)
        extra["servo_held"].extend(held_flags)
        for key in ("kinetic_energy_J", "contact_count", "unbalanced_force_ratio"):
            extra[key].extend([math.nan] * len(kept))
        if crushing is not None and len(kept):
            extra["crushed_balls"].extend([0] * len(kept))
            extra["crushed_balls"][-len(kept)] = track["crushed_pending"]
            track["crushed_pending"] = 0
        track["done"] += k
        track["z"] = float(z[-1])
        if len(kept):
            track["recorded"] = int(done[kept[-1]])

    def crush(n_total, penetrating):
        """The crushing check after a launch, when due; returns the steps of the stage (n_total;
        while ``penetrating``, counted again from the depth reached if the time step changed).
        The balls crushed count in the record's row of this step, or in the next row if this
        step has none."""
        if crushing is None or not crushing.due(sim):
            return n_total
        event = crushing.check(sim)
        if not event.crushed:
            return n_total
        if track["recorded"] == track["done"] and extra["crushed_balls"]:
            extra["crushed_balls"][-1] += event.crushed
        else:
            track["crushed_pending"] += event.crushed
        if track["first_crush_mm"] is None:
            track["first_crush_mm"] = (contact_z - track["z"]) * 1e3
        _balls_replaced(observer, event.renumbering)
        dt_new = sim.dt
        if dt_new != track["dt"]:
            track["dt"] = dt_new
            if penetrating:  # the steps to the last depth at the new step
                left = config.max_depth_mm * 1e-3 - (contact_z - track["z"])
                n_total = track["done"] + int(math.ceil(max(left, 0.0) / (v * dt_new)))
        return n_total

    # approach in launches of APPROACH_CHUNK_STEPS steps, loads recorded at every step: the
    # depth counts from the first step with an indenter contact; the rest of that launch (at
    # most APPROACH_CHUNK_STEPS - 1 steps at the approach speed) opens the curve
    sim.set_body_velocity("indenter", (0.0, 0.0, -va))
    t0 = sim.time_s
    bar.stage("indenter approach", None)
    while True:
        loads = sim.run_recording(APPROACH_CHUNK_STEPS, *roles)
        touching = np.flatnonzero(loads[:, 0, 3] > 0)
        z_before, track["ring_z"] = track["ring_z"], ring_z()
        if touching.size:
            first = int(touching[0])
            track["z"] -= va * dt * (first + 1)
            track["contact_z"] = track["z"]
            tail = loads[first + 1:]
            # the ring's height at the contact step (linear within the launch): heave 0 there
            track["ring_z0"] = z_before + (track["ring_z"] - z_before) * (first + 1) / APPROACH_CHUNK_STEPS
            track["ring_z"] = track["ring_z0"]
            break
        track["z"] -= va * dt * APPROACH_CHUNK_STEPS
        if z_ind - track["z"] > 0.05:
            raise RuntimeError("the indenter found no specimen surface within 50 mm")
    contact_z = track["contact_z"]
    stages.append({"stage": "approach", "sim_time_s": sim.time_s - t0 - len(tail) * dt})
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
        # one launch per diagnostics interval, or per LAUNCH_DEPTH_MM of depth if that is fewer
        # steps, ending at the next crushing check
        launch_most = max(int(LAUNCH_DEPTH_MM * 1e-3 / (v * track["dt"])), 1)
        k = min(diag_every - done % diag_every, n_steps - done, launch_most)
        if crushing is not None:
            k = min(k, crushing.steps_to_next_check(sim))
        take(sim.run_recording(k, *roles), v, n_steps)
        done = track["done"]
        if done % diag_every == 0 and track["recorded"] == done:  # diagnostics of the state after this step
            extra["kinetic_energy_J"][-1] = sim.kinetic_energy()
            extra["contact_count"][-1] = sim.contact_count()
            extra["unbalanced_force_ratio"][-1] = sim.unbalanced_force_ratio()
        if done % 2000 < k or done == n_steps:
            bar.advance_to(sim.time_s - t0, depth_mm=f"{depth[-1]:.2f}", force_kN=f"{force[-1]:.3f}")
        if done % observe_every < k:
            observe("penetration", f"penetration · depth {depth[-1]:.2f} mm · F = {force[-1]:.2f} kN")
        n_steps = crush(n_steps, True)  # after the diagnostics and frames of the state the record saw
    sim.set_body_velocity("indenter", (0.0, 0.0, 0.0))
    n_curve = len(depth)  # the force-depth curve; the hold's rows follow in the per-step table only
    depth_a, force_a, times_a = np.asarray(depth), np.asarray(force), np.asarray(times)
    stages.append({"stage": "penetration", "sim_time_s": sim.time_s - t0 + len(tail) * dt})
    moving = held = static_fraction = math.nan
    if config.hold_time_s > 0:  # indenter held still at the last depth, surcharge still servo-held
        n_hold = max(int(math.ceil(config.hold_time_s / track["dt"])), 10)
        bar.stage("hold", n_hold * track["dt"])
        t_hold = sim.time_s
        end = n_steps + n_hold
        while track["done"] < end:  # in launches ending at the crushing checks
            k = end - track["done"] if crushing is None else min(end - track["done"], crushing.steps_to_next_check(sim))
            take(sim.run_recording(k, *roles), 0.0, end)
            crush(end, False)
        n_hold_time = sim.time_s - t_hold
        bar.advance_to(n_hold_time)
        held_force = np.asarray(force[n_curve:])
        moving = force_at_depth(depth_a, force_a, float(depth_a[-1]) - 0.05, 0.1)
        held = float(np.mean(held_force[-max(len(held_force) // 10, 1):]))
        static_fraction = max(held, 0.0) / moving if moving > 0 else math.nan
        stages.append({"stage": "hold", "sim_time_s": n_hold_time, "moving_force_kN": moving,
                       "held_force_kN": held})
    n_hold_end = len(depth)  # the rows of the push and its hold; the segments' follow
    segments = []
    unload_from_mm = None
    for index, seg in enumerate(config.segments, start=1):
        track["segment"] = index
        first_row, t_seg = len(depth), sim.time_s
        notes = []
        if seg.kind == "hold":
            n_seg = max(int(math.ceil(seg.time_s / track["dt"])), 1)
            bar.stage(f"segment {index} {seg.label}", n_seg * track["dt"])
            end = track["done"] + n_seg
            while track["done"] < end:
                k = end - track["done"] if crushing is None else min(end - track["done"], crushing.steps_to_next_check(sim))
                take(sim.run_recording(k, *roles), 0.0, end)
                crush(end, False)
                bar.advance_to(sim.time_s - t_seg)
        else:
            speed = v if seg.speed_mm_s is None else seg.speed_mm_s * 1e-3
            if speed * track["dt"] > step_limit:
                raise ValueError(f"segment {index} ({seg.label}): speed {speed * 1e3:.4g} mm/s moves the piston "
                                 f"{speed * track['dt'] * 1e6:.3g} um per step, more than {MAX_WALL_STEP_FRACTION:.1%} "
                                 f"of the smallest ball radius: the allowed range is (0, "
                                 f"{step_limit / track['dt'] * 1e3:.4g}] mm/s")
            now_mm = (contact_z - track["z"]) * 1e3
            if seg.kind == "unload":
                unload_from_mm = now_mm
                goal = 0.0 if seg.force_kN is None else seg.force_kN
                bar.stage(f"segment {index} {seg.label}", now_mm * 1e-3 / speed)
                sim.set_body_velocity("indenter", (0.0, 0.0, speed))
                # short launches: the unload ends after the first launch with a step at the target force
                launch = max(int(UNLOAD_LAUNCH_DEPTH_MM * 1e-3 / (speed * track["dt"])), 1)
                reached = False
                while not reached:
                    left_mm = (contact_z - track["z"]) * 1e3
                    if left_mm <= 0.0:
                        notes.append(f"the piston rose back to the height of its first contact with "
                                     f"{force[-1]:.4g} kN on it, above the {goal:g} kN it was unloaded to")
                        break
                    k = min(launch, max(int(math.ceil(left_mm * 1e-3 / (speed * track["dt"]))), 1))
                    if crushing is not None:
                        k = min(k, crushing.steps_to_next_check(sim))
                    loads = sim.run_recording(k, *roles)
                    reached = bool(np.any(loads[:, 0, 2] / 1e3 <= goal))
                    take(loads, -speed, track["done"] + k)
                    crush(track["done"] + 1, False)
                    bar.advance_to(sim.time_s - t_seg, force_kN=f"{force[-1]:.3f}")
            else:  # push or reload: down to the segment's depth
                target_mm = seg.depth_mm if seg.depth_mm is not None else unload_from_mm
                bar.stage(f"segment {index} {seg.label}", max(target_mm - now_mm, 0.0) * 1e-3 / speed)
                sim.set_body_velocity("indenter", (0.0, 0.0, -speed))
                while True:
                    left = target_mm * 1e-3 - (contact_z - track["z"])
                    n_left = int(math.ceil(left / (speed * track["dt"]) - 1e-9))
                    if n_left <= 0:
                        break
                    k = min(n_left, max(int(LAUNCH_DEPTH_MM * 1e-3 / (speed * track["dt"])), 1))
                    if crushing is not None:
                        k = min(k, crushing.steps_to_next_check(sim))
                    take(sim.run_recording(k, *roles), speed, track["done"] + k)
                    crush(track["done"] + 1, False)
                    bar.advance_to(sim.time_s - t_seg, depth_mm=f"{depth[-1]:.2f}", force_kN=f"{force[-1]:.3f}")
                if seg.kind == "reload":
                    unload_from_mm = None
            sim.set_body_velocity("indenter", (0.0, 0.0, 0.0))
        rows = slice(first_row, len(depth))
        measure = segment_measures(seg.kind, depth[rows], force[rows], times[rows],
                                   _unload_start(segments) if seg.kind == "reload" else None)
        segments.append({"segment": index, "label": seg.label, "kind": seg.kind, "first_row": first_row,
                         "rows": len(depth) - first_row, "sim_time_s": sim.time_s - t_seg, "notes": notes,
                         **{key: val for key, val in measure.items() if key not in ("kind", "rows")}})
        stages.append({"stage": f"segment {index}", "label": seg.label, "sim_time_s": sim.time_s - t_seg})
    bar.close()
    servo.stop()
    # inertial number I = (v / (D/2)) d_mean sqrt(rho / p) at 5 mm (undefined, NaN, without force there)
    snap_r = sim.radii()
    p5 = force_at_depth(depth_a, force_a, 5.0) * 1e3 / (math.pi * rind**2)
    inertial = (v / rind) * 2.0 * float(np.mean(snap_r)) * math.sqrt(rho / p5) if p5 > 0 else math.nan
    table = {"time_s": np.asarray(times), "depth_mm": np.asarray(depth), "force_kN": np.asarray(force),
             **{key: np.asarray(val, dtype=np.int32 if key in ("servo_held", "crushed_balls", "segment") else np.float64)
                for key, val in extra.items()}}
    check = check_surcharge(table["depth_mm"][:n_hold_end], table["surcharge_stress_kPa"][:n_hold_end] * 1e3,
                            target, n_curve)
    if segments:
        check = _with_segment_windows(check, table["surcharge_stress_kPa"] * 1e3, segments)
    within = [abs(w["mean_Pa"] - target) <= SURCHARGE_TOLERANCE * target if target > 0 else True
              for w in check["windows"]]
    for w, ok in zip(check["windows"], within):  # servo_held: the row's window was held on average
        rows = np.zeros(len(depth), bool)
        if "segment" in w:
            rows[w["first_row"]:w["first_row"] + w["rows"]] = True
        elif w.get("hold"):
            rows[n_curve:n_hold_end] = True
        else:
            rows[:n_curve] = (table["depth_mm"][:n_curve] >= w["from_mm"]) & (table["depth_mm"][:n_curve] <= w["to_mm"])
        table["servo_held"][rows] = int(ok)
    crushing_summary = None
    if crushing is not None:
        crushing_summary = {**crushing.summary(), "balls_before": balls_before, "balls_after": sim.n,
                            "first_crushing_depth_mm": track["first_crush_mm"], "dt_s_after": sim.dt}
    return PenetrationResult(depth_a, force_a, times_a, np.asarray(surcharge), contact_z, v, inertial,
                             sim.time_s - t_sim0, time.perf_counter() - t_wall, n_steps, stages, table,
                             moving_force_kN=moving, held_force_kN=held, static_fraction=static_fraction,
                             crushing=crushing_summary,
                             renumberings=[e.renumbering for e in crushing.events] if crushing is not None else [],
                             surcharge_check=check, segments=segments)
