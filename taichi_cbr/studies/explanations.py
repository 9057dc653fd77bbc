"""The verdict of a diagnosis as a set of explanations with posterior probabilities.

Pure numpy and the standard library (no Taichi, no simulation), used by :mod:`taichi_cbr.studies.diagnosis`.

Every hypothesis h (the baseline and each fitted candidate; the smooth **discrepancy**, "none of
the candidates", below; the best pair of candidates where the data ask for one) has a log evidence
ln E_h, its marginal likelihood (:mod:`taichi_cbr.studies.evidence`: each candidate's family
integrated over the prior on its range and on its force factor, the recording's residual a
multivariate Student t with scale lambda C). Each hypothesis **class** has a prior mass pi_h
(:func:`with_class_priors`): the baseline ``baseline_mass`` b and every other class (1 - b) / (H - 1),
or every one of the H classes the same mass when b is None; the discrepancy class spreads its mass
equally over its orders, so its evidence is the mean of its orders' evidences. The posterior is

    P(h | recording) = pi_h E_h / sum_g pi_g E_g,

0 for a hypothesis ruled out (the baseline, when the recording leaves the seeds' band over at
least half of the counted depths: :func:`band_check`). The verdict is the smallest set of
hypotheses, most probable first, that holds at least ``SET_MASS`` (0.9) of the posterior
(:func:`explanation_set`, :func:`verdict_of`).

The discrepancy (in the style of Kennedy and O'Hagan, with a parametric rather than a Gaussian-
process correction) is the baseline mean m(d) times a Legendre series in the scaled depth
x = 2 (d - d_lo) / (d_hi - d_lo) - 1:

    f(d) = m(d) (1 + sum_{j < K} beta_j P_j(x)),   K = 1 .. DISCREPANCY_MAX_TERMS,

K = 1 a common force factor, K = 2 a factor that changes linearly with depth, and so on. It is
linear in beta: with a normal prior on every coefficient (sd ``DISCREPANCY_PRIOR_SD``) it integrates
out exactly (:func:`discrepancy_fit`). Its prior, wide enough for any lab-plausible correction,
costs it more than a candidate whose family holds the recording's shape, so a candidate fitting
as well as a discrepancy of as many parameters is preferred, as physics that names the shape
should be.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
from numpy.polynomial import legendre

from taichi_cbr.studies.evidence import logsumexp

__all__ = ["normal_quantile", "SET_MASS", "DISCREPANCY_MAX_TERMS", "DISCREPANCY_PRIOR_SD", "INTERVAL_LEVEL", "VERDICTS", "band_check", "discrepancy_fit",
           "with_class_priors", "posterior", "explanation_set", "verdict_of", "describe_member", "describe_set",
           "SYMBOLS"]

#: the verdict's set holds at least this much of the posterior
SET_MASS = 0.9
#: the discrepancy's orders: 1 .. this many Legendre terms of a relative correction
DISCREPANCY_MAX_TERMS = 4
#: prior standard deviation of every coefficient of the discrepancy (a relative correction: P_j <= 1 on
#: [-1, 1], so one term of 1 sd moves the force by up to 50 %)
DISCREPANCY_PRIOR_SD = 0.5
#: the credible intervals of fitted values: central, this much of the posterior
INTERVAL_LEVEL = 0.95
#: verdicts: one named candidate holds >= SET_MASS; the baseline is in the set; the discrepancy is the
#: most probable; otherwise
VERDICTS = ("explained", "within", "unexplained", "ambiguous")
#: short names of fitted values in the terminal and the message
SYMBOLS = {"rolling_friction": "μr", "shear_modulus_Pa": "G", "sigma0_Pa": "σ0", "wall_friction": "μw",
           "speed_m_s": "v", "porosity_offset": "Δn", "ball_stiffness_factor": "k ×", "shift_mm": "shift",
           "toe_mm": "toe", "compliance_mm_per_kN": "C", "force_factor": "force ×"}
UNITS = {"shear_modulus_Pa": " Pa", "sigma0_Pa": " Pa", "speed_m_s": " m/s", "shift_mm": " mm", "toe_mm": " mm",
         "compliance_mm_per_kN": " mm/kN"}



def normal_quantile(p: float) -> float:
    """The standard normal quantile (``statistics.NormalDist``)."""
    return NormalDist().inv_cdf(p)



# ----------------------------------------------------------------------------- the band
def band_check(depth_mm, lab_kN, mean_kN, half_width_kN, min_fraction: float = 0.5) -> dict:
    """Where the recording leaves the band the report draws: mean +- ``half_width_kN`` at each counted
    depth, its lower edge at 0 kN; the half-width is the prediction band of one fresh effect-free
    specimen (:func:`~taichi_cbr.studies.signatures.prediction_half_width`).

    Returns ``{"outside_depths", "counted_depths", "outside_fraction", "outside_ranges": [{"from_mm",
    "to_mm", "side", "mean_relative_percent"}], "baseline_excluded"}``; ``baseline_excluded`` when
    the recording lies outside at ``min_fraction`` (half) of the counted depths or more: the
    baseline cannot then be the whole explanation, whatever its chi2 under the scaled scatter says.
    """
    d = np.asarray(depth_mm, float)
    y = np.asarray(lab_kN, float)
    m = np.asarray(mean_kN, float)
    half = np.asarray(half_width_kN, float)
    lo, hi = np.maximum(m - half, 0.0), m + half
    side = np.where(y > hi, 1, np.where(y < lo, -1, 0))
    ranges = []
    k = 0
    while k < d.size:
        if side[k] == 0:
            k += 1
            continue
        j = k
        while j + 1 < d.size and side[j + 1] == side[k]:
            j += 1
        rel = (y[k:j + 1] - m[k:j + 1]) / np.maximum(np.abs(m[k:j + 1]), 1e-12)
        ranges.append({"from_mm": float(d[k]), "to_mm": float(d[j]), "side": "above" if side[k] > 0 else "below",
                       "mean_relative_percent": float(np.mean(rel) * 100.0)})
        k = j + 1
    outside = int(np.count_nonzero(side))
    frac = outside / max(d.size, 1)
    return {"band": "seed mean +- the 95 % prediction half-width of one fresh effect-free specimen "
                    "(Student t over the seeds and null seeds) at each counted depth, lower edge 0 kN",
            "outside_depths": outside, "counted_depths": int(d.size), "outside_fraction": float(frac),
            "outside_ranges": ranges, "min_fraction": float(min_fraction),
            "baseline_excluded": bool(d.size > 0 and frac >= min_fraction)}


def describe_band(check: dict) -> str:
    """The band check in words (where the recording leaves the band)."""
    where = "; ".join(f"{r['side']} from {r['from_mm']:g} to {r['to_mm']:g} mm, {r['mean_relative_percent']:+.0f} %"
                      if r["from_mm"] != r["to_mm"] else
                      f"{r['side']} at {r['from_mm']:g} mm, {r['mean_relative_percent']:+.0f} %"
                      for r in check["outside_ranges"])
    return (f"the recording lies outside the band of one fresh effect-free specimen at {check['outside_depths']} of "
            f"{check['counted_depths']} counted depths ({where})")


# ----------------------------------------------------------------------------- the discrepancy
def discrepancy_fit(depth_mm, lab_kN, mean_kN, scatter, max_terms: int = DISCREPANCY_MAX_TERMS,
                    prior_sd: float = DISCREPANCY_PRIOR_SD, level: float = INTERVAL_LEVEL) -> dict:
    """The baseline plus a smooth relative correction (module docstring), every order K = 1 ..
    ``max_terms``, each coefficient with a normal prior of sd ``prior_sd``: linear in beta, so it
    integrates out exactly, y - m ~ t_nu(0, Sigma + s^2 Phi Phi^T) under the diagnosis' ``scatter``
    (:class:`~taichi_cbr.studies.evidence.Scatter`), Phi_ij = m_i P_j(x_i).

    Returns the class's ``log_evidence`` (the log mean over the orders of their evidences), the most
    probable order's ``terms``, ``coefficients`` (their posterior means at the scale Sigma) with
    ``intervals`` (+- the ``level`` normal quantile of their posterior sd), ``chi2`` (under the
    unscaled covariance, at the posterior mean), ``model_kN``, and every order's ``log_evidence``
    (``orders``).
    """
    d = np.asarray(depth_mm, float)
    y = np.asarray(lab_kN, float)
    m = np.asarray(mean_kN, float)
    n = y.size
    lo, hi = float(d.min()), float(d.max())
    x = 2.0 * (d - lo) / (hi - lo) - 1.0 if hi > lo else np.zeros_like(d)
    chol = scatter.chol
    b = np.linalg.solve(chol, y - m)
    q = normal_quantile(0.5 + level / 2.0)
    orders = []
    for k in range(1, max(1, min(int(max_terms), n - 1)) + 1):
        phi = m[:, None] * legendre.legvander(x, k - 1)
        a = np.linalg.solve(chol, phi)
        post_cov = np.linalg.inv(a.T @ a + np.eye(k) / prior_sd ** 2)
        beta = post_cov @ (a.T @ b)
        le = scatter.log_density_full(y - m, prior_sd ** 2 * phi @ phi.T)
        se = np.sqrt(np.diag(post_cov))
        model = m + phi @ beta
        r = np.linalg.solve(chol, y - model)
        orders.append({"terms": k, "log_evidence": le, "chi2": float(r @ r) * scatter.inflation,
                       "coefficients": beta.tolist(),
                       "intervals": [[float(c - q * e), float(c + q * e)] for c, e in zip(beta, se)],
                       "model_kN": model.tolist()})
    les = np.array([o["log_evidence"] for o in orders])
    best = orders[int(np.argmax(les))]
    le = logsumexp(les) - math.log(len(orders))
    return {**best, "log_evidence": float(le),
            "orders": [{k: o[k] for k in ("terms", "chi2", "log_evidence")} for o in orders],
            "prior_sd": float(prior_sd),
            "basis": "m(d) P_j(x), Legendre P_j, x = the counted depths scaled to [-1, 1]"}


# ----------------------------------------------------------------------------- the posterior and the set
def with_class_priors(hypotheses: list[dict], baseline_mass: float | None = None) -> list[dict]:
    """Copies of ``hypotheses`` with each class's prior mass as ``prior`` and its log as ``log_prior``:
    the baseline ``baseline_mass``, the other classes an equal share of the rest (None: every class
    the same mass). A prior mass for the baseline says how often a recording of this specimen is
    expected to need nothing added before it is read; the alternatives share the rest evenly, so that
    adding a candidate to the table does not lower the baseline's prior."""
    n = len(hypotheses)
    names = [h["name"] for h in hypotheses]
    if baseline_mass is not None and not 0.0 < float(baseline_mass) < 1.0:
        raise ValueError(f"baseline_mass must be in (0, 1), got {baseline_mass!r}")
    if baseline_mass is None or "baseline" not in names or n == 1:
        masses = [1.0 / n] * n
    else:
        b = float(baseline_mass)
        masses = [b if name == "baseline" else (1.0 - b) / (n - 1) for name in names]
    return [{**h, "prior": float(m), "log_prior": float(math.log(m))} for h, m in zip(hypotheses, masses)]


