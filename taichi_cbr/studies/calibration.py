"""Calibration of micro-parameters against recorded penetration curves (paper section 4.2).

The paper calibrates the ball contact stiffness (kn = ks) of each size class by comparing the
virtual and the indoor force-depth curves: a coarse sweep (2e5, 2e6, 2e7, 2e8 N/m), then a
refinement (steps of 0.05e7 N/m for the 16 and 19 mm classes, bisection between 2e6 and 2e7
for the others) until the virtual curve is "within 5 %" of the lab curve. This module does
that, for the ball stiffness or (one at a time, or jointly by cyclic coordinate search) for
the ball friction, the wall stiffness and the wall friction.

Error measure (what "within 5 %" means here; :mod:`taichi_cbr.studies.lab_curve` computes it)
-----------------------------------------------------------------------------------------
* The lab curve is the recording (or the mean of replicate recordings, on the first one's
  depths; their spread is reported).
* **Depths that count: every recorded depth d with 1.0 mm <= d <= 8.0 mm** (``depth_range_mm``;
  with lab-like 0.5 mm readings that is 1.0, 1.5, ..., 8.0 mm = 15 depths). Depths below 1 mm are
  left out: near zero penetration the force tends to zero, the relative error is undefined and
  the seating of the piston dominates. A lab force <= 0 at a counted depth is an error.
* The virtual force at a recorded depth d is the simulated force smoothed over the window
  d +- w/2, w = 0.5 mm (``window_mm``, the readings' spacing): the value at d of a least-squares
  straight line through the simulated record (binned every 0.02 mm) in the window, clipped to
  0-8 mm (one-sided at 8 mm, where the line keeps a rising curve unbiased). A DEM force record
  jumps as contacts form and break; a lab load ring reads a smooth curve.
* Relative error at d: e(d) = (F_virtual(d) - F_lab(d)) / F_lab(d). Reported: **max |e|** and
  **mean |e|** over the counted depths (in %), and the bias
  ``sum F_virtual / sum F_lab - 1`` (its sign says whether the virtual curve is above or below).
* A fit is **within tolerance** when max |e| <= 5 % (the paper; ``tolerance_percent``). With
  replicate seeds the virtual curve is the mean over the seeds.
* Replicate seeds (``seeds=(1, 2, 3)``) give an **error band**: the standard deviation over the
  seeds of the per-seed error (pooled over the trials). A trial whose error is within the band of
  the best is reported as *not better than the scatter* (``indistinguishable_range``), and the
  refinement stops when both ends of the bracket match the lab curve within the scatter of the
  bias (``stopping_reason``). A fit is never claimed more precise than that band.

Search
------
1. Coarse sweep over the parameter's coarse values inside the range (stiffness: 2e5, 2e6, 2e7,
   2e8 N/m), all at once on the executor.
2. Bracket: two neighbouring values whose biases have opposite signs (the one holding the best
   trial when there are several). None: **no value in range fits**; :class:`NoFitInRange` is
   raised (after the files are written) with the best value found and the side to extend.
3. Refinement: bisection (geometric mean for stiffnesses) or fixed steps from the better end of
   the bracket (``method="steps"``, 0.05e7 N/m; ``"auto"`` uses steps for the 16 and 19 mm
   classes as the paper did). With more workers than seeds, several interior points are run
   per round.
4. Stop: max error within tolerance; bracket narrower than ``resolution`` (relative); both
   bracket ends within the seed scatter; trial budget ``max_trials``; steps reached the far end.

One formed specimen per seed is reused for every trial stiffness (``reuse_specimens=True``):
the specimen is formed once per seed at the forming stiffness (the starting parameters: the
paper's Table 3 value of the class unless given) and kept in the run store; each trial
restores it, sets the ball kn = ks, and runs surcharge and penetration. Parameters that act
during forming (friction, wall parameters) re-form the specimen for every trial. Because the
forming does depend on the stiffness (measured on the tiny preset: a specimen formed at 1e7 N/m
and softened to 2e5 N/m carries about twice the force of one formed at 2e5 N/m), the best
value is then **confirmed** on specimens formed at that value, and the verdict uses the
confirmation (``confirm=True``); ``reuse_specimens=False`` forms for every trial.

Resume: every simulation's result and every formed specimen is a file of the run store
(:mod:`taichi_cbr.studies.run_store`, ``store_dir``, default ``out_dir/store``); a calibration
run again with the same store reads them instead of running them again (the search is
deterministic, so it replays the same path), and so does a calibration, a diagnosis or a sweep
that needs the same specimen or simulation.

Outputs: ``calibration.json`` (calibrated value, the error at each counted depth, every
simulation with its parameters and error, the stopping reason) and ``calibration.png``.
"""

from __future__ import annotations

import collections.abc as _abc
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.io.files import publish
from taichi_cbr.io.files import write_json as _write_json
from taichi_cbr.io.provenance import provenance
from taichi_cbr.core.declarations import declarations as _declarations
from taichi_cbr.core.declarations import short_name
from taichi_cbr.lab.params import MicroParameters as _MicroParameters
from taichi_cbr.studies.errors import StudyError
from taichi_cbr.studies.lab_curve import (
    DEPTH_RANGE_MM,
    WINDOW_MM,
    CurveError,
    LabCurve,
    curve_error,
    error_from_samples,
    load_lab_curve,
)
from taichi_cbr.studies.run_store import Forming, Run, RunStore
from taichi_cbr.studies.run_store import params_record as _params_dict
from taichi_cbr.studies.run_store import spec_record as _spec_dict

__all__ = [
    "TOLERANCE_PERCENT",
    "DEPTH_RANGE_MM",
    "WINDOW_MM",
    "COARSE_STIFFNESS_N_PER_M",
    "PAPER_STEP_N_PER_M",
    "VALIDATION_TOLERANCE_PERCENT",
    "PARAMETERS",
    "CalibrationError",
    "NoFitInRange",
    "calibrate",
    "refinement_method",
    "validate",
    "load_calibrated_params",
]

