"""Diagnosis of a mismatch between a simulation and a recording: locate it, name the physics left out.

Steps (``taichi-cbr diagnose``; docs/diagnosis.md):

1. **Baseline and its scatter.** The given model (``MicroParameters()`` and the preset's
   ``FormingProtocol`` unless ``--params`` / ``--set`` change them) is run on S seeds; the
   baseline's formed specimens are the common random numbers of every later run. The seed curves
   at the counted depths give the envelope and its covariance
   (:func:`~taichi_cbr.studies.signatures.seed_envelope`); the recording's noise comes from its
   replicates, else its high-frequency residual, at least 2 %. With ``recorded_porosity`` (the
   lab's measured porosity of the specimen) the baseline is formed to that porosity first, and
   density is no candidate.
2. **Locate.** z(d) per depth, the depth ranges where |z| > 2, and the signature features of the
   recording against the seeds' band (:func:`~taichi_cbr.studies.signatures.feature_bands`).
3. **Candidates** (:mod:`taichi_cbr.studies.candidates`), ordered by how well their declared
   signature matches the departures. Simulated candidates run a fixed grid of values on every
   seed (penetration-only ones on the baseline's formed specimens), through the executor; every
   run is a file keyed by a hash of its inputs, so a rerun (or another recording of the same
   specimen) reads them back. The fit interpolates the seed curves linearly (in log value for a
   log range) between grid values and fits a common force factor in closed form where the
   candidate declares one; post-processing candidates transform the baseline's seed curves.
4. **The verdict** (:mod:`~taichi_cbr.studies.explanations`). chi^2 under the covariance of the seed
   scatter plus the recording noise, scaled by the factor the held-out (or null) seeds give
   (their mean baseline chi^2 / n, at least 1); BIC = chi^2 + k ln n (n counted depths, k fitted
   parameters; the baseline has k = 0). Every hypothesis (the baseline, each candidate, a smooth
   discrepancy in depth that no candidate has) gets a posterior probability from its approximate
   evidence (exp(-BIC / 2); the discrepancy's exact for its Gaussian prior) and its class's prior
   mass (``DiagnosisConfig.baseline_prior`` for the baseline, the rest shared); the verdict is the smallest set holding 90 %: ``explained`` (one candidate alone),
   ``within`` (the baseline in the set), ``unexplained`` (the discrepancy most probable) or
   ``ambiguous``. A recording outside the band of one fresh effect-free specimen (95 % per depth, from
   the seeds and null seeds: :func:`~taichi_cbr.studies.signatures.prediction_half_width`) at half
   of the counted depths or more rules the baseline out. The **threshold criterion** is kept beside it (``threshold_verdict``):
   a candidate passes when its BIC is lower than the baseline's by at least
   ``accept_delta_bic`` (6: "strong") and by more than it reaches on any held-out seed (S >= 3:
   each seed's baseline curve as an effect-free recording against the other seeds; or, with
   ``null_seeds``, on every effect-free specimen of those seeds against all S; its RMSE cut must
   also exceed the cut it reaches there; ``held_out_rule`` reads these), lower than that of a
   common force factor alone by at least ``nested_delta_bic`` (2) when it fits such a factor too,
   and its paired per-seed misfit (same seeds, same specimens, each seed's curve with its own
   force factor) is lower than the baseline's, in chi^2 and in RMSE, on more than half of the
   seeds, and its RMSE is lower than the baseline's.
5. **Result**: ``diagnosis.json`` (:func:`write_diagnosis_json`), ``diagnosis.png``, a summary on
   the terminal; ``taichi-cbr diagnose`` then writes ``report.html`` from them
   (:mod:`taichi_cbr.studies.report`).

Every simulation and formed specimen goes through the run store (:mod:`taichi_cbr.studies.run_store`)
in ``store_dir`` (default ``out_dir/store``): a diagnosis finds what a sweep or a calibration
pointed at the same folder has formed or run with the same inputs. The runs before the fit are
listed by :func:`~taichi_cbr.studies.diagnosis_runs.diagnosis_jobs` and depend on no recording: with
``library`` (:mod:`taichi_cbr.studies.library`) they are read from a library built once per
specimen, and nothing is simulated unless the confirmations are asked for.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from taichi_cbr.lab.lab_facts import combined_porosity, read_lab_facts
from taichi_cbr.studies import lab_knowledge as knowledge
from taichi_cbr.studies import confirmation as conf
from taichi_cbr.studies import deciding
from taichi_cbr.studies import evidence as ev
from taichi_cbr.studies import explanations as expl
from taichi_cbr.studies import pairs
from taichi_cbr.studies import signatures as sig
from taichi_cbr.studies.candidates import BaseSetup, Candidate, RunSetup, baseline_speed, get_candidates
from taichi_cbr.studies.diagnosis_report import diagnosis_record as _record
from taichi_cbr.studies.diagnosis_report import fmt_fitted as _fmt_value
from taichi_cbr.studies.diagnosis_report import plot_confirmations
from taichi_cbr.studies.diagnosis_report import plot_diagnosis as _plot
from taichi_cbr.studies.diagnosis_report import summary_lines, write_diagnosis_json
from taichi_cbr.studies.diagnosis_runs import Runs as _Runs
from taichi_cbr.studies.diagnosis_runs import baseline_jobs, candidate_grids, candidate_jobs, grid_label
from taichi_cbr.studies.diagnosis_runs import simulated_curves
from taichi_cbr.studies.errors import StudyError
from taichi_cbr.studies.lab_curve import LabCurve, load_lab_curve, sample_curve
from taichi_cbr.studies.library import Library, LibraryError, LibraryRuns, library_settings
from taichi_cbr.studies.library import open_library as _open_library

__all__ = ["DiagnosisError", "DiagnosisConfig", "DiagnosisResult", "diagnose", "rmse_percent", "simulated_curves",
           "summary_lines", "VERDICTS", "THRESHOLD_VERDICTS", "HELD_OUT_RULES"]

VERDICTS = expl.VERDICTS  # the posterior set's verdict (explanations.verdict_of)
THRESHOLD_VERDICTS = ("explained", "within_scatter", "unexplained")  # the threshold criterion's, diagnosis.json
HELD_OUT_RULES = ("max", "scaled", "median", "median_cut")


class DiagnosisError(StudyError):
    """Bad input to a diagnosis, or a baseline that cannot be run."""


@dataclass(frozen=True)
class DiagnosisConfig:
    """Settings of a diagnosis.

    seeds: replicate seeds (>= 2, distinct); candidates: names from the candidate table (None:
    all); depth_range_mm: the counted recorded depths [mm] (from 0.5 mm, unlike calibrate's 1 mm:
    the misfit is in force, not relative force, so small forces are no problem, and the first
    millimetre carries the seating); window_mm: smoothing window of the
    simulated force at a recorded depth [mm] (as in calibrate); noise_fraction: the least relative
    noise of a recording [-]; accept_delta_bic / nested_delta_bic: the criterion (module
    docstring); max_simulated_candidates: simulate only the best-matching ones (None: all);
    held_out_rule: how the held-out seeds set a candidate's threshold: ``"max"``, the largest dBIC
    it reaches on a held-out seed; ``"scaled"``, each held-out seed's dBIC divided by that seed's
    baseline chi^2 / n (at least 1): a seed far from the other S - 1 (their band is narrow) is
    first scaled to an effect-free misfit, so that it alone cannot set the threshold; ``"median"``,
    the median of the held-out seeds' dBIC and RMSE cut; ``"median_cut"``, the largest dBIC and the
    median RMSE cut (a cut is a ratio: a held-out seed that lies near the mean, with a small
    baseline RMSE, reaches a large one while its dBIC stays small);
    null_seeds: seeds (distinct from ``seeds``) of effect-free baseline specimens that are each
    diagnosed like the recording, against the envelope of all ``seeds``, to set the thresholds in
    place of the held-out seeds (empty: the held-out seeds, leave-one-seed-out);
    recorded_porosity: the porosity the lab measured on the recorded specimen (from its dry
    density and the grains' density) [-], in (0.2, 0.8), or None: the baseline is then formed at
    the target that brings the seeds' mean porosity to it (the default baseline's specimens,
    formed on every seed (not penetrated) or read from disk, show how far forming lands from the
    specimen's own target), and density is no candidate. Forming scatter alone
    makes a recorded specimen denser or looser than the seeds (tiny: a porosity sd of about
    0.01 between seeds), and the density candidate fits that;
    confirm: run every simulated member of the verdict's set at its fitted value on the seeds and
    read its evidence from those runs (:mod:`~taichi_cbr.studies.confirmation`; False: the grid's
    interpolation stands, and diagnosis.json says the set is unconfirmed);
    probe: append a hold, an unload and a reload (:data:`~taichi_cbr.studies.deciding.PROBE_SEGMENTS`)
    to those runs and, when the set holds more than one explanation, say which measurement would
    separate them (:mod:`~taichi_cbr.studies.deciding`); a recording with segments is compared on
    its own segments whatever this says;
    baseline_prior: the prior mass of the baseline ("nothing to add") among the hypothesis classes,
    in (0, 1), the other classes sharing the rest equally, or None: every class the same mass
    (:func:`~taichi_cbr.studies.explanations.with_class_priors`); 0.75 chosen on draw 11 of the
    concealed-effect suite by a rule fixed before it (docs/diagnosis.md).
    """

    seeds: tuple = (1, 2, 3)
    candidates: tuple | None = None
    depth_range_mm: tuple = (0.5, 8.0)
    window_mm: float = 0.5
    noise_fraction: float = sig.DEFAULT_NOISE_FRACTION
    accept_delta_bic: float = 6.0
    nested_delta_bic: float = 2.0
    max_simulated_candidates: int | None = None
    held_out_rule: str = "max"
    null_seeds: tuple = ()
    recorded_porosity: float | None = None
    confirm: bool = True
    probe: bool = True
    baseline_prior: float | None = 0.75

    def __post_init__(self):
        seeds = tuple(int(s) for s in self.seeds)
        if len(seeds) < 2 or len(set(seeds)) != len(seeds):
            raise DiagnosisError(f"a diagnosis needs at least 2 distinct seeds (the scatter of the simulation), "
                                 f"got {list(self.seeds)}")
        object.__setattr__(self, "seeds", seeds)
        null = tuple(int(s) for s in self.null_seeds)
        if len(set(null)) != len(null) or set(null) & set(seeds):
            raise DiagnosisError(f"null seeds must be distinct and not among the seeds {list(seeds)}, "
                                 f"got {list(self.null_seeds)}")
        object.__setattr__(self, "null_seeds", null)
        if self.candidates is not None:
            try:
                get_candidates(self.candidates)
            except ValueError as exc:
                raise DiagnosisError(str(exc)) from None
            object.__setattr__(self, "candidates", tuple(self.candidates))
        lo, hi = (float(x) for x in self.depth_range_mm)
        if not 0 <= lo < hi:
            raise DiagnosisError(f"depth range must be 0 <= from < to (mm), got {lo:g}-{hi:g}")
        object.__setattr__(self, "depth_range_mm", (lo, hi))
        if not (self.window_mm >= 0 and math.isfinite(self.window_mm)):
            raise DiagnosisError(f"window must be >= 0 mm, got {self.window_mm!r}")
        if not 0 <= self.noise_fraction < 1:
            raise DiagnosisError(f"noise fraction must be in [0, 1), got {self.noise_fraction!r}")
        for name in ("accept_delta_bic", "nested_delta_bic"):
            if not getattr(self, name) >= 0:
                raise DiagnosisError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.held_out_rule not in HELD_OUT_RULES:
            raise DiagnosisError(f"held_out_rule must be one of {', '.join(HELD_OUT_RULES)}, got {self.held_out_rule!r}")
        if self.recorded_porosity is not None and not 0.2 < float(self.recorded_porosity) < 0.8:
            raise DiagnosisError(f"recorded_porosity must be in (0.2, 0.8) (a porosity, not a percentage), "
                                 f"got {self.recorded_porosity!r}")
        if self.baseline_prior is not None:
            if not 0.0 < float(self.baseline_prior) < 1.0:
                raise DiagnosisError(f"baseline_prior must be in (0, 1) (a prior probability), got {self.baseline_prior!r}")
            object.__setattr__(self, "baseline_prior", float(self.baseline_prior))
        if self.max_simulated_candidates is not None and int(self.max_simulated_candidates) < 0:
            raise DiagnosisError(f"max_simulated_candidates must be >= 0, got {self.max_simulated_candidates!r}")


@dataclass
class DiagnosisResult:
    verdict: str  # one of VERDICTS
    message: str
    best: dict | None
    candidates: list
    data: dict
    files: dict


#: null seeds a diagnosis from the command line runs unless told otherwise: with three seeds they
#: make nine effect-free specimens for the scatter of one specimen (docs/diagnosis.md, draw 9)
DEFAULT_NULL_SEEDS = 6


def default_null_seeds(seeds, count: int = DEFAULT_NULL_SEEDS) -> tuple:
    """The ``count`` seeds after the largest of ``seeds``: the command line's null seeds."""
    top = max(int(s) for s in seeds)
    return tuple(range(top + 1, top + 1 + int(count)))


def rmse_percent(lab_kN, model_kN) -> float:
    """Root-mean-square force difference over the counted depths, in % of the recording's mean force."""
    lab = np.asarray(lab_kN, dtype=float)
    return float(np.sqrt(np.mean((lab - np.asarray(model_kN, dtype=float)) ** 2)) / max(np.mean(np.abs(lab)), 1e-12)
                 * 100.0)


def _passes_threshold_criterion(row: dict, cfg: DiagnosisConfig, n_seeds: int, rmse_base: float) -> bool:
    """Whether a fitted candidate's ``row`` passes the threshold criterion (module docstring, step 4):
    better than the baseline on more than half of the seeds (paired, in chi^2 and RMSE); better than
    a common force factor alone by ``nested_delta_bic`` when it fits one; a lower RMSE than the
    baseline's; a dBIC against the baseline of at least its threshold and an RMSE cut above its
    threshold (``threshold_delta_bic`` / ``threshold_misfit_cut``: ``accept_delta_bic`` and 1, raised
    to what the held-out or null seeds reach)."""
    d_scale = row["delta_bic_vs_force_factor"]
    return bool(row["seeds_improved"] * 2 > n_seeds
                and (d_scale is None or d_scale >= cfg.nested_delta_bic)
                and row["rmse_percent"] < rmse_base
                and row["delta_bic_vs_baseline"] >= row["threshold_delta_bic"]
                and row["misfit_cut"] > row["threshold_misfit_cut"])


def _say_default(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- fitting
@dataclass
class _Model:
    """A model's seed curves at the counted depths (S, n) and full records per seed."""

    per_seed: np.ndarray
    curves: list  # [(depth_mm, force_kN)] per seed
    porosity: list | None = None  # the formed specimen's porosity per seed, where the run records it

    @property
    def mean(self) -> np.ndarray:
        return self.per_seed.mean(axis=0)


class _Scorer:
    """chi^2 and paired per-seed misfits of model curves against the recording, under one covariance
    (the baseline's relative scatter at the recording's level, plus the recording's noise)."""

    def __init__(self, lab_kN, env: sig.SeedEnvelope, noise_kN):
        self.y, self.env, self.noise = np.asarray(lab_kN, float), env, np.asarray(noise_kN, float)
        self.n = self.y.size
        self.rho = sig.level_ratio(env, self.y)
        self.cov = sig.covariance(env, self.noise, level_ratio=self.rho)
        self.cov_one = sig.covariance(env, self.noise, n_mean=1, level_ratio=self.rho)

    def misfit(self, model_kN, free_scale: bool) -> tuple[float, float]:
        f = np.asarray(model_kN, float)
        if not free_scale:
            return sig.chi2(self.y - f, self.cov), 1.0
        return sig.chi2_with_scale(self.y, f, self.cov)

    def paired(self, per_seed) -> tuple[np.ndarray, np.ndarray]:
        """chi^2 and RMSE [%] of the recording against each seed's own curve, each with its own force
        factor: the seeds' levels differ (a factor of ~2 on tiny), and a comparison on the same seed
        asks whether the candidate improves the shape on that specimen. The RMSE weighs every depth
        alike, where chi^2 weighs the small forces of the first millimetres most."""
        chis, rmses = [], []
        for f in np.atleast_2d(per_seed):
            c, a = sig.chi2_with_scale(self.y, f, self.cov_one)
            chis.append(c)
            rmses.append(rmse_percent(self.y, a * f))
        return np.asarray(chis), np.asarray(rmses)


def _u(c: Candidate, v):
    return np.log(v) if c.log else np.asarray(v, float)


def _fit_grid(c: Candidate, nodes: list[tuple[float, _Model]], scorer: _Scorer, n_fine: int = 61) -> dict:
    """Best value of a simulated candidate: the seed curves interpolated between the grid nodes."""
    nodes = sorted(nodes, key=lambda t: t[0])
    us = np.array([_u(c, v) for v, _ in nodes])
    stacks = np.stack([m.per_seed for _, m in nodes])  # (G, S, n)
    best, profile, means = None, [], []
    for u in np.linspace(us[0], us[-1], n_fine):
        j = int(np.clip(np.searchsorted(us, u) - 1, 0, len(us) - 2))
        t = 0.0 if us[j + 1] == us[j] else (u - us[j]) / (us[j + 1] - us[j])
        per_seed = (1 - t) * stacks[j] + t * stacks[j + 1]
        mean = per_seed.mean(axis=0)
        chi, a = scorer.misfit(mean, c.free_scale)
        value = float(np.exp(u) if c.log else u)
        profile.append((value, chi))
        means.append(mean)
        if best is None or chi < best["chi2"]:
            best = {"chi2": chi, "scale": a, "value": value, "per_seed": per_seed}
    best["profile"] = profile  # [(value, chi2)] on the fine points
    best["means"] = np.asarray(means)  # (n_fine, n) the mean curves there: the family the evidence integrates
    return best


def _grid_profile(c, nodes, scorer):
    return [{"value": v, "chi2": scorer.misfit(m.mean, c.free_scale)[0]} for v, m in sorted(nodes, key=lambda t: t[0])]


def _transform_model(model: _Model, transform, at_mm, window_mm) -> np.ndarray:
    out = []
    for d, f in model.curves:
        x, g = transform.apply(np.maximum(np.asarray(d, float), 0.0), np.asarray(f, float))
        order = np.argsort(x, kind="stable")
        x, g = np.concatenate([[0.0], x[order]]), np.concatenate([[0.0], g[order]])
        out.append(sample_curve(x, g, at_mm, window_mm))
    return np.asarray(out)


def _post_grid(c: Candidate, base_model: _Model, at_mm, window_mm) -> list:
    """The transformed seed curves of a post-processing candidate at every grid point:
    ``[(values, per_seed (S, n), transform dict)]`` (the grid is the candidate's ``transforms_for``)."""
    grid = c.transforms_for(base_model.curves)
    return [(values, _transform_model(base_model, tr, at_mm, window_mm), tr.to_dict()) for values, tr in grid]


def _fit_post(c: Candidate, grid: list, scorer: _Scorer, keep=None) -> dict:
    """Best grid point of a post-processing candidate (on the seeds ``keep``, default all)."""
    best, points, means = None, [], []
    for values, per_seed, tr in grid:
        ps = per_seed if keep is None else per_seed[keep]
        mean = ps.mean(axis=0)
        chi, a = scorer.misfit(mean, c.free_scale)
        points.append((values, chi))
        means.append(mean)
        if best is None or chi < best["chi2"]:
            best = {"chi2": chi, "scale": a, "values": values, "per_seed": ps, "transform": tr}
    best["points"] = points  # [(values dict, chi2)] at every grid point
    best["means"] = np.asarray(means)  # (points, n) their mean curves: the family the evidence integrates
    return best


def _subset(model: _Model, keep) -> _Model:
    return _Model(model.per_seed[keep], [model.curves[i] for i in keep],
                  None if model.porosity is None else [model.porosity[i] for i in keep])


def _held_out_seeds(cands_fits: dict, base_model: _Model, at_mm, noise_fraction: float,
                    null_model: _Model | None = None) -> dict:
    """What fitting each candidate buys on a specimen with no effect at all. Without ``null_model``
    (leave-one-seed-out, S >= 3): each seed's baseline curve as an effect-free 'recording' against
    the other seeds. With it: each null seed's baseline curve against all S seeds, the envelope the
    recording meets. Every candidate is fitted to it as to the recording. Returns the baseline chi^2
    of each trial and, per candidate, the dBIC and RMSE cut it reaches on each."""
    n_seeds = base_model.per_seed.shape[0]
    n = base_model.per_seed.shape[1]
    out = {"kind": "null seeds" if null_model is not None else "leave-one-seed-out",
           "baseline_chi2": [], "baseline_rmse_percent": [], "delta_bic": {name: [] for name in cands_fits},
           "misfit_cut": {name: [] for name in cands_fits}}
    # (seeds in the mean, the trial's curve, the other effect-free specimens the band also learns from)
    if null_model is None:
        trials = [([i for i in range(n_seeds) if i != h], base_model.per_seed[h], None) for h in range(n_seeds)]
    else:
        nulls = null_model.per_seed
        trials = [(list(range(n_seeds)), y, np.delete(nulls, j, axis=0) if nulls.shape[0] > 1 else None)
                  for j, y in enumerate(nulls)]
    fitted_trials = []
    for keep, y, others in trials:
        env = sig.seed_envelope(at_mm, base_model.per_seed[keep], null_kN=others)
        noise, _ = sig.recording_noise(at_mm, y, None, noise_fraction)
        scorer = _Scorer(y, env, noise)
        chi_base = scorer.misfit(env.mean_kN, False)[0]
        out["baseline_chi2"].append(chi_base)
        rmse_base = rmse_percent(y, env.mean_kN)
        out["baseline_rmse_percent"].append(rmse_base)
        trial_fits = {}
        for name, (c, kind, data) in cands_fits.items():
            if kind == "simulated":
                fit = _fit_grid(c, [(v, _subset(m, keep)) for v, m in data], scorer)
            else:
                fit = _fit_post(c, data, scorer, keep)
            trial_fits[name] = (c, fit)
            out["delta_bic"][name].append(chi_base - (fit["chi2"] + c.k * math.log(n)))
            rmse_fit = rmse_percent(y, fit["scale"] * fit["per_seed"].mean(axis=0))
            out["misfit_cut"][name].append(rmse_base / max(rmse_fit, 1e-12))
        fitted_trials.append((scorer, env, trial_fits))
    out["_fitted"] = fitted_trials  # for effect_free_check; not recorded
    return out


def effect_free_check(held_out: dict, at_mm, inflation: float, baseline_prior: float | None = None) -> dict:
    """The posterior each effect-free trial of :func:`_held_out_seeds` gets, as a recording would
    (the same hypotheses, priors and scatter, the band rule included): the baseline's probability
    and whether the verdict's set holds it. Effect-free specimens must keep the baseline in the set
    about as often as the set's mass says (``SET_MASS``); this is the diagnosis' own check of that,
    on its few trials (a held-out seed meets a band of S - 1 seeds: a harder test than the recording's)."""
    rows = []
    for scorer, env, trial_fits in held_out["_fitted"]:
        band = expl.band_check(at_mm, scorer.y, env.mean_kN, env.band_half_kN)
        scatter = ev.Scatter(scorer.cov, inflation, ev.degrees_of_freedom(env.n_seeds, env.n_specimens - env.n_seeds),
                             ev.force_factor_prior_sd(env.level_sd))
        hyps = [{"name": "baseline", "log_evidence": float(scatter.log_density(scorer.y - env.mean_kN)),
                 "excluded": bool(band["baseline_excluded"])}]
        for name, (c, fit) in trial_fits.items():
            _points, means, weights = family_of(c, fit)
            hyps.append({"name": name, "log_evidence": ev.family_evidence(scatter, scorer.y, means, weights,
                                                                          c.free_scale)["log_evidence"]})
        hyps.append({"name": "discrepancy",
                     "log_evidence": expl.discrepancy_fit(at_mm, scorer.y, env.mean_kN, scatter)["log_evidence"]})
        ranked = expl.posterior(expl.with_class_priors(hyps, baseline_prior))
        members = expl.explanation_set(ranked)
        p_base = next(h["probability"] for h in ranked if h["name"] == "baseline")
        rows.append({"baseline_probability": float(p_base), "baseline_in_set": any(h["name"] == "baseline" for h in members),
                     "set": [h["name"] for h in members], "baseline_ruled_out_by_band": bool(band["baseline_excluded"])})
    return {"trials": rows, "baseline_in_set": sum(r["baseline_in_set"] for r in rows), "of": len(rows),
            "mean_baseline_probability": float(np.mean([r["baseline_probability"] for r in rows])) if rows else None}


# ----------------------------------------------------------------------------- the diagnosis
def _model_from_results(results: dict, label: str, seeds, at_mm, window_mm) -> _Model | Exception:
    per_seed, curves, porosity = [], [], []
    for s in seeds:
        r = results.get((label, s))
        if isinstance(r, Exception):
            return r
        porosity.append((r.get("forming") or {}).get("porosity"))
        d, f = np.asarray(r["depth_mm"], float), np.asarray(r["force_kN"], float)
        if d.size == 0 or d.max() < at_mm[-1] - 0.05:
            return DiagnosisError(f"{label} seed {s}: the curve ends at {0 if d.size == 0 else d.max():.2f} mm, "
                                  f"before {at_mm[-1]:g} mm")
        per_seed.append(sample_curve(d, f, at_mm, window_mm))
        curves.append((d, f))
    return _Model(np.asarray(per_seed), curves, porosity)


def _match_recorded_porosity(runs, setup: RunSetup, seeds, recorded: float, say) -> tuple:
    """The specimen at the target porosity that brings the seeds' mean formed porosity to
    ``recorded``: the seeds formed at the specimen's own target show how far forming lands from
    its target, and that shift is taken to hold at the new target (the achieved porosity is
    recorded in diagnosis.json). Returns ``(spec, record)``."""
    spec = setup.spec
    res = runs.form("porosity probe", setup, seeds)  # formed only: the probe needs no penetration
    bad = next((r for r in res.values() if isinstance(r, Exception)), None)
    if bad is not None:
        raise DiagnosisError(f"the baseline cannot be formed: {bad}") from bad
    formed = [res[s].get("porosity") for s in seeds]
    if any(p is None for p in formed):
        raise DiagnosisError("the formed specimens record no porosity: recorded_porosity cannot be matched")
    target = float(spec.porosity) + recorded - float(np.mean(formed))
    try:
        matched = replace(spec, porosity=target)
    except ValueError as exc:
        raise DiagnosisError(f"recorded_porosity {recorded:g} needs a target porosity of {target:.4f}: {exc}") from None
    say(f"diagnose: recorded porosity {recorded:.3f}: the seeds formed at target {spec.porosity:.4f} reach "
        f"{', '.join(f'{p:.3f}' for p in formed)}; the baseline is formed at target {target:.4f}, and density is "
        f"no candidate")
    return matched, {"recorded": recorded, "probe_target": float(spec.porosity), "probe_porosity_per_seed": formed,
                     "target": target}


def _seed_features(model: _Model, lab: LabCurve, spacing: float) -> list[dict]:
    out = []
    for d, f in model.curves:
        g = np.zeros(lab.depth_mm.size)
        pos = lab.depth_mm > 0
        g[pos] = sample_curve(d, f, lab.depth_mm[pos], spacing)
        out.append(sig.curve_features(lab.depth_mm, np.maximum(g, 0.0), lab.depth_range_mm))
    return out


def _describe_residual(located, bands, lab_mean, base_mean, depths) -> str:
    parts = []
    for r in located:
        parts.append(f"the recording lies {r['side']} the envelope from {r['from_mm']:g} to {r['to_mm']:g} mm "
                     f"({r['mean_relative_percent']:+.0f} %)")
    rel = (lab_mean - base_mean) / np.maximum(np.abs(base_mean), 1e-12)
    if depths.size >= 4:
        slope = np.polyfit(depths, rel, 1)[0]
        parts.append(f"the relative residual changes by {slope * 100:+.0f} % per mm")
    dep = [f"{n} (z = {b['z']:+.1f})" for n, b in bands.items() if b.get("departs")]
    if dep:
        parts.append("features outside the seeds' band: " + ", ".join(dep))
    return "; ".join(parts) or "no depth range or feature leaves the band, but the misfit adds up over depths"


def _public(h: dict) -> dict:
    """A hypothesis as diagnosis.json records it (plain values, its curve rounded)."""
    out = {k: v for k, v in h.items() if k != "model_kN"}
    out["model_kN"] = [round(float(x), 6) for x in h["model_kN"]]
    return out


def family_of(c: Candidate, fit: dict) -> tuple:
    """A fitted candidate's family for its evidence: ``(points, means (P, n), prior weights (P,))``,
    ``points`` the values dict of every point (module :mod:`~taichi_cbr.studies.evidence`: a
    simulated candidate's interpolated points under the uniform prior on its range, in the log where
    it is searched in log scale; a post-processing candidate's grid points, equally weighted: its
    grid spans its range evenly)."""
    if "profile" in fit:
        vals = np.array([v for v, _ in fit["profile"]])
        weights = c.prior_weights(vals)
        return [{c.fitted_name: float(v)} for v in vals], fit["means"], weights
    points = [vals for vals, _ in fit["points"]]
    return points, fit["means"], np.full(len(points), 1.0 / len(points))


def _hypotheses(rows, profiles, env, scorer, at_mm, scatter: ev.Scatter, band: dict) -> list[dict]:
    """Every hypothesis with its log evidence (module :mod:`~taichi_cbr.studies.evidence`), fitted
    values, credible intervals and model curve: the baseline (ruled out when ``band`` says so), each
    fitted candidate (its family integrated over its prior, the force factor too where it has one),
    the smooth discrepancy (:func:`~taichi_cbr.studies.explanations.discrepancy_fit`)."""
    y = scorer.y
    q = expl.normal_quantile(0.5 + expl.INTERVAL_LEVEL / 2.0)
    base_le = float(scatter.log_density(y - env.mean_kN))
    out = [{"name": "baseline", "label": "the baseline", "k": 0, "chi2": scorer.misfit(env.mean_kN, False)[0],
            "log_evidence": base_le, "fitted": {}, "intervals": {},
            "excluded": bool(band["baseline_excluded"]), "model_kN": env.mean_kN.tolist()}]
    if band["baseline_excluded"]:
        out[0]["excluded_because"] = expl.describe_band(band)
    for r in rows:
        if r["status"] != "fitted":
            continue
        c, fit = profiles[r["name"]]
        points, means, weights = family_of(c, fit)
        fam = ev.family_evidence(scatter, y, means, weights, c.free_scale)
        intervals = {key: ev.credible_interval([p[key] for p in points], fam["posterior"], expl.INTERVAL_LEVEL)
                     for key in points[0]}
        # the fitted value: the posterior's mode; the force factor there: the level the recording asks
        # for, its generalised least-squares value and standard error (the recorded specimen's own level
        # and the re-fitted stiffness together; the evidence integrates the latter over its prior)
        at_fit = np.asarray(means[fam["mode"]], float)
        fitted = dict(points[fam["mode"]])
        model = at_fit
        if c.free_scale:
            fitted["force_factor"], intervals["force_factor"] = sig.force_factor_interval(y, at_fit, scorer.cov,
                                                                                       scatter.inflation, q)
            model = fitted["force_factor"] * at_fit
        out.append({"name": r["name"], "label": r["effect"], "k": r["k"],
                    "chi2": scorer.misfit(model, False)[0], "log_evidence": fam["log_evidence"],
                    "log_density_at_fit": float(fam["log_density"][fam["mode"]]),
                    "fitted": fitted, "intervals": intervals,
                    "model_kN": model.tolist(), "passes_threshold_criterion": bool(r["accepted"])})
    disc = expl.discrepancy_fit(at_mm, y, env.mean_kN, scatter)
    out.append({"name": "discrepancy", "label": "a smooth discrepancy none of the candidates has", "k": disc["terms"],
                "chi2": disc["chi2"], "log_evidence": disc["log_evidence"],
                "fitted": {"terms": disc["terms"], "coefficients": disc["coefficients"]},
                "intervals": {"coefficients": disc["intervals"]}, "orders": disc["orders"], "basis": disc["basis"],
                "model_kN": disc["model_kN"]})
    return out


def _with_segments(setup: RunSetup, segments) -> RunSetup:
    return setup if not segments else replace(setup, penetration=replace(setup.penetration, segments=tuple(segments)))


def _confirm_members(ranked, members, cands, base, seeds, runs, scorer, at_mm, window_mm, chi_base, rmse_base,
                     scatter, say, segments=(), always_segments: bool = False) -> tuple:
    """Confirm the set's members by simulation (:mod:`~taichi_cbr.studies.confirmation`), up to
    ``MAX_ROUNDS`` rounds, the runs with ``segments`` appended after the push where the set holds
    two or more members that predict them (or ``always_segments``, a recording's own), the baseline
    too when it or a post-processing member (seating, frame compliance: their measures are the
    baseline's, transformed, :func:`~taichi_cbr.studies.deciding.post_processed_measures`) shares
    the set (for its measures only; a member confirmed without them runs again with them). With a
    recording's own segments (``always_segments``) each simulated single member also runs them at
    the ends of its credible interval (:func:`~taichi_cbr.studies.confirmation.interval_plans`),
    recorded in its confirmation as ``segments_at_interval_ends`` (each end's measures and the force
    factor its push fits). Returns the revised ``(ranked, members, confirmations, measures)``,
    ``measures``: name -> the segments' measures per seed at the fitted value
    (:func:`~taichi_cbr.studies.deciding.member_measures`)."""
    by_name = {c.name: c for c in cands}
    confirmations: dict = {}
    measures: dict = {}
    baseline_runs: list = []
    for _round in range(conf.MAX_ROUNDS):
        names = [h["name"] for h in members]
        # the segments go on where they can tell members apart: two or more members that predict them
        measurable = [h for h in members if h["name"] == "baseline" or conf.plan(h, by_name, base) is not None
                      or (h["name"] in by_name and not by_name[h["name"]].simulated)]
        segs = segments if (always_segments or len(measurable) > 1) else ()
        todo = [h for h in members if h["name"] not in confirmations and h["name"] not in ("baseline", "discrepancy")]
        post = [h for h in members if segs and h["name"] in by_name and not by_name[h["name"]].simulated
                and h["name"] not in measures]
        plans = {}
        if segs and ("baseline" in names or post) and "baseline" not in measures:  # post-processing: from its runs
            plans["baseline"] = (conf.LABEL_PREFIX + "baseline", RunSetup(base.spec, base.protocol, base.params,
                                                                          base.penetration, base.crushing, True),
                                 False, {})
        for h in members:  # confirmed in an earlier round without the segments: their measures only
            if segs and h["name"] in confirmations and h["name"] not in measures:
                p = conf.plan(h, by_name, base)
                if p is not None:
                    plans[h["name"]] = p
        for h in todo:
            p = conf.plan(h, by_name, base)
            if p is not None:
                plans[h["name"]] = p
            elif h["name"] in by_name:  # post-processing: exact
                confirmations[h["name"]] = conf.exact_confirmation(h, rmse_percent(scorer.y, h["model_kN"]), rmse_base,
                                                                   chi_base)
        # a recording's own segments: each simulated member also at its credible interval's ends
        ends = {h["name"]: (h, conf.interval_plans(h, by_name, base)) for h in members
                if h["name"] in plans} if (segs and always_segments) else {}
        end_runs = [e for _h, es in ends.values() for e in es if e is not None]
        if not plans and not post:
            break
        jobs = [(p[0], _with_segments(p[1], segs), int(s)) for p in [*plans.values(), *end_runs] for s in seeds]
        if jobs:
            say(f"diagnose: confirming {len(plans)} explanation(s) by simulation at the fitted values: "
                f"{', '.join(p[0][len(conf.LABEL_PREFIX):] for p in plans.values())}"
                + (f", and {len(end_runs)} credible-interval end(s)" if end_runs else "") + f" x {len(seeds)} seeds")
        res = runs.run(jobs) if jobs else {}
        for name, (label, _setup, _free, _values) in plans.items():
            got = [res.get((label, int(s))) for s in seeds]
            if segs and all(isinstance(r, dict) for r in got):
                measures[name] = deciding.member_measures(got)
                if name == "baseline":
                    baseline_runs = got
        for h in post:  # seating and frame compliance predict the segments from the baseline's runs
            m = deciding.post_processed_measures(h["name"], h.get("fitted") or {}, baseline_runs)
            if m:
                measures[h["name"]] = m
        for h in todo:
            if h["name"] not in plans:
                continue
            label, _setup, free, values = plans[h["name"]]
            m = _model_from_results(res, label, seeds, at_mm, window_mm)
            if isinstance(m, Exception):
                confirmations[h["name"]] = conf.failed_confirmation(h, m)
                say(f"diagnose: confirmation of {h['name']} failed: {m}")
                continue
            rec = conf.score_confirmation(h, free, values, m.per_seed, scorer, at_mm, chi_base, rmse_base, scatter,
                                          rmse_percent)
            confirmations[h["name"]] = rec
            say(f"diagnose: confirmed {label[len(conf.LABEL_PREFIX):]}: chi2 {rec['chi2_interpolated']:.1f} "
                f"interpolated -> {rec['chi2']:.1f} simulated, RMSE {rmse_base:.1f} -> {rec['rmse_percent']:.1f} % "
                f"({'improves on' if rec['improved'] else 'no better than'} the baseline); outside its envelope at "
                f"{rec['outside_depths']} of {len(at_mm)} depths")
        for name, (h, es) in ends.items():  # the segments at the interval's ends, each at its own force factor
            at_ends = []
            for end in es:
                if end is None:  # the fitted value is this end: its own run
                    if name not in measures or name not in confirmations:
                        break
                    at_ends.append({"value": conf.fitted_value(h, by_name[name]),
                                    "force_factor": confirmations[name].get("force_factor"),
                                    "measures": measures[name], "is_fitted_value": True})
                    continue
                label, _setup, free, values = end
                got = [res.get((label, int(s))) for s in seeds]
                m = _model_from_results(res, label, seeds, at_mm, window_mm)
                if isinstance(m, Exception) or not all(isinstance(r, dict) for r in got):
                    break
                _chi, a = scorer.misfit(m.per_seed.mean(axis=0), free)
                at_ends.append({"value": next(iter(values.values())), "force_factor": float(a) if free else None,
                                "measures": deciding.member_measures(got)})
            if len(at_ends) == 2 and name in confirmations:
                confirmations[name]["segments_at_interval_ends"] = at_ends
        ranked = conf.revise(ranked, confirmations)
        members = expl.explanation_set(ranked)
    return ranked, members, confirmations, measures


def _weigh_recorded_segments(ranked, members, recorded_meas: dict, measures: dict, confirmations: dict, confirm,
                             say) -> tuple:
    """The posterior after the recording's segments (:func:`~taichi_cbr.studies.deciding.update_posterior`
    on the push's posterior ``ranked``). A hypothesis the segments bring into the set without a
    prediction of them (it was outside the set the push left) is simulated with them too
    (``confirm(ranked, members)``: :func:`_confirm_members` with the recording's segments) and the
    segments weighed again, up to ``MAX_ROUNDS`` times. ``measures`` and ``confirmations`` grow in
    place. Returns ``(ranked, members, record)``, ``record`` for diagnosis.json's
    ``deciding_measurement``."""
    before = [h["name"] for h in members]
    push_ranked = ranked
    for _round in range(conf.MAX_ROUNDS):
        lls = deciding.log_likelihoods(recorded_meas, deciding.predictions(measures, push_ranked),
                                       deciding.interval_end_predictions(confirmations))
        ranked = deciding.update_posterior(push_ranked, lls)
        members = expl.explanation_set(ranked)
        unmeasured = [h for h in members if h["name"] not in measures and h["name"] != "discrepancy"]
        if not unmeasured:
            break
        say(f"diagnose: the segments bring {', '.join(h['name'] for h in unmeasured)} into the set: simulated with them")
        push_ranked, _members, more_confirmed, more_measures = confirm(push_ranked, members)
        new = {k: v for k, v in more_measures.items() if k not in measures}
        for k, v in more_confirmed.items():
            confirmations.setdefault(k, v)
            if "segments_at_interval_ends" in v:
                confirmations[k].setdefault("segments_at_interval_ends", v["segments_at_interval_ends"])
        if not new:  # nothing more could be simulated
            break
        measures.update(new)
    else:
        lls = deciding.log_likelihoods(recorded_meas, deciding.predictions(measures, push_ranked),
                                       deciding.interval_end_predictions(confirmations))
        ranked = deciding.update_posterior(push_ranked, lls)
        members = expl.explanation_set(ranked)
    say(f"diagnose: the recording's segments ({', '.join(sorted(recorded_meas))}) against the explanations': "
        f"the set {' or '.join(before)} -> {' or '.join(h['name'] for h in members)}")
    return ranked, members, {"recorded_measures": recorded_meas, "log_likelihoods": lls, "set_before": before,
                             "predictions": deciding.predictions(measures, push_ranked)}


def _describe_confirmations(confirmations: dict, labels: dict) -> str:
    parts = []
    for name, c in confirmations.items():
        if not c.get("simulated"):
            continue
        if "failed" in c:
            parts.append(f"{labels.get(name, name)}: its confirmation failed ({c['failed']})")
        else:
            parts.append(f"{labels.get(name, name)} simulated at its fitted value: RMSE {c['rmse_baseline_percent']:.1f}"
                         f" -> {c['rmse_percent']:.1f} %, "
                         + ("inside its envelope" if c["inside_band"] else
                            f"outside its envelope at {c['outside_depths']} depths")
                         + ("" if c["improved"] else ", no better than the baseline: not confirmed"))
    return "; ".join(parts)


def _segment_notes(paths) -> list[str]:
    """A line per recording with segments after its first push (a ``segment`` column): the fit
    reads the monotonic push only; the segments are compared through the explanations'
    confirmation runs (:mod:`~taichi_cbr.studies.deciding`)."""
    from taichi_cbr.lab.recording import read_recording

    lines = []
    for path in paths:
        if Path(path).is_file():
            rec = read_recording(path)
            if rec.segments:
                lines.append(f"{path}: the monotonic push only (segment {rec.first_label}, {len(rec.depth_mm)} rows); its "
                             f"{len(rec.segments)} later segment(s) ({', '.join(seg.kind for seg in rec.segments)}) are "
                             "not fitted: they are compared on the explanations' confirmation runs")
    return lines


def _recorded_segments(lab: LabCurve, facts, base: BaseSetup) -> tuple:
    """The segments of the first recording that has any, as the virtual test runs them, with notes,
    and the recordings' measures of them (averaged over the recordings that have them):
    ``(segments, notes, measures)`` (empty without segments)."""
    from taichi_cbr.lab.recording import read_recording

    recs = [read_recording(p) for p in lab.paths if Path(p).is_file()]
    with_segments = [r for r in recs if r.segments]
    if not with_segments:
        return (), [], {}
    rate = next((f.get("rate_mm_per_min") for f in facts if f.get("rate_mm_per_min") is not None),
                deciding.LAB_RATE_MM_PER_MIN)
    v_sim = baseline_speed(base)
    segs, notes = deciding.virtual_segments(with_segments[0].segments, float(rate), float(v_sim))
    per = [deciding.recorded_measures(r) for r in with_segments]
    keys = set.intersection(*(set(p) for p in per))
    measures = {k: float(np.mean([p[k] for p in per])) for k in sorted(keys)}
    return segs, notes, measures


def diagnose(recording, spec, *, preset="fast", params=None, config: DiagnosisConfig | None = None,
             penetration=None, crushing=None, executor=None, out_dir=None, store_dir=None, library=None,
             progress: Callable[[str], None] | bool = True, plot: bool = True,
             candidate_table=None) -> DiagnosisResult:
    """Diagnose the mismatch between ``recording`` and the simulation of ``spec`` (module docstring).

    recording: a CSV path, a list of replicate CSV paths or a :class:`LabCurve`; spec: the
    :class:`~taichi_cbr.lab.gradation.SpecimenSpec`; preset: preset name or FormingProtocol;
    params: the baseline MicroParameters (default ``MicroParameters()``); penetration: the
    PenetrationConfig (default quasi-static); crushing: the baseline's CrushingConfig (None: off);
    executor: default a local process pool (closed at the end); out_dir: diagnosis.json and
    diagnosis.png; store_dir: the run store of runs and formed specimens (default ``out_dir/store``);
    candidate_table: the candidates as :class:`~taichi_cbr.studies.candidates.Candidate` objects
    (default ``get_candidates(config.candidates)``; ``benchmarks/grid_nodes.py`` passes grids with a
    node left out); library: a library of runs (:mod:`~taichi_cbr.studies.library`: a path or a Library) that every run
    before the fit is read from, none simulated: a library built with other settings, or lacking a
    run, is a DiagnosisError naming it; the confirmations (``config.confirm``) then run through the
    store, on the library's specimens where it has them.
    """
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import get_protocol
    from taichi_cbr.studies.executor import SerialExecutor, get_executor

    t0 = time.perf_counter()
    cfg = config or DiagnosisConfig()
    say = _say_default if progress is True else (progress or (lambda _m: None))
    if isinstance(recording, LabCurve):
        lab = recording
    else:
        lab = load_lab_curve(recording, cfg.depth_range_mm, require_positive=False)
    for note in _segment_notes(lab.paths):
        say(f"diagnose: {note}")
    # every recorded depth, the zero reading too: a curve recorded from (0, 0) that peaks at its
    # first reading after it (a specimen that gives way at once) rises from zero
    problem = sig.penetration_curve_problem(lab.depth_mm, lab.force_kN)
    if problem:  # before any simulation: no candidate explains what is not a penetration curve
        raise DiagnosisError(f"{', '.join(map(str, lab.paths)) or 'the recording'}: not a CBR penetration curve: {problem}")
    # what the lab knows (lab/lab_facts.py): a stated porosity is the recorded porosity unless one is given
    facts = [read_lab_facts(p) for p in lab.paths if Path(p).is_file()]
    stated = combined_porosity(facts)
    if stated is not None and cfg.recorded_porosity is None:
        cfg = replace(cfg, recorded_porosity=stated)
        say(f"diagnose: the recording states porosity {stated:.3f}: the baseline is formed to it (density is no "
            "candidate)")
    try:
        penetration, fact_notes = knowledge.penetration_from_facts(penetration or PenetrationConfig(), facts)
    except knowledge.LabFactsConflict as exc:
        raise DiagnosisError(str(exc)) from None
    fact_notes += knowledge.said_facts(facts)
    for note in fact_notes:
        say(f"diagnose: {note}")
    if library is not None and cfg.recorded_porosity is not None:
        raise DiagnosisError(f"a recorded porosity ({cfg.recorded_porosity:g}) forms the baseline to it, and a library "
                             "holds runs of the specimen's own target: diagnose without --library (or build a "
                             "library of a specimen at that porosity, --porosity)")
    protocol = get_protocol(preset) if isinstance(preset, str) else preset
    base = BaseSetup(spec, protocol, params or MicroParameters(), penetration or PenetrationConfig(), crushing)
    seeds = list(cfg.seeds)
    at = lab.counted_depths_mm
    y = lab.counted_force_kN
    out = Path(out_dir) if out_dir is not None else None
    store = Path(store_dir) if store_dir is not None else (out / "store" if out is not None else None)
    own = executor is None
    if library is not None:
        lib = library if isinstance(library, Library) else _open_library(library)
        try:
            lib.check(library_settings(base, seeds, cfg.null_seeds), get_candidates(cfg.candidates))
        except LibraryError as exc:
            raise DiagnosisError(str(exc)) from None
        # no simulation without confirmations: no pool to start
        executor = executor or (get_executor() if cfg.confirm else SerialExecutor())
        runs = LibraryRuns(lib, base, _Runs(base, executor, store, say) if cfg.confirm else None,
                           lambda label: label.startswith(conf.LABEL_PREFIX))
        say(f"diagnose: every run before the fit from the library {lib.path} ({lib.form}, "
            f"{len(lib.manifest['runs'])} runs), none simulated"
            + ("; the explanations are confirmed by simulation at their fitted values (--confirm)" if cfg.confirm else
               "; no confirmation at the fitted values (--confirm asks for them): the set rests on the grid's "
               "interpolation"))
    else:
        lib = None
        executor = executor or get_executor()
        runs = _Runs(base, executor, store, say)
    base_setup = RunSetup(spec, protocol, base.params, base.penetration, crushing, True)
    porosity_match = None
    try:
        say(f"diagnose: {spec.name} · preset {protocol.name} · contact model {base.params.contact_model} · seeds "
            f"{', '.join(map(str, seeds))} · {lab.describe_depths()} · on {executor.describe()}")
        if cfg.recorded_porosity is not None:  # the baseline at the recorded specimen's density
            spec, porosity_match = _match_recorded_porosity(runs, base_setup, seeds, float(cfg.recorded_porosity), say)
            base = BaseSetup(spec, protocol, base.params, base.penetration, crushing)
            runs.base = base  # the same runs on disk and in memory, counted once
        # 1. baseline and its scatter
        null_seeds = list(cfg.null_seeds)
        try:
            res = runs.run(baseline_jobs(base, seeds, null_seeds))
        except LibraryError as exc:
            raise DiagnosisError(str(exc)) from None
        base_model = _model_from_results(res, "baseline", seeds, at, cfg.window_mm)
        if isinstance(base_model, Exception):
            raise DiagnosisError(f"the baseline cannot be run: {base_model}") from base_model
        null_model = _model_from_results(res, "null", null_seeds, at, cfg.window_mm) if null_seeds else None
        if isinstance(null_model, Exception):
            raise DiagnosisError(f"a null seed cannot be run: {null_model}") from null_model
        env = sig.seed_envelope(at, base_model.per_seed, null_kN=None if null_model is None else null_model.per_seed)
        problem = sig.level_problem(y, env.mean_kN)
        if problem:
            raise DiagnosisError(f"{', '.join(map(str, lab.paths)) or 'the recording'}: {problem}")
        # replicate recordings (parallel specimens): their mean against one specimen's scatter, with
        # their spread as its noise. Counting the mean of R specimens as 1/R of one specimen's scatter
        # named effects that are not there: with S = 3 seeds the seeds' own mean is the larger error
        # then (docs/diagnosis.md, "Replicate specimens, and more seeds")
        noise_all, noise_info = sig.recording_noise(lab.depth_mm, lab.force_kN,
                                                    lab.std_kN if len(lab.paths) > 1 else None, cfg.noise_fraction)
        noise = noise_all[lab.counted]
        scorer = _Scorer(y, env, noise)
        n = y.size
        chi_base = scorer.misfit(env.mean_kN, False)[0]
        p_base = sig.chi2_tail(chi_base, n)
        rmse_base = rmse_percent(y, env.mean_kN)
        # 2. locate
        located = sig.locate_ranges(at, y, env, noise)
        spacing = float(np.median(np.diff(lab.depth_mm))) if lab.depth_mm.size > 1 else cfg.window_mm
        rec_features = sig.curve_features(lab.depth_mm, lab.force_kN, lab.depth_range_mm)
        bands = sig.feature_bands(rec_features, _seed_features(base_model, lab, spacing))
        say(f"diagnose: baseline chi2 {chi_base:.1f} over {n} depths (P = {p_base:.3g}), RMSE {rmse_base:.1f} % of "
            f"the recording's mean force; seed level scatter {env.level_sd * 100:.0f} %; recording noise "
            f"{noise_info['fraction'] * 100:.1f} % ({noise_info['method']})")
        if all(p is not None for p in base_model.porosity):
            say(f"diagnose: the seeds' specimens: porosity {', '.join(f'{p:.3f}' for p in base_model.porosity)}"
                + ("" if porosity_match else " (a recorded specimen of another density shows as the density "
                                             "candidate; --recorded-porosity gives the lab's)"))
        for r in located:
            say(f"diagnose: {r['side']} the envelope from {r['from_mm']:g} to {r['to_mm']:g} mm "
                f"(max |z| {r['max_z']:.1f}, {r['mean_relative_percent']:+.0f} %)")
        for name, b in bands.items():
            if b["band"] is not None:
                say(f"diagnose: feature {name}: {b['value']:.3g} (seeds {b['band'][0]:.3g} .. {b['band'][1]:.3g}, "
                    f"z {b['z']:+.1f}){'  <- leaves the band' if b['departs'] else ''}")
        # 3. candidates, best-matching signature first
        table = get_candidates(cfg.candidates) if candidate_table is None else tuple(candidate_table)
        cands, prior_notes = knowledge.candidates_from_facts(
            [c for c in table if not (porosity_match and c.name == "density")], facts)
        fact_notes += prior_notes
        for note in prior_notes:
            say(f"diagnose: {note}")
        match = {c.name: sig.signature_match(bands, c.signature, c.two_sided) for c in cands}
        cands.sort(key=lambda c: -match[c.name])
        simulated = [c for c in cands if c.simulated]
        if cfg.max_simulated_candidates is not None:
            skipped = {c.name for c in simulated[int(cfg.max_simulated_candidates):]}
        else:
            skipped = set()
        say("diagnose: candidates by signature match: " + ", ".join(f"{c.name} {match[c.name]:+.2f}" for c in cands))
        chi_scale, a_scale = scorer.misfit(env.mean_kN, True)
        bic_base = chi_base
        bic_scale = chi_scale + math.log(n)
        rows = []
        base_paired, base_paired_rmse = scorer.paired(base_model.per_seed)
        fits = {}
        profiles = {}  # name -> (candidate, best fit with its profile): the intervals of the explanations
        # every simulated candidate's grid in one batch: the pool stays busy across candidates (the
        # grids are fixed, so no run waits for another candidate's fit)
        to_run = [c for c in simulated if c.name not in skipped]
        grids = candidate_grids(base, to_run)
        for c in to_run:
            say(f"diagnose: candidate {c.name} ({c.effect}): {c.parameter} at "
                f"{', '.join(f'{v:.3g}' for v in grids[c.name])} x {len(seeds)} seeds")
        jobs = candidate_jobs(base, seeds, to_run)
        t_batch = time.perf_counter()
        try:
            res = runs.run(jobs)
        except LibraryError as exc:
            raise DiagnosisError(str(exc)) from None
        batch_wall_s = time.perf_counter() - t_batch
        for c in cands:
            row = {"name": c.name, "effect": c.effect, "parameter": c.parameter, "stage": c.stage, "k": c.k,
                   "signature": c.signature, "signature_match": match[c.name], "free_force_scale": c.free_scale}
            t_c = time.perf_counter()
            if c.name in skipped:
                rows.append({**row, "status": "skipped", "reason": "signature match below the simulated budget"})
                continue
            if c.simulated:
                vals = grids[c.name]
                nodes, failure = [], None
                for v in vals:
                    m = _model_from_results(res, grid_label(c, v), seeds, at, cfg.window_mm)
                    if isinstance(m, Exception):
                        failure = f"{c.parameter} = {v:.3g}: {type(m).__name__}: {m}"
                        break
                    nodes.append((v, m))
                bv = c.baseline_value(base)
                if bv is not None and c.low <= bv <= c.high and all(abs(bv - v) > 1e-12 * max(1, abs(v)) for v in vals):
                    nodes.append((bv, base_model))
                if failure:
                    rows.append({**row, "status": "failed", "reason": failure})
                    say(f"diagnose: candidate {c.name} failed: {failure}")
                    continue
                fit = _fit_grid(c, nodes, scorer)
                fits[c.name] = (c, "simulated", nodes)
                fitted = {c.fitted_name: fit["value"]}
                row["grid"] = _grid_profile(c, nodes, scorer)
            else:
                grid = _post_grid(c, base_model, at, cfg.window_mm)
                fit = _fit_post(c, grid, scorer)
                fits[c.name] = (c, "post-processing", grid)
                fitted = dict(fit["values"])
                row["transform"] = fit["transform"]
            if c.free_scale:
                fitted["force_factor"] = fit["scale"]
            chi = fit["chi2"]
            bic = chi + c.k * math.log(n)
            model_kN = fit["scale"] * fit["per_seed"].mean(axis=0)
            profiles[c.name] = (c, fit)
            paired, paired_rmse = scorer.paired(fit["per_seed"])
            improved = int(np.count_nonzero((paired < base_paired) & (paired_rmse < base_paired_rmse)))
            d_base = bic_base - bic
            d_scale = bic_scale - bic if c.free_scale else None
            rmse = rmse_percent(y, model_kN)
            cost = {**runs.cost_of(f"{c.name}=" if c.simulated else None), "fit_wall_s": time.perf_counter() - t_c}
            if c.simulated:
                cost["batch_wall_s"] = batch_wall_s
            rows.append({**row, "status": "fitted", "fitted": fitted, "chi2": chi, "bic": bic,
                         "delta_bic_vs_baseline": d_base, "delta_bic_vs_force_factor": d_scale,
                         "paired_chi2": paired.tolist(), "paired_rmse_percent": paired_rmse.tolist(),
                         "seeds_improved": improved, "accepted": None,  # _passes_threshold_criterion, below
                         "rmse_percent": rmse, "misfit_cut": rmse_base / max(rmse, 1e-12), "model_kN": model_kN.tolist(),
                         "cost": cost})
            say(f"diagnose: candidate {c.name}: {_fmt_value(c, fitted)}: chi2 {chi:.1f}, BIC {bic:.1f} (baseline "
                f"{bic_base:.1f}; dBIC {d_base:+.1f}), {improved}/{len(seeds)} seeds better, RMSE {rmse:.1f} %")
    except BaseException:
        if own:
            executor.close()
        raise

    # 4. select: the threshold each candidate must pass is at least accept_delta_bic and at least what
    # it reaches on an effect-free held-out seed (leave-one-seed-out, S >= 3)
    held_out = (_held_out_seeds(fits, base_model, at, cfg.noise_fraction, null_model)
                if len(seeds) >= 3 or null_model is not None else None)
    trials = "held-out seeds" if null_model is None else "null seeds"
    inflation = 1.0
    if held_out is not None:
        inflation = max(1.0, float(np.mean(held_out["baseline_chi2"])) / n)
        p_base = sig.chi2_tail(chi_base / inflation, n)
    for r in rows:
        if r["status"] != "fitted":
            continue
        null = held_out["delta_bic"][r["name"]] if held_out is not None else []
        if held_out is not None and cfg.held_out_rule == "scaled":
            null = [x / max(1.0, c / n) for x, c in zip(null, held_out["baseline_chi2"])]
        r["held_out_delta_bic"] = null
        cuts = held_out["misfit_cut"][r["name"]] if held_out is not None else []
        r["held_out_misfit_cut"] = cuts
        if cfg.held_out_rule == "median":
            null_used = [float(np.median(null))] if null else []
        else:
            null_used = list(null)
        cuts_used = [float(np.median(cuts))] if cuts and cfg.held_out_rule in ("median", "median_cut") else list(cuts)
        r["threshold_delta_bic"] = max([cfg.accept_delta_bic] + null_used)
        r["threshold_misfit_cut"] = max([1.0] + cuts_used)
        r["accepted"] = _passes_threshold_criterion(r, cfg, len(seeds), rmse_base)
        say(f"diagnose: candidate {r['name']}: dBIC {r['delta_bic_vs_baseline']:+.1f} against a threshold of "
            f"{r['threshold_delta_bic']:.1f}" + (f" ({trials} {', '.join(f'{x:+.1f}' for x in null)})" if null else "")
            + f", RMSE cut {r['misfit_cut']:.2f}x against {r['threshold_misfit_cut']:.2f}x"
            + f", {r['seeds_improved']}/{len(seeds)} seeds better{' -> explains' if r['accepted'] else ''}")
    fitted_rows = [r for r in rows if r["status"] == "fitted"]
    ranked = sorted(fitted_rows, key=lambda r: r["bic"])
    accepted = [r for r in ranked if r["accepted"]]
    t_best = accepted[0] if accepted else None
    scale_row = {"name": "force_factor", "effect": "common force factor alone (no named physics)", "k": 1,
                 "chi2": chi_scale, "bic": bic_scale, "delta_bic_vs_baseline": bic_base - bic_scale,
                 "fitted": {"force_factor": a_scale}, "rmse_percent": rmse_percent(y, a_scale * env.mean_kN)}
    runner_up = []  # accepted candidates within 2 of the best's BIC: the recording hardly tells them apart
    if t_best is not None:
        t_verdict = "explained"
        runner_up = [r for r in accepted[1:] if r["bic"] - t_best["bic"] < 2.0]
        t_message = (f"{t_best['effect']} explains the mismatch (misfit cut {t_best['misfit_cut']:.1f}x, beyond the "
                   f"scatter): {_fmt_value(None, t_best['fitted'])}; RMSE {rmse_base:.1f} % -> {t_best['rmse_percent']:.1f} %, "
                   f"dBIC {t_best['delta_bic_vs_baseline']:.1f} against the baseline, better on "
                   f"{t_best['seeds_improved']}/{len(seeds)} seeds")
        if runner_up:
            t_message += "; nearly as good: " + ", ".join(r["effect"] for r in runner_up)
    elif p_base >= 0.01:
        t_verdict = "within_scatter"
        t_message = (f"within the simulation's scatter: nothing to add (baseline chi2 {chi_base:.1f} over {n} depths, "
                   f"P = {p_base:.2g}{'' if inflation == 1.0 else f' with the scatter scaled x{inflation:.2f} by the {trials}'}; "
                   f"no candidate improves the BIC beyond its threshold on most seeds)")
    else:
        t_verdict = "unexplained"
        looks = _describe_residual(located, bands, y, env.mean_kN, at)
        top = max(cands, key=lambda c: match[c.name]) if cands else None
        if top is not None and match[top.name] > 0.2:
            looks += f"; the features match the signature of {top.effect} best ({match[top.name]:+.2f})"
        if scale_row["delta_bic_vs_baseline"] >= cfg.accept_delta_bic:
            looks = f"a common force factor x{a_scale:.2f} (a level the stiffness and density in range do not reach); " + looks
        t_message = (f"none of my candidates explains it (baseline chi2 {chi_base:.1f} over {n} depths, P = {p_base:.2g}"
                   f"{'' if inflation == 1.0 else f' with the scatter scaled x{inflation:.2f} by the {trials}'}); "
                   f"the residual looks like: {looks}")

    # the verdict: the smallest set of hypotheses holding SET_MASS of the posterior (explanations.py)
    band = expl.band_check(at, y, env.mean_kN, env.band_half_kN)
    scatter = ev.Scatter(scorer.cov, inflation, ev.degrees_of_freedom(env.n_seeds, env.n_specimens - env.n_seeds),
                         ev.force_factor_prior_sd(env.level_sd))
    hypotheses = _hypotheses(rows, profiles, env, scorer, at, scatter, band)
    free_check = None if held_out is None else effect_free_check(held_out, at, inflation, cfg.baseline_prior)
    if free_check is not None:
        say(f"diagnose: the {trials} as effect-free recordings: the baseline in the 90 % set on "
            f"{free_check['baseline_in_set']} of {free_check['of']} (mean probability "
            f"{free_check['mean_baseline_probability']:.2f})")
    # two effects together, where no single hypothesis fits within the scatter (studies/pairs.py)
    asked = pairs.data_ask_for_pairs([h for h in hypotheses if h["name"] != "discrepancy"], n, inflation)
    pair = pairs.fit_pairs(fits, base_model.per_seed, scorer, scatter) if asked["asked"] else None
    if pair is not None:
        hypotheses.append(pair)
        say(f"diagnose: no single hypothesis fits within the scatter (best {asked['best_single']}: chi2/lambda "
            f"{asked['chi2_scaled']:.1f} > {asked['quantile']:.1f}): {len(pair['pairs'])} pairs tried, the best "
            f"{pair['name']} (chi2 {pair['chi2']:.1f})")
    hypotheses = expl.with_class_priors(hypotheses, cfg.baseline_prior)
    ranked_h = expl.posterior(hypotheses)
    members = expl.explanation_set(ranked_h)
    verdict_interpolated = expl.verdict_of(members)
    confirmations, measures = {}, {}
    # segments after the push: the recording's own (compared), or the probe (to propose a measurement)
    recorded_segments, segment_notes, recorded_meas = _recorded_segments(lab, facts, base)
    segments = recorded_segments or (deciding.probe_segments() if cfg.probe else ())
    seg_record = None
    try:
        if cfg.confirm:  # 5. the set's members simulated at their fitted values (studies/confirmation.py)
            def confirm(ranked, members, segs=segments, always=bool(recorded_segments)):
                return _confirm_members(ranked, members, cands, base, seeds, runs, scorer, at, cfg.window_mm, chi_base,
                                        rmse_base, scatter, say, segs, always)

            ranked_h, members, confirmations, measures = confirm(ranked_h, members)
            if recorded_meas and measures:  # the recording's segments against each explanation's
                ranked_h, members, seg_record = _weigh_recorded_segments(ranked_h, members, recorded_meas, measures,
                                                                         confirmations, confirm, say)
    finally:
        if own:
            executor.close()
    labels = {r["name"]: r["effect"] for r in rows} | {"baseline": "the baseline"}
    deciding_record = {"segments": [seg.label for seg in segments], "recorded": bool(recorded_segments),
                       "notes": segment_notes, "measures": dict(measures)}
    if seg_record is not None:
        deciding_record.update(seg_record)
    elif len(members) > 1 and measures:
        predicted = deciding.predictions(measures, ranked_h)
        deciding_record["predictions"] = predicted
        seps = deciding.separations({h["name"]: predicted[h["name"]] for h in members if h["name"] in predicted})
        prop = deciding.proposal(seps, labels)
        deciding_record.update(separations=seps, proposal=prop)
        if prop is not None:
            say(f"diagnose: the measurement that would decide: {prop['text']}")
    verdict = expl.verdict_of(members)
    named = [h for h in members if h["name"] not in ("baseline", "discrepancy")]
    by_name = {r["name"]: r for r in fitted_rows}
    for h in ranked_h:  # a pair, as a row of the candidate table would say it
        if h.get("class") == "pair":
            c_rmse = confirmations.get(h["name"], {}).get("rmse_percent")
            by_name[h["name"]] = {"name": h["name"], "effect": h["label"], "fitted": h["fitted"], "k": h["k"],
                                  "chi2": h["chi2"], "members": h["members"],
                                  "rmse_percent": c_rmse if c_rmse is not None else rmse_percent(y, h["model_kN"]),
                                  "delta_bic_vs_baseline": chi_base - h["chi2"] - h["k"] * math.log(n),
                                  "seeds_improved": None, "model_kN": h["model_kN"]}
    best = None
    if verdict == "explained":  # the table's row, with the set's fitted values and curve (its posterior)
        best = {**by_name[named[0]["name"]], "fitted": dict(named[0]["fitted"]), "model_kN": list(named[0]["model_kN"]),
                "rmse_percent": rmse_percent(y, named[0]["model_kN"])}
    said = expl.describe_set(members)
    scaled = '' if inflation == 1.0 else f' with the scatter scaled x{inflation:.2f} by the {trials}'
    if verdict == "explained":
        message = (f"{best['effect']} explains the mismatch: {said}; RMSE {rmse_base:.1f} % -> "
                   f"{best['rmse_percent']:.1f} %, dBIC {best['delta_bic_vs_baseline']:.1f} against the baseline"
                   + ("" if best["seeds_improved"] is None else
                      f", better on {best['seeds_improved']}/{len(seeds)} seeds"))
    elif verdict == "within":
        head = ("within the simulation's scatter: nothing to add" if len(members) == 1 else
                "within the simulation's scatter, but not alone: " + said)
        message = f"{head} (baseline chi2 {chi_base:.1f} over {n} depths, P = {p_base:.2g}{scaled})"
    elif verdict == "unexplained":
        looks = _describe_residual(located, bands, y, env.mean_kN, at)
        message = (f"none of my candidates explains it: {said} (baseline chi2 {chi_base:.1f} over {n} depths, "
                   f"P = {p_base:.2g}{scaled}); the residual looks like: {looks}")
    else:
        message = f"{said}; the recording does not tell them apart"  # the verdict, "ambiguous", is said before it
    if band["baseline_excluded"]:
        message += f"; {expl.describe_band(band)}: the baseline alone is ruled out"
    if t_verdict == "explained" and (best is None or t_best["name"] != best["name"]):
        message += f"; the threshold criterion alone names {t_best['effect']}"
    # RMSE after: the most probable member that is named physics or the baseline (a discrepancy fits any
    # smooth curve: its RMSE is no cut a model has earned)
    top_named = next((h for h in members if h["name"] != "discrepancy"), None)
    if top_named is None or top_named["name"] == "baseline":
        rmse_after = rmse_base
    elif top_named["name"] in confirmations and "rmse_percent" in confirmations[top_named["name"]]:
        rmse_after = confirmations[top_named["name"]]["rmse_percent"]
    else:
        rmse_after = by_name[top_named["name"]]["rmse_percent"]
    said_confirmed = _describe_confirmations(confirmations, labels)
    if said_confirmed:
        message += f"; {said_confirmed}"
    if confirmations and verdict != verdict_interpolated:
        message += f" (before the confirmations: {verdict_interpolated})"
    if deciding_record.get("proposal"):
        prop = deciding_record["proposal"]
        message += (f"; to decide, measure {prop['text']}" if prop["separates"] else
                    f"; no segment of the probe decides between them (the best, {prop['words']}: {prop['values']}, "
                    f"the closest pair {prop['min_z']:.1f} sd apart, within the seeds' scatter)")
    if deciding_record.get("set_before"):
        message += (f"; the recording's segments moved the set from {' or '.join(deciding_record['set_before'])} "
                    f"to {' or '.join(h['name'] for h in members)}")
    drawn = next((h for h in members if h["name"] != "baseline"), None)  # the curve the figure draws
    say(f"diagnose: {verdict}: {message}")
    wall = time.perf_counter() - t0
    data = _record(lab, spec, protocol, base, cfg, seeds, env, noise, noise_info, chi_base, p_base, rmse_base,
                   located, bands, rows, ranked, scale_row, verdict, message, best, rmse_after, runs.counts, wall,
                   store)
    data["nearly_as_good"] = [r["name"] for r in runner_up]
    data["explanations"] = [_public(h) for h in members]
    data["posterior"] = [_public(h) for h in ranked_h]
    data["band_check"] = band
    data["verdict_rule"] = {
        "evidence": "marginal likelihood: each candidate's interpolated family integrated over the uniform prior "
                    "on its range (log-uniform where searched in log scale), the force factor over N(1, s_a^2), s_a "
                    "the seeds' level scatter; the recording's residual a multivariate Student t with scale "
                    "lambda C, lambda the scatter scaling of the held-out or null seeds (1 without them); prior "
                    + ("mass equal per hypothesis class" if cfg.baseline_prior is None else
                       f"mass {cfg.baseline_prior:g} for the baseline, the rest equal per other hypothesis class")
                    + f" (the discrepancy's orders 1-{expl.DISCREPANCY_MAX_TERMS} and the pairs share theirs)",
        "baseline_prior": cfg.baseline_prior,
        "scatter": scatter.describe(),
        "set_mass": expl.SET_MASS, "interval_level": expl.INTERVAL_LEVEL,
        "verdicts": "explained: one candidate holds >= set_mass; within: the baseline is in the set; unexplained: the "
                    "discrepancy is the most probable; ambiguous: otherwise",
        "band_rule": "the baseline is ruled out (probability 0) when the recording lies outside the 95 % band of one fresh "
                     "effect-free specimen (Student t over the seeds and null seeds) "
                     "at half of the counted depths or more"}
    data["summary"]["explanations"] = said
    data["tables"].insert(0, {
        "caption": f"explanations: posterior probability of every hypothesis (its evidence integrated over its "
                   f"prior; the verdict's set holds >= {expl.SET_MASS:.0%}); intervals: {expl.INTERVAL_LEVEL:.0%} "
                   f"central credible intervals",
        "columns": ["name", "what", "probability", "in the set", "k", "ln evidence",
                    "probability, fitted (interval)"],
        "rows": [[h["name"], h["label"], round(h["probability"], 4), any(h is g for g in members), h["k"],
                  round(h["log_evidence"], 2), expl.describe_member(h)] for h in ranked_h]})
    data["deciding_measurement"] = deciding_record
    data["pairs"] = {**asked, "tried": [] if pair is None else pair["pairs"],
                     "meaning": "two simulated penetration candidates together, f_ab = f_a f_b / f_base per seed on "
                                "their grids; tried only when no single hypothesis fits within the scatter "
                                "(chi2 / lambda above the quantile of chi2 with n - k degrees of freedom)"}
    data["confirmation"] = {
        "asked": bool(cfg.confirm), "rounds_max": conf.MAX_ROUNDS, "verdict_before": verdict_interpolated,
        "cost": runs.cost_of(conf.LABEL_PREFIX),
        "members": {k: conf.public(v) for k, v in confirmations.items()},
        "meaning": "every simulated member of the set run at its fitted value on the seeds (the baseline's specimens, "
                   "or new formings for a forming candidate); its evidence is the simulated chi2, not the grid's "
                   "interpolation; 'improved': chi2 and RMSE below the baseline's"}
    if confirmations:
        data["tables"].insert(1, conf.confirmation_table(confirmations, labels))
    if lib is not None:
        data["library"] = {"path": str(lib.path), "form": lib.form, "runs_in_library": len(lib.manifest["runs"]),
                           "runs_read": runs.counts["simulations_from_library"],
                           "simulations_run": runs.counts["simulations_run"], "confirm": bool(cfg.confirm),
                           "package_version": lib.manifest["package_version"],
                           "built": lib.manifest.get("built", {}).get("date"),
                           "meaning": "every run before the fit read from the library, none simulated; "
                                      + ("the explanations confirmed by simulation at their fitted values" if cfg.confirm
                                         else "no confirmation at the fitted values (asked for with --confirm): the "
                                              "set rests on the grid's interpolation")}
        if not cfg.confirm:
            data["confirmation"]["why_not"] = "a diagnosis from a library simulates nothing unless --confirm asks"
    data["threshold_verdict"] = t_verdict
    data["threshold_message"] = t_message
    data["threshold_best"] = None if t_best is None else t_best["name"]
    data["lab_facts"] = [f.to_dict() for f in facts]
    data["lab_facts_used"] = fact_notes
    data["baseline"]["porosity_per_seed"] = base_model.porosity
    if porosity_match is not None:
        data["baseline"]["recorded_porosity"] = {**porosity_match, "formed_mean": float(np.mean(base_model.porosity))}
    if null_model is not None:
        data["baseline"]["null_seed_porosity"] = null_model.porosity
    data["held_out_seeds"] = None if held_out is None else {
        **{k: v for k, v in held_out.items() if not k.startswith("_")}, "scatter_inflation": inflation,
        "effect_free_check": free_check,
        "meaning": ("each null seed's baseline curve as an effect-free recording against all the seeds"
                    if null_model is not None else
                    "each seed's baseline curve as an effect-free recording against the other seeds") + ": its baseline "
                   "chi2 (mean / n = the factor the scatter is scaled by, at least 1) and the dBIC each candidate "
                   "reaches on it (a candidate must beat the largest, and accept_delta_bic, to be accepted)"}
    files = {}
    if out is not None:
        if plot:
            shown = None if drawn is None else {
                "effect": f"{drawn['label'] if drawn['name'] != 'discrepancy' else 'smooth discrepancy'} "
                          f"({drawn['probability']:.2f})",
                "fitted": {} if drawn["name"] == "discrepancy" else drawn["fitted"], "model_kN": drawn["model_kN"]}
            _plot(out / "diagnosis.png", lab, env, shown, None if shown is None else shown["model_kN"], verdict,
                  spec.name)
            data["figures"] = [{"file": "diagnosis.png", "caption": "recording, baseline envelope (mean and the 95 % "
                                                                     "band of one fresh specimen), the most probable explanation other than the baseline; "
                                                                     "residuals before and after"}]
            files["diagnosis_png"] = str(out / "diagnosis.png")
            if any(c.get("simulated") and "failed" not in c for c in confirmations.values()):
                plot_confirmations(out / "confirmation.png", lab, env, confirmations,
                                   labels, spec.name)
                data["figures"].append({"file": "confirmation.png", "caption": "the recording, the baseline envelope "
                                        "and each explanation simulated at its fitted value (mean and the 95 % band of "
                                        "one fresh specimen, times its force factor)"})
                files["confirmation_png"] = str(out / "confirmation.png")
        files["diagnosis_json"] = str(write_diagnosis_json(out, data))
    return DiagnosisResult(verdict, message, best, rows, data, files)