def posterior(hypotheses: list[dict]) -> list[dict]:
    """Posterior probabilities of ``hypotheses`` (``{"name", "log_evidence", "log_prior"?,
    "excluded"?, ...}``; without ``log_prior`` a class of equal prior mass): prior times evidence,
    normalised over those not ``excluded`` (these get 0). Returns copies with ``probability``, sorted
    most probable first (ties: input order)."""
    le = np.array([h["log_evidence"] + h.get("log_prior", 0.0) if not h.get("excluded") else -np.inf
                   for h in hypotheses], float)
    if not np.any(np.isfinite(le)):
        raise ValueError("every hypothesis is excluded: no posterior")
    p = np.exp(le - logsumexp(le[np.isfinite(le)]))
    out = [{**h, "probability": float(pi)} for h, pi in zip(hypotheses, p)]
    return [out[i] for i in sorted(range(len(out)), key=lambda i: -out[i]["probability"])]


def explanation_set(ranked: list[dict], mass: float = SET_MASS) -> list[dict]:
    """The smallest set of hypotheses (``ranked`` by :func:`posterior`, most probable first) holding
    at least ``mass`` of the posterior."""
    out, total = [], 0.0
    for h in ranked:
        if h["probability"] <= 0.0:
            break
        out.append(h)
        total += h["probability"]
        if total >= mass - 1e-12:
            break
    return out


