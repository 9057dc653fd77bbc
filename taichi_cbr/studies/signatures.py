"""Features of a force-depth curve, the simulation's seed envelope, and the statistics of a mismatch.

Pure numpy functions (no Taichi, no simulation) used by :mod:`taichi_cbr.studies.diagnosis`.
Depths in mm, forces in kN throughout.

Seed envelope and noise model
-----------------------------
The simulation is run on S replicate seeds (common random numbers: every candidate uses the
same formed specimens). At the counted depths d_1..d_n the seed curves F_s(d) give the mean
m(d) and a two-part scatter: a **level** part, each seed's curve being ``(1 + o_s) m(d)`` (the
least-squares factor of the seed's deviation on the mean curve, variance tau^2 over the seeds),
and a per-depth **jitter** e_s(d) (variance sigma_j(d)^2; relative to m(d), half the depth's own
estimate and half the value pooled over depths: S = 2-3 seeds give a poor per-depth variance).
The jitter is relative: at the recording's force level it is scaled by rho = mean(F_lab) /
mean(m); the level part is not (a recording at another level than m deviates along m, which is
what tau measures). The same covariance serves every model compared (so chi^2 differences are
likelihood ratios). The recording adds
its own noise sigma_r(d) (from replicate recordings, else from its high-frequency residual,
never below ``DEFAULT_NOISE_FRACTION`` of the force). A recording compared with the mean of the
S seeds then has the covariance

    C = (1 + 1/S) ((1 - w) (tau^2 m m^T + rho^2 diag(sigma_j^2)) + w S_seeds) + diag(sigma_r^2)

(one specimen drawn from the model's population, plus the uncertainty of the S-seed mean, plus
the recording's noise), S_seeds the seeds' sample covariance (their shape modes: curves that fan
out with depth, which level and jitter alone miss), w = 0.5, and a model curve f misfits it by chi^2 = r^T C^-1 r, r = F_lab - f.
A common force factor a (the re-fitted stiffness) is fitted in closed form (generalised least
squares). Forces that are zero (the piston not yet bearing) need no special case: the
residuals are in force, not log force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_NOISE_FRACTION",
    "FEATURES",
    "SeedEnvelope",
    "seed_envelope",
    "recording_noise",
    "covariance",
    "level_ratio",
    "chi2",
    "chi2_with_scale",
    "FORCE_FACTOR_RANGE",
    "chi2_tail",
    "curve_features",
    "feature_bands",
    "locate_ranges",
    "signature_match",
]

#: relative recording noise assumed when no replicate is given and the curve's own
#: high-frequency residual is smaller (a load ring / load cell reads to about 1-2 %)
DEFAULT_NOISE_FRACTION = 0.02

#: feature name -> (unit, meaning); every feature is computed by :func:`curve_features`
FEATURES = {
    "zero_offset_mm": ("mm", "depth where the line through the readings between 1 and 3 mm meets zero force"),
    "initial_slope_kN_per_mm": ("kN/mm", "slope of that line"),
    "initial_curvature": ("-", "quadratic coefficient over 0-3 mm x (3 mm)^2 / F(3 mm): > 0 concave upward"),
    "log_level": ("-", "ln of the mean force over the counted depths (recording - model: the log-ratio)"),
    "ratio_5_2.5": ("-", "F(5 mm) / F(2.5 mm) (clipped to 0-20)"),
    "late_curvature": ("-", "quadratic coefficient over 4-8 mm x (4 mm)^2 / mean F there: < 0 softening"),
    "load_drops": ("-", "readings lower than the one before by more than 5 % of the curve's largest force"),
}


# ----------------------------------------------------------------------------- envelope
@dataclass(frozen=True, eq=False)
class SeedEnvelope:
    """The simulation's curve and scatter over S seeds at the counted depths.

    depth_mm: the n counted depths [mm]; per_seed_kN: (S, n) forces [kN]; mean_kN: m(d) [kN];
    level_sd: tau, the standard deviation over seeds of the level factor o_s [-];
    jitter_sd_kN: sigma_j(d) [kN]; band_kN: standard deviation over the seeds at each depth [kN];
    band_half_kN: half-width of the band one fresh effect-free specimen falls in at each depth
    (:func:`prediction_half_width`) [kN]; n_specimens: K, the effect-free specimens the scatter
    is estimated from (the S seeds and the null seeds).
    """

    depth_mm: np.ndarray
    per_seed_kN: np.ndarray
    mean_kN: np.ndarray
    level_sd: float
    jitter_sd_kN: np.ndarray
    band_kN: np.ndarray
    sample_cov_kN2: np.ndarray | None = None
    band_half_kN: np.ndarray | None = None
    n_specimens: int = 0

    @property
    def n_seeds(self) -> int:
        return int(self.per_seed_kN.shape[0])


#: per-depth probability that one fresh effect-free specimen lies inside the band (the band rule's)
BAND_COVERAGE = 0.95


def prediction_half_width(per_specimen_kN, n_mean: int, coverage: float = BAND_COVERAGE,
                          min_fraction: float = 0.01) -> np.ndarray:
    """Half-width [kN], at each depth, of the band around the mean of ``n_mean`` seed curves that one
    fresh effect-free specimen falls in with probability ``coverage``: the Student-t prediction
    interval t_{K-1,(1+c)/2} s sqrt(1 + 1/n_mean), s the standard deviation (ddof 1) over the K
    effect-free specimens ``per_specimen_kN`` (K, n) (the seeds, and null seeds where there are),
    at least ``min_fraction`` x the largest mean force. With K = 3 the factor on s is 4.97, with
    K = 6 (3 seeds and 3 null seeds) 2.78: a band of 2 s over three seeds holds a fresh specimen
    at a depth about 70 % of the time, not 95 %."""
    from scipy.stats import t as student_t

    f = np.atleast_2d(np.asarray(per_specimen_kN, dtype=float))
    k = f.shape[0]
    if k < 2:
        raise ValueError(f"the prediction band needs at least 2 effect-free specimens, got {k}")
    if not 0.0 < coverage < 1.0:
        raise ValueError(f"coverage must be in (0, 1), got {coverage!r}")
    floor = min_fraction * max(float(np.max(np.abs(f.mean(axis=0)))), 1e-12)
    sd = np.maximum(f.std(axis=0, ddof=1), floor)
    return float(student_t.ppf(0.5 + 0.5 * coverage, k - 1)) * math.sqrt(1.0 + 1.0 / int(n_mean)) * sd


def seed_envelope(depth_mm, per_seed_kN, min_fraction: float = 0.01, null_kN=None) -> SeedEnvelope:
    """:class:`SeedEnvelope` of (S, n) seed forces at depths ``depth_mm``; S >= 2. ``null_kN``:
    (N, n) forces of null seeds: effect-free specimens that are not in the model's mean (the
    candidates are simulated on the S seeds only) but are in the scatter's sample.

    The mean m is the S seeds'; the scatter of one specimen (tau, sigma_j, the sample covariance,
    the prediction band) is estimated from all K = S + N effect-free specimens around their own
    mean, K - 1 degrees of freedom: three seeds that happen to agree (measured: `fast` single-9.5
    seeds 1-3, level sd 2.5 %, where 44 effect-free specimens of that specimen give 24 %) must not
    make the scatter that narrow when null seeds say otherwise.
    Floors: tau >= ``min_fraction`` and sigma_j >= ``min_fraction`` x the largest mean force
    (two seeds that happen to agree must not make the scatter zero).
    """
    f = np.atleast_2d(np.asarray(per_seed_kN, dtype=float))
    d = np.asarray(depth_mm, dtype=float)
    s, n = f.shape
    if s < 2:
        raise ValueError(f"the seed envelope needs at least 2 seeds, got {s}")
    if n != d.size:
        raise ValueError(f"{n} forces per seed for {d.size} depths")
    specimens = f if null_kN is None else np.vstack([f, np.atleast_2d(np.asarray(null_kN, dtype=float))])
    if specimens.shape[1] != n:
        raise ValueError(f"{specimens.shape[1]} forces per null seed for {n} depths")
    k = specimens.shape[0]
    m = f.mean(axis=0)
    m_all = specimens.mean(axis=0)
    r = specimens - m_all
    mm = float(m_all @ m_all)
    o = (r @ m_all) / mm if mm > 0 else np.zeros(k)
    tau = max(float(np.sqrt(np.sum(o ** 2) / (k - 1))), min_fraction)
    e = r - np.outer(o, m_all)
    floor = min_fraction * max(float(np.max(np.abs(m))), 1e-12)
    scale = np.maximum(np.abs(m_all), floor)
    local = np.sum((e / scale) ** 2, axis=0) / (k - 1)  # relative to the force at the depth
    rel = np.sqrt(0.5 * local + 0.5 * float(local.mean()))
    jitter = np.maximum(rel * np.maximum(np.abs(m), floor), floor)
    band = f.std(axis=0, ddof=1)
    half = prediction_half_width(specimens, s, min_fraction=min_fraction)
    return SeedEnvelope(d, f, m, tau, jitter, band, (r.T @ r) / (k - 1), half, int(k))


def recording_noise(depth_mm, force_kN, replicate_sd_kN=None, default_fraction: float = DEFAULT_NOISE_FRACTION):
    """Noise of a recording at each depth [kN] and how it was found.

    Replicates: their standard deviation (at least ``default_fraction`` of the force). One
    recording: the high-frequency residual, i.e. the median absolute second difference of the
    readings / (0.6745 sqrt 6) relative to the force (white noise of relative size e gives
    second differences of sd e F sqrt 6), at least ``default_fraction``. Returns
    ``(noise_kN, {"method", "fraction"})``; a floor of 0.5 % of the largest force keeps zero
    readings finite. The second differences take the readings as evenly spaced in depth
    (``depth_mm`` is checked for that: steps within 10 % of their median), as lab readings are;
    unevenly spaced readings fall back to the default.
    """
    d = np.asarray(depth_mm, dtype=float)
    f = np.asarray(force_kN, dtype=float)
    steps = np.diff(d)
    even = steps.size > 0 and np.all(np.abs(steps - np.median(steps)) <= 0.1 * abs(np.median(steps)))
    top = max(float(np.max(np.abs(f))), 1e-12)
    if replicate_sd_kN is not None and np.any(np.asarray(replicate_sd_kN) > 0):
        sd = np.maximum(np.asarray(replicate_sd_kN, dtype=float), default_fraction * np.abs(f))
        frac = float(np.median(sd / np.maximum(np.abs(f), 1e-3 * top)))
        return np.maximum(sd, 0.005 * top), {"method": "replicate recordings", "fraction": frac}
    frac = default_fraction
    method = f"default {default_fraction * 100:g} % (the high-frequency residual is smaller)"
    pos = f > 0.05 * top
    if even and f.size >= 5 and np.count_nonzero(pos) >= 5:
        d2 = f[2:] - 2 * f[1:-1] + f[:-2]
        scale = np.abs(f[1:-1])
        ok = pos[1:-1]
        est = float(np.median(np.abs(d2[ok]) / scale[ok]) / (0.6745 * math.sqrt(6.0)))
        if est > default_fraction:
            frac, method = est, "high-frequency residual of the recording (second differences)"
    return np.maximum(frac * np.abs(f), 0.005 * top), {"method": method, "fraction": frac}


#: weight of the seeds' sample covariance in the seed part of :func:`covariance` (the rest is the
#: structured level + jitter model): the sample covariance carries the seeds' shape modes (curves
#: that fan out with depth), the structured part keeps the covariance full-rank with 2-3 seeds
SAMPLE_WEIGHT = 0.5


def covariance(env: SeedEnvelope, noise_kN, n_mean: int | None = None, level_ratio: float = 1.0) -> np.ndarray:
    """C = k ((1 - w) (tau^2 m m^T + rho^2 diag(sigma_j^2)) + w S_seeds) + diag(noise^2) [kN^2],
    k = 1 + 1/n_mean, S_seeds the seeds' sample covariance, w = :data:`SAMPLE_WEIGHT`.

    ``n_mean``: seeds averaged in the model curve (default S; 0: k = 1); ``level_ratio``: rho,
    the force level the baseline's relative jitter applies at (mean recorded / mean baseline force).
    """
    n = env.n_seeds if n_mean is None else n_mean
    k = 1.0 + (1.0 / n if n else 0.0)
    m = env.mean_kN
    structured = env.level_sd ** 2 * np.outer(m, m) + level_ratio ** 2 * np.diag(env.jitter_sd_kN ** 2)
    seeds = structured if env.sample_cov_kN2 is None else (
        (1 - SAMPLE_WEIGHT) * structured + SAMPLE_WEIGHT * env.sample_cov_kN2)
    return k * seeds + np.diag(np.asarray(noise_kN, dtype=float) ** 2)


def level_ratio(env: SeedEnvelope, lab_kN, limits=(0.1, 10.0)) -> float:
    """rho = mean recorded force / mean baseline force over the counted depths (clipped to ``limits``)."""
    base = float(np.mean(env.mean_kN))
    return float(np.clip(np.mean(lab_kN) / base, *limits)) if base > 0 else 1.0


def chi2(residual_kN, cov) -> float:
    """r^T C^-1 r of a residual [kN] under covariance ``cov`` [kN^2]."""
    r = np.asarray(residual_kN, dtype=float)
    return float(r @ np.linalg.solve(cov, r))


#: range of the common force factor: about what a ball-stiffness re-fit over 0.1-10 x buys (measured
#: on the tiny single-4.75 specimen: x 0.2 -> 0.3-0.7 x the force, x 5 -> 1.4-1.9 x)
FORCE_FACTOR_RANGE = (1.0 / 3.0, 3.0)


def chi2_with_scale(lab_kN, model_kN, cov, scale_range=FORCE_FACTOR_RANGE) -> tuple[float, float]:
    """Misfit of ``a x model`` with the common force factor a fitted by generalised least
    squares, constrained to ``scale_range`` (the misfit is quadratic in a, so clipping the
    unconstrained optimum gives the constrained one); returns ``(chi2, a)``."""
    y = np.asarray(lab_kN, dtype=float)
    f = np.asarray(model_kN, dtype=float)
    ci_f = np.linalg.solve(cov, f)
    den = float(f @ ci_f)
    a = float(y @ ci_f) / den if den > 0 else 1.0
    a = float(np.clip(a, *scale_range))
    return chi2(y - a * f, cov), a



def force_factor_interval(lab_kN, model_kN, cov, inflation: float = 1.0, q: float = 1.96):
    """The force factor on ``model_kN`` that fits the recording (:func:`chi2_with_scale`) and its
    interval, +- ``q`` standard errors sqrt(``inflation`` / m' C^-1 m), within ``FORCE_FACTOR_RANGE``:
    ``(a, [low, high] or None)``."""
    m = np.asarray(model_kN, float)
    _chi, a = chi2_with_scale(lab_kN, m, cov)
    den = float(m @ np.linalg.solve(np.asarray(cov, float), m))
    if den <= 0:
        return float(a), None
    se = math.sqrt(inflation / den)
    lo, hi = FORCE_FACTOR_RANGE
    return float(a), [max(a - q * se, lo), min(a + q * se, hi)]

def chi2_tail(x: float, dof: int) -> float:
    """P(chi^2_dof >= x) (Wilson-Hilferty normal approximation; exact enough for a verdict)."""
    if dof <= 0:
        return 1.0
    z = ((x / dof) ** (1.0 / 3.0) - (1.0 - 2.0 / (9.0 * dof))) / math.sqrt(2.0 / (9.0 * dof))
    return 0.5 * math.erfc(z / math.sqrt(2.0))


# ----------------------------------------------------------------------------- features
def _line(d, f, lo, hi):
    sel = (d >= lo - 1e-9) & (d <= hi + 1e-9)
    if np.count_nonzero(sel) < 2 or np.ptp(d[sel]) == 0:
        return None
    return np.polyfit(d[sel], f[sel], 1)


def _quad(d, f, lo, hi):
    sel = (d >= lo - 1e-9) & (d <= hi + 1e-9)
    if np.count_nonzero(sel) < 3:
        return None
    return np.polyfit(d[sel], f[sel], 2)


def curve_features(depth_mm, force_kN, counted=(1.0, 8.0)) -> dict:
    """The signature features of a curve read at ``depth_mm`` (see :data:`FEATURES`).

    A feature that cannot be computed (too few readings, a line that never rises) is NaN.
    """
    d = np.asarray(depth_mm, dtype=float)
    f = np.asarray(force_kN, dtype=float)
    top = max(float(np.max(f)), 1e-12)
    out = {name: float("nan") for name in FEATURES}
    line = _line(d, f, 1.0, 3.0)
    if line is not None:
        out["initial_slope_kN_per_mm"] = float(line[0])
        if line[0] > 0:
            out["zero_offset_mm"] = float(np.clip(-line[1] / line[0], -3.0, 3.0))
    q = _quad(d, f, 0.0, 3.0)
    f3 = float(np.interp(3.0, d, f))
    if q is not None and f3 > 0:
        out["initial_curvature"] = float(np.clip(q[0] * 9.0 / f3, -20.0, 20.0))
    sel = (d >= counted[0] - 1e-9) & (d <= counted[1] + 1e-9)
    mean = float(np.mean(f[sel])) if np.any(sel) else float("nan")
    if mean > 0:
        out["log_level"] = math.log(mean)
    f25, f5 = float(np.interp(2.5, d, f)), float(np.interp(5.0, d, f))
    out["ratio_5_2.5"] = float(np.clip(f5 / f25, 0.0, 20.0)) if f25 > 0 else 20.0
    q = _quad(d, f, 4.0, 8.0)
    late = f[(d >= 4.0) & (d <= 8.0)]
    if q is not None and late.size and late.mean() > 0:
        out["late_curvature"] = float(np.clip(q[0] * 16.0 / late.mean(), -20.0, 20.0))
    out["load_drops"] = float(np.count_nonzero(np.diff(f) < -0.05 * top))
    return out


def feature_bands(recording: dict, seeds: list[dict], min_band: dict | None = None) -> dict:
    """Each feature of the recording against the seeds': value, seed mean, band (2 sd), z.

    z = (recording - seed mean) / sd over the seeds (ddof 1, at least ``min_band[name]``);
    ``departs`` when |z| > 2 (the recording leaves the simulation's band).
    """
    floors = {"zero_offset_mm": 0.05, "initial_slope_kN_per_mm": 1e-4, "initial_curvature": 0.1, "log_level": 0.02,
              "ratio_5_2.5": 0.05, "late_curvature": 0.05, "load_drops": 0.5, **(min_band or {})}
    out = {}
    for name in FEATURES:
        vals = np.array([s[name] for s in seeds], dtype=float)
        vals = vals[np.isfinite(vals)]
        rec = recording[name]
        if vals.size < 2 or not math.isfinite(rec):
            out[name] = {"value": rec, "seed_mean": float(vals.mean()) if vals.size else None, "band": None,
                         "z": None, "departs": False}
            continue
        mean = float(vals.mean())
        sd = max(float(vals.std(ddof=1)), floors.get(name, 0.0))
        z = (rec - mean) / sd
        out[name] = {"value": rec, "seed_mean": mean, "band": [mean - 2 * sd, mean + 2 * sd], "z": float(z),
                     "departs": bool(abs(z) > 2.0)}
    return out


def locate_ranges(depth_mm, lab_kN, env: SeedEnvelope, noise_kN, threshold: float = 2.0) -> list[dict]:
    """Depth ranges where the recording leaves the envelope: |z(d)| > ``threshold`` at
    consecutive depths, z = (F_lab - m) / sqrt(C_dd) (:func:`covariance`).

    Returns ``[{"from_mm", "to_mm", "side": "above"/"below", "max_z", "mean_relative_percent"}]``.
    """
    d = np.asarray(depth_mm, dtype=float)
    y = np.asarray(lab_kN, dtype=float)
    sd = np.sqrt(np.diag(covariance(env, noise_kN, level_ratio=level_ratio(env, y))))
    z = (y - env.mean_kN) / sd
    out = []
    k = 0
    while k < d.size:
        if abs(z[k]) <= threshold:
            k += 1
            continue
        sign = np.sign(z[k])
        j = k
        while j + 1 < d.size and abs(z[j + 1]) > threshold and np.sign(z[j + 1]) == sign:
            j += 1
        sl = slice(k, j + 1)
        rel = (y[sl] - env.mean_kN[sl]) / np.maximum(np.abs(env.mean_kN[sl]), 1e-12)
        out.append({"from_mm": float(d[k]), "to_mm": float(d[j]), "side": "above" if sign > 0 else "below",
                    "max_z": float(np.max(np.abs(z[sl]))), "mean_relative_percent": float(np.mean(rel) * 100.0)})
        k = j + 1
    return out


def signature_match(bands: dict, signature: dict, two_sided: bool = False) -> float:
    """How well the departures of the features agree with an expected signature, in [-1, 1].

    ``signature``: feature -> +1 / -1, the way the recording differs from the baseline when the
    effect is present. Score: mean over the signature's features of sign x clip(z, -3, 3) / 3;
    ``two_sided`` (an effect that may act either way): the better of both signs.
    """
    terms = []
    for name, direction in signature.items():
        z = (bands.get(name) or {}).get("z")
        terms.append(0.0 if z is None else direction * float(np.clip(z, -3.0, 3.0)) / 3.0)
    if not terms:
        return 0.0
    score = float(np.mean(terms))
    return abs(score) if two_sided else score


# ----------------------------------------------------------------------------- is it a penetration curve?
#: a swing counts as an oscillation when the force turns back by more than this fraction of the
#: curve's largest force (load drops of a granular packing are 5-30 % of it; a specimen crushed down
#: to a low plateau swings by up to about 40 % of its largest force there)
OSCILLATION_SWING = 0.5
#: reversals of direction (each by at least OSCILLATION_SWING) above which a curve oscillates
OSCILLATION_REVERSALS = 4
#: a recording whose force level is this many times the model's, or 1 / this, is another unit or
#: another test: beyond the candidates' reach, their force factor (1/3-3) times what a grid alone
#: moves the level by (density 10-60 x on loose spheres; crushing or soft Hertz contacts down to
#: a few per cent of the force)
LEVEL_FACTOR_LIMIT = 200.0


def penetration_curve_problem(depth_mm, force_kN) -> str | None:
    """A sentence saying what a recording looks like when it is not a CBR penetration curve
    (None when it is one): a curve that falls from its first reading, or that oscillates
    (OSCILLATION_REVERSALS reversals of at least OSCILLATION_SWING of its largest force). A curve
    that rises and then gives way (a peak, then a fall) is a penetration curve."""
    d = np.asarray(depth_mm, dtype=float)
    f = np.asarray(force_kN, dtype=float)
    if f.size < 3:
        return f"{f.size} readings: too few to be a penetration curve"
    top = float(np.max(np.abs(f)))
    if top <= 0.0:
        return "every force is zero"
    reversals, direction, anchor = 0, 0, f[0]
    for value in f[1:]:
        step = value - anchor
        if direction >= 0 and value > anchor:
            anchor = value
            direction = 1 if direction == 0 else direction
        elif direction <= 0 and value < anchor:
            anchor = value
            direction = -1 if direction == 0 else direction
        elif abs(step) >= OSCILLATION_SWING * top:  # turned back by a swing
            reversals += 1
            direction, anchor = -direction, value
    if reversals >= OSCILLATION_REVERSALS:
        return (f"the force turns back {reversals} times by more than {OSCILLATION_SWING:.0%} of its largest value: it "
                "oscillates, which a penetration curve does not (load drops of a packing are single and smaller)")
    if int(np.argmax(f)) == 0 and f[-1] < 0.5 * f[0]:
        return (f"the force falls from its first reading ({f[0]:.4g} kN at {d[0]:g} mm to {f[-1]:.4g} kN at {d[-1]:g} mm): "
                "a penetration curve rises from zero as the piston goes in; are the depths reversed?")
    return None


def level_problem(lab_kN, model_kN) -> str | None:
    """A sentence when the recording's force level is LEVEL_FACTOR_LIMIT times the model's or
    1 / that (None otherwise): another unit or another test, which no candidate explains."""
    lab = float(np.median(np.abs(np.asarray(lab_kN, dtype=float))))
    model = float(np.median(np.abs(np.asarray(model_kN, dtype=float))))
    if lab <= 0.0 or model <= 0.0:
        return None
    ratio = lab / model
    if ratio > LEVEL_FACTOR_LIMIT or ratio < 1.0 / LEVEL_FACTOR_LIMIT:
        unit = " (x1000: newtons read as kN?)" if 300.0 < ratio < 3000.0 else (
            " (x0.001: kN read as N?)" if 1 / 3000.0 < ratio < 1 / 300.0 else "")
        return (f"the recording carries {ratio:.3g} x the model's force (median {lab:.4g} kN against {model:.4g} kN)"
                f"{unit}: another unit or another test than this specimen's, beyond what any candidate can explain")
    return None