TOLERANCE_PERCENT = 5.0
#: the paper's coarse sweep and refinement step of the ball stiffness (its declaration's)
COARSE_STIFFNESS_N_PER_M = _declarations(_MicroParameters)["ball_stiffness_N_per_m"].coarse
PAPER_STEP_N_PER_M = _declarations(_MicroParameters)["ball_stiffness_N_per_m"].step
STEP_CLASSES_MM = (16.0, 19.0)  # the paper refined these classes by fixed steps
VALIDATION_TOLERANCE_PERCENT = {"gradation-one": 5.0, "gradation-two": 15.0, "gradation-three": 10.0}
CALIBRATION_FORMAT = "taichi_cbr.calibration/1"


class CalibrationError(StudyError):
    """Bad input to a calibration: range, values, settings; a simulation it cannot do without."""


class NoFitInRange(RuntimeError):
    """No value in the search range brackets the lab curve; ``.result`` holds what was found."""

    def __init__(self, message: str, result: "CalibrationResult"):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class ParameterInfo:
    name: str
    field: str
    unit: str
    scale: str  # "log" or "linear"
    coarse: tuple
    minimum: float  # exclusive for log parameters, inclusive for linear ones
    penetration_only: bool
    step: float | None = None

    def check(self, value: float, what: str = "value") -> float:
        v = float(value)
        if not math.isfinite(v) or (self.scale == "log" and v <= 0) or v < self.minimum:
            bound = "> 0" if self.scale == "log" and self.minimum <= 0 else f">= {self.minimum:g}"
            raise CalibrationError(f"{self.name}: {what} {value!r} is out of bounds (must be {bound}"
                                   f"{' ' + self.unit if self.unit != '-' else ''})")
        return v

    def fmt(self, v: float) -> str:
        return f"{v:.4g} {self.unit}" if self.unit != "-" else f"{v:.4g}"


#: the parameters calibration may set on a formed specimen, without forming it again
REUSABLE_FIELDS = ("ball_stiffness_N_per_m",)


class _CalibrationParameters(_abc.Mapping):
    """Every registered parameter whose declaration has a calibration ``scale``, by its name without
    the unit (:func:`~taichi_cbr.core.declarations.short_name`): built from the parameter registry on first use (which loads
    the contact laws, and so Taichi; the CLI's parser only lists it for help or a bad name)."""

    def __init__(self):
        self._table = None

    def _load(self) -> dict:
        if self._table is None:
            from taichi_cbr.lab import registry

            quiet = "taichi" not in sys.modules and "ENABLE_TAICHI_HEADER_PRINT" not in os.environ
            if quiet:  # listing names for the CLI's help: no Taichi banner
                os.environ["ENABLE_TAICHI_HEADER_PRINT"] = "0"
            try:
                found = registry.entries()
            finally:
                if quiet:
                    del os.environ["ENABLE_TAICHI_HEADER_PRINT"]
            table = {}
            for field_name, e in found.items():
                d = e.declaration
                if d.scale is None:
                    continue
                name = short_name(field_name, d)
                table[name] = ParameterInfo(name, field_name, d.unit, d.scale, d.coarse,
                                            0.0 if d.low is None else float(d.low), field_name in REUSABLE_FIELDS,
                                            d.step)
            self._table = table
        return self._table

    def __getitem__(self, name):
        return self._load()[name]

    def __iter__(self):
        return iter(self._load())

    def __len__(self):
        return len(self._load())

    def __repr__(self):
        return f"PARAMETERS({', '.join(self._load())})"


PARAMETERS = _CalibrationParameters()


def _parameter(name: str) -> ParameterInfo:
    if name not in PARAMETERS:
        from taichi_cbr.lab import registry

        field_name = registry.canonical(name)  # a parameter's full name, or one of its aliases (said)
        for info in PARAMETERS.values():
            if info.field == field_name:
                return info
        raise CalibrationError(f"unknown parameter {name!r}; choose from {', '.join(PARAMETERS)}")
    return PARAMETERS[name]


# ----------------------------------------------------------------------------- helpers
def _store_dir(store_dir, out: Path | None) -> Path | None:
    """The run store's folder: ``store_dir``, else ``out/store`` (None without either)."""
    if store_dir is not None:
        return Path(store_dir)
    return None if out is None else out / "store"