def verdict_of(members: list[dict], mass: float = SET_MASS) -> str:
    """``explained``: one member other than the baseline and the discrepancy holds >= ``mass``;
    ``within``: the baseline is in the set; ``unexplained``: the discrepancy is the most probable
    member; ``ambiguous`` otherwise."""
    names = [h["name"] for h in members]
    if len(members) == 1 and names[0] not in ("baseline", "discrepancy") and members[0]["probability"] >= mass - 1e-12:
        return "explained"
    if "baseline" in names:
        return "within"
    if names and names[0] == "discrepancy":
        return "unexplained"
    return "ambiguous"


# ----------------------------------------------------------------------------- words
def _num(v: float) -> str:
    return f"{v:.2g}" if abs(v) >= 1e4 or (v != 0 and abs(v) < 1e-2) else f"{v:.3g}"


def describe_member(h: dict) -> str:
    """``rolling resistance (0.64, μr 0.21–0.27, force × 0.93)``: label, probability, fitted values
    (their interval where the fit gives one)."""
    parts = [f"{h['probability']:.2f}"]
    if h["name"] == "discrepancy":
        parts.append(f"{h['fitted']['terms']} smooth term{'s' if h['fitted']['terms'] != 1 else ''}")
    else:
        for key, v in (h.get("fitted") or {}).items():
            sym = SYMBOLS.get(key, key)
            iv = (h.get("intervals") or {}).get(key)
            unit = UNITS.get(key, "")
            if key == "force_factor":
                parts.append(f"{sym} {v:.2f}")
            elif iv is not None and _num(iv[0]) != _num(iv[1]):
                parts.append(f"{sym} {_num(iv[0])}–{_num(iv[1])}{unit}")
            else:
                parts.append(f"{sym} {_num(v)}{unit}")
    return f"{h['label']} ({', '.join(parts)})"


def describe_set(members: list[dict]) -> str:
    """The set in words: ``a (0.64, ...) or b (0.29, ...)``."""
    return " or ".join(describe_member(h) for h in members)