def _say_default(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- trials
@dataclass
class Trial:
    """One trial value set, run on every seed; its error is that of the mean curve over the seeds."""

    index: int
    phase: str
    parameter: str
    values: dict
    error: CurveError
    per_seed: list
    objective: float
    band: float | None      # std over seeds of the per-seed objective (%)
    bias_band: float | None  # std over seeds of the per-seed bias (%)
    mean_curve: tuple = field(repr=False, default=None)
    reused_specimens: bool = True

    @property
    def value(self) -> float:
        return self.values[self.parameter]

    def to_dict(self) -> dict:
        d = {"index": self.index, "phase": self.phase, "parameter": self.parameter, "values": self.values,
             "max_error_percent": self.error.max_percent, "mean_error_percent": self.error.mean_percent,
             "bias_percent": self.error.bias_percent, "worst_depth_mm": self.error.worst_depth_mm,
             "objective_percent": self.objective, "seed_band_percent": self.band,
             "seed_bias_band_percent": self.bias_band, "reused_specimens": self.reused_specimens,
             "per_seed": self.per_seed}
        return d


class _Runner:
    """Runs trial values on every seed through the run store (:mod:`taichi_cbr.studies.run_store`)
    in ``store_dir`` (None: nothing kept on disk)."""

    GRID = np.round(np.arange(0.0, 8.0001, 0.05), 6)

    def __init__(self, lab, spec, protocol, base_params, seeds, executor, store_dir, penetration, window_mm,
                 objective, forming_stiffness, say):
        from taichi_cbr.lab.penetration import PenetrationConfig

        self.lab, self.spec, self.protocol = lab, spec, protocol
        self.base = base_params
        self.seeds = list(seeds)
        self.store = RunStore(store_dir, executor, say, "calibrate")
        self.penetration = penetration or PenetrationConfig()
        self.window = window_mm
        self.objective = objective
        self.forming_stiffness = forming_stiffness
        self.say = say
        self.trials: list[Trial] = []

    @property
    def counts(self) -> dict:
        """Simulations run and read from disk, specimens formed and read from disk, so far."""
        c = self.store.counts
        return {k: c[k] for k in ("simulations_run", "simulations_from_disk", "specimens_formed",
                                  "specimens_from_disk")}

    def params_for(self, values: dict):
        return self.base.with_values({PARAMETERS[n].field: v for n, v in values.items()})

    def run_of(self, params, seed: int, reuse: bool) -> Run:
        """The store's run of ``params`` on ``seed``: on the specimen formed at the forming stiffness
        (``reuse``), else formed with ``params`` in the same task."""
        if reuse:
            fparams = replace(params, ball_stiffness_N_per_m=self.forming_stiffness)
            return Run(Forming(self.spec, self.protocol, fparams, seed), params, self.penetration)
        return Run(Forming(self.spec, self.protocol, params, seed), params, self.penetration, in_one_task=True)

    # -- running
    def evaluate(self, values_list: list[dict], phase: str, parameter: str, reuse: bool) -> list[Trial]:
        jobs = []  # per (trial, seed): dict
        for i, values in enumerate(values_list):
            params = self.params_for(values)
            label = f"{phase} " + ", ".join(f"{n}={v:.6g}" for n, v in values.items())
            for seed in self.seeds:
                jobs.append({"trial": i, "seed": seed, "label": label, "run": self.run_of(params, seed, reuse)})
        if reuse:  # every specimen first: one that cannot be formed stops the calibration
            formed = self.store.form((j["label"], j["run"].forming) for j in jobs)
            for j in jobs:
                if isinstance(formed[j["run"].forming.key], Exception):
                    exc = formed[j["run"].forming.key]
                    raise CalibrationError(f"forming the specimen (seed {j['seed']}) failed: {exc}") from exc
        on_disk = {j["run"].key for j in jobs if self.store.run_path(j["run"]) is not None
                   and self.store.run_path(j["run"]).exists()}
        results = self.store.run([(j["label"], j["run"]) for j in jobs])
        for j, res in zip(jobs, results):
            if isinstance(res, Exception):
                raise CalibrationError(f"the simulation of {values_list[j['trial']]} (seed {j['seed']}) failed: "
                                       f"{type(res).__name__}: {res}") from res
            j.update(result=res, from_disk=j["run"].key in on_disk, run_key=j["run"].key)
        trials = []
        for i, values in enumerate(values_list):
            mine = [j for j in jobs if j["trial"] == i]
            trials.append(self._trial(values, mine, phase, parameter, reuse))
        return trials

    def _trial(self, values, jobs, phase, parameter, reuse) -> Trial:
        lab = self.lab
        per_seed, samples, curves = [], [], []
        for j in jobs:
            r = j["result"]
            d, f = np.asarray(r["depth_mm"]), np.asarray(r["force_kN"])
            err = curve_error(lab, d, f, self.window)
            samples.append(err.sim_kN)
            curves.append(np.interp(self.GRID, d, f))
            per_seed.append({"seed": j["seed"], "run_key": j.get("run_key"), "max_error_percent": err.max_percent,
                             "mean_error_percent": err.mean_percent, "bias_percent": err.bias_percent,
                             "from_disk": j["from_disk"], "penetration_wall_s": r["penetration"]["wall_time_s"],
                             "forming_wall_s": r["forming"]["wall_time_s"], "n_balls": r["forming"]["n_balls"],
                             "porosity": r["forming"]["porosity"], "cbr_percent": (r.get("cbr") or {}).get("cbr_percent")})
        mean = error_from_samples(lab.counted_depths_mm, lab.counted_force_kN, np.mean(samples, axis=0))
        key = "max_error_percent" if self.objective == "max" else "mean_error_percent"
        objs = [p[key] for p in per_seed]
        band = float(np.std(objs, ddof=1)) if len(objs) > 1 else None
        bias_band = float(np.std([p["bias_percent"] for p in per_seed], ddof=1)) if len(objs) > 1 else None
        t = Trial(len(self.trials) + 1, phase, parameter, dict(values), mean, per_seed, mean.objective(self.objective),
                  band, bias_band, (self.GRID, np.mean(curves, axis=0)), reuse)
        self.trials.append(t)
        return t

    def pooled(self, attr: str, trials=None) -> float | None:
        vals = [getattr(t, attr) for t in (trials or self.trials) if getattr(t, attr) is not None]
        return float(math.sqrt(np.mean(np.square(vals)))) if vals else None


# ----------------------------------------------------------------------------- search of one parameter
def _interior(info: ParameterInfo, lo: float, hi: float, m: int) -> list[float]:
    if info.scale == "log":
        return [float(lo * (hi / lo) ** (k / (m + 1))) for k in range(1, m + 1)]
    return [float(lo + (hi - lo) * k / (m + 1)) for k in range(1, m + 1)]


def _narrow(info: ParameterInfo, lo: float, hi: float, resolution: float) -> bool:
    if info.scale == "log":
        return hi / lo - 1.0 <= resolution
    return hi - lo <= resolution * max(abs(hi), abs(lo), 1e-12)


def _sign(t: Trial) -> int:
    return 0 if t.error.bias_percent == 0 else (1 if t.error.bias_percent > 0 else -1)


def _pick_bracket(trials: list[Trial]):
    """Neighbouring trials (sorted by value) with opposite bias signs; the pair with the best trial."""
    ts = sorted(trials, key=lambda t: t.value)
    pairs = [(a, b) for a, b in zip(ts, ts[1:]) if _sign(a) != _sign(b) or _sign(a) == 0]
    if not pairs:
        return None
    best = min(ts, key=lambda t: t.objective)
    holding = [p for p in pairs if best in p]
    return min(holding or pairs, key=lambda p: p[0].objective + p[1].objective)


@dataclass
class _Search:
    parameter: str
    trials: list
    best: Trial
    bracket: tuple | None
    stopping_reason: str
    out_of_range: str | None = None  # "below" / "above": the side to extend
    method: str = "bisection"


def _search(runner: _Runner, info: ParameterInfo, fixed: dict, coarse: list[float], lo: float, hi: float,
            method: str, step: float | None, tolerance: float, resolution: float, max_trials: int,
            per_round: int, reuse: bool) -> _Search:
    say = runner.say

    def run(values, phase):
        trials = runner.evaluate([{**fixed, info.name: v} for v in values], phase, info.name, reuse)
        for k, t in enumerate(trials):
            best = min(mine + trials[:k + 1], key=lambda x: x.objective)
            say(f"calibrate: trial {t.index} ({phase}) {info.name} = {info.fmt(t.value)}: max error "
                f"{t.error.max_percent:.1f} %, mean {t.error.mean_percent:.1f} %, bias {t.error.bias_percent:+.1f} %"
                + (f" (seed band {t.band:.1f} %)" if t.band is not None else "")
                + f" · best so far {info.fmt(best.value)} ({best.objective:.1f} %) · "
                f"{runner.counts['simulations_run']} simulations run, {runner.counts['simulations_from_disk']} from disk")
        mine.extend(trials)
        return trials

    mine: list[Trial] = []
    run(coarse, "coarse")
    best = min(mine, key=lambda t: t.objective)
    bracket = _pick_bracket(mine)
    if best.error.max_percent <= tolerance:
        return _Search(info.name, mine, best, None, f"within tolerance at the coarse value {info.fmt(best.value)}",
                       method=method)
    if bracket is None:
        side = "below" if _sign(best) > 0 else "above"
        return _Search(info.name, mine, best, None, "no bracket: the bias has the same sign at every value in range",
                       out_of_range=side, method=method)
    a, b = bracket
    reason = None
    if method == "steps":
        step = step or info.step or (hi - lo) / 10.0
        start, other = (a, b) if a.objective <= b.objective else (b, a)
        direction = 1.0 if other.value > start.value else -1.0
        prev = start
        j = 0
        while reason is None:
            if len(mine) >= max_trials:
                reason = f"trial budget spent ({max_trials} trials)"
                break
            nxt = []
            for _ in range(per_round):
                j += 1
                v = start.value + direction * j * step
                if (v - other.value) * direction >= -1e-12 * abs(other.value):
                    break
                nxt.append(float(v))
            if not nxt:
                reason = f"steps of {info.fmt(step)} reached the other end of the bracket {info.fmt(other.value)}"
                break
            for t in run(nxt, "steps"):
                if t.error.max_percent <= tolerance:
                    reason = f"within tolerance ({t.error.max_percent:.1f} % <= {tolerance:g} %)"
                    break
                if _sign(t) != _sign(start):
                    reason = (f"the bias changes sign between {info.fmt(prev.value)} and {info.fmt(t.value)} "
                              f"(step {info.fmt(step)})")
                    a, b = sorted((prev, t), key=lambda x: x.value)
                    break
                prev = t
        best = min(mine, key=lambda t: t.objective)
        return _Search(info.name, mine, best, (a.value, b.value), reason, method="steps")
    while True:
        best = min(mine, key=lambda t: t.objective)
        if best.error.max_percent <= tolerance:
            reason = f"within tolerance ({best.error.max_percent:.1f} % <= {tolerance:g} %)"
            break
        if _narrow(info, a.value, b.value, resolution):
            reason = (f"bracket {info.fmt(a.value)} - {info.fmt(b.value)} narrower than the resolution "
                      f"({resolution * 100:g} %)")
            break
        # the seeds' spread of the bias at the bracket ends: the spread far from the bracket (at 2e8 N/m a
        # specimen may give way, 122 % on single-9.5 with fast) says nothing about telling a from b apart
        bias_band = runner.pooled("bias_band", [a, b])
        if bias_band is not None and abs(a.error.bias_percent) <= bias_band and abs(b.error.bias_percent) <= bias_band:
            reason = (f"within the scatter: both bracket ends ({info.fmt(a.value)}, {info.fmt(b.value)}) match the "
                      f"lab curve within the seed-to-seed spread of the bias ({bias_band:.1f} %)")
            break
        if len(mine) >= max_trials:
            reason = f"trial budget spent ({max_trials} trials)"
            break
        m = max(1, min(per_round, max_trials - len(mine)))
        new = run(_interior(info, a.value, b.value, m), "bisection")
        seq = sorted([a, b] + new, key=lambda t: t.value)
        pairs = [(x, y) for x, y in zip(seq, seq[1:]) if _sign(x) != _sign(y) or _sign(x) == 0]
        if pairs:
            bestnew = min(seq, key=lambda t: t.objective)
            holding = [p for p in pairs if bestnew in p]
            a, b = (holding or pairs)[0]
    return _Search(info.name, mine, best, (a.value, b.value), reason, method="bisection")


def refinement_method(spec, parameter: str) -> str:
    """The paper's refinement for ``parameter`` of ``spec``: steps for the stiffness of the 16 and
    19 mm classes (single sizes 16-19 and 19-26.5 mm), bisection otherwise."""
    classes = spec.size_classes()
    if parameter == "ball_stiffness" and classes and all(
            any(abs(c.d_min_mm - s) < 1e-6 for s in STEP_CLASSES_MM) for c in classes):
        return "steps"
    return "bisection"


# ----------------------------------------------------------------------------- result
@dataclass
class CalibrationResult:
    status: str  # "fit", "no_fit", "out_of_range"
    message: str
    parameters: list
    calibrated: dict  # MicroParameters field -> value
    best: Trial
    confirmation: Trial | None
    trials: list
    searches: list
    stopping_reason: str
    tolerance_percent: float
    band_percent: float | None
    indistinguishable_range: dict
    counts: dict
    wall_s: float
    files: dict
    data: dict = field(repr=False, default_factory=dict)

    @property
    def value(self) -> float:
        """The calibrated value of the (first) parameter."""
        return self.calibrated[PARAMETERS[self.parameters[0]].field]

    @property
    def final_error(self) -> CurveError:
        return (self.confirmation or self.best).error


def _coarse_values(info: ParameterInfo, values, value_range):
    if values is not None:
        vs = sorted({info.check(v) for v in values})
        if len(vs) < 2:
            raise CalibrationError(f"{info.name}: give at least two coarse values, got {list(values)}")
    else:
        vs = list(info.coarse)
    if value_range is not None:
        if len(value_range) != 2:
            raise CalibrationError(f"{info.name}: the range is two values (from, to), got {value_range!r}")
        lo, hi = (info.check(v, "range end") for v in value_range)
        if not lo < hi:
            raise CalibrationError(f"{info.name}: the range must go from a lower to a higher value, got "
                                   f"{info.fmt(lo)} to {info.fmt(hi)}")
        if values is not None:
            outside = [v for v in vs if not lo <= v <= hi]
            if outside:
                raise CalibrationError(f"{info.name}: values {', '.join(info.fmt(v) for v in outside)} lie outside "
                                       f"the range {info.fmt(lo)} - {info.fmt(hi)}")
        else:
            vs = sorted({lo, hi, *[v for v in vs if lo < v < hi]})
    return vs, vs[0], vs[-1]


def calibrate(recording, spec, *, preset="fast", parameters: Sequence[str] = ("ball_stiffness",),
              base_params=None, seeds: Sequence[int] = (1,), values=None, value_range=None, method: str = "auto",
              step: float | None = None, tolerance_percent: float = TOLERANCE_PERCENT, resolution: float = 0.01,
              max_trials: int | None = None, window_mm: float = WINDOW_MM,
              depth_range_mm: tuple = DEPTH_RANGE_MM, objective: str = "max", reuse_specimens: bool = True,
              forming_stiffness=None, confirm: bool = True, cycles: int = 2, points_per_round: int | None = None,
              penetration=None, executor=None, out_dir=None, store_dir=None,
              progress: Callable[[str], None] | bool = True, plot: bool = True,
              raise_out_of_range: bool = True) -> CalibrationResult:
    """Calibrate ``parameters`` of ``spec`` against ``recording`` (see the module docstring).

    recording: a :class:`LabCurve`, a CSV path, or a list of replicate CSV paths.
    spec: the :class:`~taichi_cbr.lab.gradation.SpecimenSpec` (use a single-size specimen for the
        per-class stiffness). preset: forming preset name or protocol.
    parameters: names from :data:`PARAMETERS`; several = cyclic coordinate search (``cycles``).
    values / value_range: coarse values and search range for the (first) parameter, or a dict
        parameter -> list / (from, to). seeds: replicate seeds (>= 2 for an error band).
    method: "bisection", "steps" (``step``, default 0.05e7 N/m for the stiffness) or "auto".
    tolerance_percent: max relative error of a fit. resolution: relative bracket width to stop at.
    max_trials: trial budget per parameter search (default 12; 4 + 40 for steps).
    reuse_specimens: form once per seed at ``forming_stiffness`` (default: ``base_params``' ball
        stiffness, i.e. Table 3) and switch the stiffness per trial; ``confirm`` re-runs the best
        value on specimens formed at it and judges the fit on that.
    executor: an :class:`~taichi_cbr.studies.executor.Executor` (default: local process pool, closed at the end).
    out_dir: where calibration.json / .png go (None: not written). store_dir: the run store of
        simulations and formed specimens (default ``out_dir/store``; None for both: nothing kept,
        no resume), shared with every study that points at it (keyed by every input).
    Raises :class:`NoFitInRange` (single parameter, no bracket) after writing the outputs, unless
    ``raise_out_of_range`` is False; :class:`CalibrationError` for bad input.
    """
    from taichi_cbr.studies.executor import get_executor
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.specimen import get_protocol

    t0 = time.perf_counter()
    say = _say_default if progress is True else (progress or (lambda _m: None))
    lab = recording if isinstance(recording, LabCurve) else load_lab_curve(recording, depth_range_mm)
    parameters = list(parameters)
    if not parameters:
        raise CalibrationError("name at least one parameter to calibrate")
    infos = [_parameter(p) for p in parameters]
    if len(set(parameters)) != len(parameters):
        raise CalibrationError(f"a parameter is named twice: {parameters}")
    if objective not in ("max", "mean"):
        raise CalibrationError(f"objective must be 'max' or 'mean', got {objective!r}")
    if method not in ("auto", "bisection", "steps"):
        raise CalibrationError(f"method must be auto, bisection or steps, got {method!r}")
    if not (tolerance_percent > 0 and math.isfinite(tolerance_percent)):
        raise CalibrationError(f"tolerance must be a positive percentage, got {tolerance_percent!r}")
    if not resolution > 0:
        raise CalibrationError(f"resolution must be > 0, got {resolution!r}")
    if window_mm < 0:
        raise CalibrationError(f"window must be >= 0 mm, got {window_mm!r}")
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise CalibrationError(f"seeds must be distinct integers, got {seeds}")
    if step is not None and not step > 0:
        raise CalibrationError(f"step must be > 0, got {step!r}")

    def per_param(arg, info, first):
        if isinstance(arg, Mapping):
            return arg.get(info.name)
        return arg if first else None

    plan = []
    for k, info in enumerate(infos):
        coarse, lo, hi = _coarse_values(info, per_param(values, info, k == 0), per_param(value_range, info, k == 0))
        plan.append((info, coarse, lo, hi))
    protocol = get_protocol(preset) if isinstance(preset, str) else preset
    base = base_params or MicroParameters()
    if forming_stiffness is None:
        forming_stiffness = base.ball_stiffness_N_per_m
    classes = spec.size_classes()
    own = executor is None
    executor = executor or get_executor()
    out = Path(out_dir) if out_dir is not None else None
    store_dir = _store_dir(store_dir, out)
    runner = _Runner(lab, spec, protocol, base, seeds, executor, store_dir, penetration, window_mm, objective,
                     forming_stiffness, say)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    per_round = points_per_round or max(1, min(3, executor.n_workers // len(seeds)))
    searches: list[_Search] = []
    current: dict = {}
    confirmation = None
    confirmation_failed = None
    try:
        say(f"calibrate: {spec.name} · preset {protocol.name} · {', '.join(parameters)} · seeds "
            f"{', '.join(map(str, seeds))} · error at {lab.describe_depths()} · on {executor.describe()}")
        n_cycles = 1 if len(infos) == 1 else max(1, int(cycles))
        for cycle in range(n_cycles):
            for info, coarse, lo, hi in plan:
                fixed = {n: v for n, v in current.items() if n != info.name}
                m = refinement_method(spec, info.name) if method == "auto" else method
                budget = max_trials or (len(coarse) + 40 if m == "steps" else 12)
                s = _search(runner, info, fixed, coarse, lo, hi, m, step, tolerance_percent, resolution, budget,
                            per_round, reuse_specimens and info.penetration_only)
                searches.append(s)
                current[info.name] = s.best.value
            best_now = min(runner.trials, key=lambda t: t.objective)
            if best_now.error.max_percent <= tolerance_percent:
                break
        best = min(runner.trials, key=lambda t: t.objective)
        current = dict(best.values)
        last = searches[-1]
        if confirm and best.reused_specimens and not (len(infos) == 1 and last.out_of_range):
            say(f"calibrate: confirming {', '.join(f'{n} = {PARAMETERS[n].fmt(v)}' for n, v in current.items())} on "
                "specimens formed at that value")
            try:
                confirmation = runner.evaluate([current], "confirmation", infos[0].name, False)[0]
            except CalibrationError as exc:  # e.g. the specimen cannot be formed at that stiffness
                confirmation_failed = str(exc)
                say(f"calibrate: confirmation failed: {exc}")
            else:
                say(f"calibrate: confirmation: max error {confirmation.error.max_percent:.1f} %, mean "
                    f"{confirmation.error.mean_percent:.1f} %, bias {confirmation.error.bias_percent:+.1f} %")
    finally:
        if own:
            executor.close()

    # ------------------------------------------------------------------ verdict
    info0 = infos[0]
    band = runner.pooled("band")
    search_trials = [t for t in runner.trials if t.phase != "confirmation"]
    final = confirmation or best
    near = [t for t in search_trials if band is not None and t.objective <= best.objective + band] or [best]
    indist = {}
    for info in infos:
        vs = [t.values[info.name] for t in near if info.name in t.values]
        if vs:
            indist[info.name] = [min(vs), max(vs)]
    values_text = ", ".join(f"{n} = {PARAMETERS[n].fmt(v)}" for n, v in current.items())
    measure = (f"max error {final.error.max_percent:.1f} % (mean {final.error.mean_percent:.1f} %) at "
               f"{lab.describe_depths()}")
    notes = []
    if len(seeds) < 2:
        notes.append("one seed: no error band (give several --seeds to see the scatter of the simulation itself)")
    elif band is not None and band > tolerance_percent:
        notes.append(f"the seed-to-seed scatter of the error ({band:.1f} %) exceeds the tolerance "
                     f"({tolerance_percent:g} %): values in {', '.join(f'{n} {PARAMETERS[n].fmt(a)} - {PARAMETERS[n].fmt(b)}' for n, (a, b) in indist.items())} "
                     "are not distinguishable from the best")
    if confirmation is not None:
        notes.append(f"searched on specimens formed at ball stiffness {forming_stiffness or 'Table 3'}"
                     f"{' N/m' if isinstance(forming_stiffness, (int, float)) else ''} and switched per trial; "
                     f"the verdict uses the confirmation on specimens formed at the calibrated value "
                     f"(search error {best.error.max_percent:.1f} %, confirmed {confirmation.error.max_percent:.1f} %)")
    if confirmation_failed:
        notes.append(f"the confirmation on specimens formed at the calibrated value failed ({confirmation_failed}); "
                     "the verdict uses the search on the reused specimens")
    stopping = last.stopping_reason
    if len(infos) == 1 and last.out_of_range:
        status = "out_of_range"
        sign = "more" if last.out_of_range == "below" else "less"
        ts = sorted(last.trials, key=lambda t: t.value)
        message = (f"no value of {info0.name} in {info0.fmt(ts[0].value)} - {info0.fmt(ts[-1].value)} fits: every "
                   f"value gives {sign} force than the recording (bias {ts[0].error.bias_percent:+.0f} % to "
                   f"{ts[-1].error.bias_percent:+.0f} %); the best found is {info0.fmt(best.value)} with "
                   f"max error {best.error.max_percent:.1f} %; search {last.out_of_range} this range "
                   f"(--range / --values)")
    elif final.error.max_percent <= tolerance_percent:
        status = "fit"
        message = f"{values_text} fits within {tolerance_percent:g} %: {measure}"
    else:
        status = "no_fit"
        message = (f"no value in range fits within {tolerance_percent:g} %: the best found is {values_text} with "
                   f"{measure}; stopped: {stopping}")
    calibrated = {PARAMETERS[n].field: v for n, v in current.items()}
    if set(calibrated) - set(base.to_dict()):  # contact-model parameters: name their model too
        calibrated = {"contact_model": base.contact_model, **calibrated}
    per_class = None
    if "ball_stiffness" in current:
        per_class = {f"{c.d_min_mm:g}": current["ball_stiffness"] for c in classes}
    result = CalibrationResult(status, message, parameters, calibrated, best, confirmation, list(runner.trials),
                               searches, stopping, tolerance_percent, band, indist, dict(runner.counts),
                               time.perf_counter() - t0, {})
    result.data = {
        "format": CALIBRATION_FORMAT, "package": "taichi_cbr", "package_version": __version__,
        "made_with": provenance(), "status": status, "message": message, "stopping_reason": stopping, "notes": notes,
        "specimen": {**_spec_dict(spec), "classes_lower_mm": [c.d_min_mm for c in classes],
                     "classes": [c.label for c in classes]},
        "preset": protocol.name, "seeds": seeds, "parameters": parameters,
        "calibrated": calibrated, "per_class_ball_stiffness_N_per_m": per_class,
        "base_params": _params_dict(base), "final_params": _params_dict(runner.params_for(current)),
        "error_measure": {
            "definition": "relative force difference (F_virtual - F_lab) / F_lab at every recorded depth d with "
                          f"{lab.depth_range_mm[0]:g} mm <= d <= {lab.depth_range_mm[1]:g} mm; F_virtual = value "
                          f"at d of a least-squares line through the simulated force over d +- {window_mm / 2:g} mm "
                          "(clipped to 0-8 mm), mean over the seeds; max and mean of |error|; "
                          "bias = sum F_virtual / sum F_lab - 1",
            "depth_range_mm": list(lab.depth_range_mm), "counted_depths_mm": lab.counted_depths_mm.tolist(),
            "window_mm": window_mm, "objective": objective, "tolerance_percent": tolerance_percent},
        "recordings": list(lab.paths), "lab_spread_percent": lab.spread_percent,
        "best": {**best.to_dict(), "curve_error": best.error.to_dict()},
        "confirmation": None if confirmation is None else {**confirmation.to_dict(),
                                                           "curve_error": confirmation.error.to_dict()},
        "confirmation_failed": confirmation_failed,
        "final_error": final.error.to_dict(),
        "scatter": {"seed_band_percent": band, "seed_bias_band_percent": runner.pooled("bias_band"),
                    "indistinguishable_range": indist,
                    "meaning": "standard deviation over the seeds of the per-seed error (pooled over the trials); "
                               "trials within this band of the best are not distinguishable from it"},
        "search": [{"parameter": s.parameter, "method": s.method, "stopping_reason": s.stopping_reason,
                    "bracket": s.bracket, "out_of_range": s.out_of_range, "best_value": s.best.value,
                    "trials": [t.index for t in s.trials]} for s in searches],
        "settings": {"method": method, "step": step, "resolution": resolution, "max_trials": max_trials,
                     "reuse_specimens": reuse_specimens, "forming_stiffness_N_per_m": forming_stiffness,
                     "confirm": confirm, "cycles": cycles, "points_per_round": per_round,
                     "penetration": asdict(runner.penetration), "executor": executor.name,
                     "store_dir": None if store_dir is None else str(store_dir)},
        "trials": [t.to_dict() for t in runner.trials],
        "counts": dict(runner.counts), "wall_s": result.wall_s,
    }
    if out is not None:
        _write_json(out / "calibration.json", result.data)
        result.files["calibration_json"] = str(out / "calibration.json")
        if plot:
            _plot(out / "calibration.png", lab, runner.trials, best, confirmation,
                  f"{spec.name} · {protocol.name} · {values_text} · {status}", info0)
            result.files["calibration_png"] = str(out / "calibration.png")
    say(f"calibrate: {status}: {message}")
    if status == "out_of_range" and raise_out_of_range:
        raise NoFitInRange(message, result)
    return result


def _plot(path: Path, lab: LabCurve, trials, best, confirmation, title: str, info: ParameterInfo | None,
          best_label: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.8), dpi=110)
    coarse = [t for t in trials if t.phase == "coarse"]
    cmap = plt.get_cmap("viridis")
    for k, t in enumerate(sorted(coarse, key=lambda t: t.value)):
        g, f = t.mean_curve
        ax.plot(g, f, color=cmap(k / max(1, len(coarse) - 1)), lw=0.9, alpha=0.8,
                label=f"coarse {info.fmt(t.value)} (max {t.error.max_percent:.0f} %)")
    g, f = best.mean_curve
    label = best_label or f"best {info.fmt(best.value)} (max {best.error.max_percent:.1f} %)"
    ax.plot(g, f, color="#c0392b", lw=2.0, label=label)
    if confirmation is not None:
        g, f = confirmation.mean_curve
        ax.plot(g, f, "--", color="#c0392b", lw=1.4,
                label=f"confirmed, formed at it (max {confirmation.error.max_percent:.1f} %)")
    ax.errorbar(lab.depth_mm, lab.force_kN, yerr=lab.std_kN if len(lab.paths) > 1 else None, fmt="o", ms=3.5,
                color="black", capsize=2, label="lab" + (f" (mean of {len(lab.paths)})" if len(lab.paths) > 1 else ""),
                zorder=5)
    lo, hi = lab.depth_range_mm
    ax.axvspan(0, lo, color="#dddddd", alpha=0.5, lw=0)
    ax.set_xlabel("penetration depth (mm)")
    ax.set_ylabel("penetration force (kN)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_xlim(0, max(hi, 8.0))
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".png")
    os.close(fd)
    fig.savefig(tmp)
    plt.close(fig)
    publish(tmp, path)


# ----------------------------------------------------------------------------- validation
def load_calibrated_params(paths, base=None):
    """MicroParameters from calibration.json files (per-class stiffness merged) or plain JSON files.

    A plain JSON file holds MicroParameters fields, e.g. ``{"ball_stiffness_N_per_m": {"4.75": 8.8e6,
    "9.5": 9.8e6}, "ball_friction": 0.5}``. Two files giving different values for the same class
    or parameter are an error.
    """
    from taichi_cbr.lab.params import MicroParameters

    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    base = base or MicroParameters()
    per_class: dict[float, float] = {}
    scalars: dict = {}
    from taichi_cbr.lab import registry

    fields = (set(base.to_dict()) - {"contact_parameters"}) | set(registry.entries())
    for p in paths:
        try:
            data = json.loads(Path(p).read_text())
        except FileNotFoundError:
            raise CalibrationError(f"{p}: file not found") from None
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"{p}: not a JSON file ({exc})") from None
        if not isinstance(data, dict):
            raise CalibrationError(f"{p}: expected a JSON object")
        if data.get("format") == CALIBRATION_FORMAT:
            items = dict(data.get("calibrated") or {})
            if data.get("per_class_ball_stiffness_N_per_m"):
                items["ball_stiffness_N_per_m"] = data["per_class_ball_stiffness_N_per_m"]
        else:
            items = data
        for key, value in items.items():
            if key not in fields:
                raise CalibrationError(f"{p}: unknown parameter {key!r}; known: {', '.join(sorted(fields))}")
            if key == "ball_stiffness_N_per_m" and isinstance(value, dict):
                for size, k in value.items():
                    s = float(size)
                    if s in per_class and per_class[s] != float(k):
                        raise CalibrationError(f"{p}: the {s:g} mm class has two calibrated stiffnesses "
                                               f"({per_class[s]:g} and {float(k):g} N/m)")
                    per_class[s] = float(k)
            else:
                if key in scalars and scalars[key] != value:
                    raise CalibrationError(f"{p}: {key} is given twice with different values ({scalars[key]} and {value})")
                scalars[key] = value
    if per_class:
        if "ball_stiffness_N_per_m" in scalars:
            raise CalibrationError("a uniform ball stiffness and per-class stiffnesses are both given")
        scalars["ball_stiffness_N_per_m"] = per_class
    try:
        return base.with_values(scalars)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"parameters from {', '.join(map(str, paths))}: {exc}") from None


def validate(recording, spec, params, *, preset="fast", seeds: Sequence[int] = (1,), tolerance_percent=None,
             window_mm: float = WINDOW_MM, depth_range_mm: tuple = DEPTH_RANGE_MM, penetration=None, executor=None,
             out_dir=None, store_dir=None, progress: Callable[[str], None] | bool = True, plot: bool = True) -> dict:
    """Run ``spec`` with ``params`` (e.g. calibrated per-class values) and compare with the recording.

    Tolerance default: the paper's for its gradations (one 5 %, two 15 %, three 10 %), else 5 %.
    Returns (and writes to ``out_dir/validation.json``) the error, the tolerance and the verdict
    ``within_tolerance``. store_dir: the run store (default ``out_dir/store``, as :func:`calibrate`).
    """
    from taichi_cbr.studies.executor import get_executor
    from taichi_cbr.lab.specimen import get_protocol

    t0 = time.perf_counter()
    say = _say_default if progress is True else (progress or (lambda _m: None))
    lab = recording if isinstance(recording, LabCurve) else load_lab_curve(recording, depth_range_mm)
    tol = tolerance_percent if tolerance_percent is not None else VALIDATION_TOLERANCE_PERCENT.get(spec.name,
                                                                                                   TOLERANCE_PERCENT)
    protocol = get_protocol(preset) if isinstance(preset, str) else preset
    own = executor is None
    executor = executor or get_executor()
    store_dir = _store_dir(store_dir, None if out_dir is None else Path(out_dir))
    runner = _Runner(lab, spec, protocol, params, list(seeds), executor, store_dir, penetration, window_mm, "max", params.ball_stiffness_N_per_m, say)
    try:
        say(f"validate: {spec.name} · preset {protocol.name} · seeds {', '.join(map(str, seeds))} · on "
            f"{executor.describe()}")
        trial = runner.evaluate([{}], "validation", "-", False)[0]
    finally:
        if own:
            executor.close()
    ok = trial.error.max_percent <= tol
    verdict = "within" if ok else "outside"
    message = (f"{spec.name}: max error {trial.error.max_percent:.1f} % (mean {trial.error.mean_percent:.1f} %, bias "
               f"{trial.error.bias_percent:+.1f} %) at {lab.describe_depths()}: {verdict} the tolerance {tol:g} %")
    data = {"format": "taichi_cbr.validation/1", "package_version": __version__, "made_with": provenance(),
            "specimen": _spec_dict(spec),
            "preset": protocol.name, "seeds": list(seeds), "params": _params_dict(params),
            "tolerance_percent": tol, "within_tolerance": ok, "message": message,
            "seed_band_percent": trial.band, "recordings": list(lab.paths),
            "curve_error": trial.error.to_dict(), "per_seed": trial.per_seed, "counts": dict(runner.counts),
            "store_dir": None if store_dir is None else str(store_dir),
            "wall_s": time.perf_counter() - t0}
    if out_dir is not None:
        out = Path(out_dir)
        _write_json(out / "validation.json", data)
        if plot:
            _plot(out / "validation.png", lab, [], trial, None,
                  f"validation · {spec.name} · {protocol.name} · {verdict} the tolerance {tol:g} %", None,
                  best_label=f"virtual, mean of {len(list(seeds))} seed(s) (max error {trial.error.max_percent:.1f} %)")
    say(f"validate: {message}")
    return data
