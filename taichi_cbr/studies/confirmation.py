"""Confirmation of a diagnosis' explanations by simulation: each member of the verdict's set runs at
its fitted value, and its evidence is read from those runs instead of the grid's interpolation.

Pure numpy and the standard library (no Taichi): :mod:`taichi_cbr.studies.diagnosis` runs the jobs
this module lists and hands the curves back.

The fit of a simulated candidate interpolates the seed curves between its grid nodes
(:func:`taichi_cbr.studies.diagnosis._fit_grid`): a good fit between two nodes is a claim about a
simulation nobody ran. Here every simulated member of the set (a candidate at its fitted value,
the same seeds, the baseline's formed specimens where the candidate acts in penetration, new
formings where it acts in forming) is simulated, and

    chi2_confirmed = min_a (y - a m_c)^T C^-1 (y - a m_c)     (a = 1 without a free force factor),

m_c the mean of the confirmed seed curves, C the diagnosis' covariance. Its evidence is the
family's, corrected by how the simulation at the fitted value v differs from the interpolation
there:

    ln E_confirmed = ln E_family + ln p(y | m_c) - ln p(y | m_interpolated(v))

(:mod:`~taichi_cbr.studies.evidence`: the force factor integrated out where the candidate has one);
the posterior is renormalised over every hypothesis, and the set and the verdict are read again. A
member that does not improve on the baseline (chi2 and RMSE both lower) is reported as not
confirmed; a member the revision brings into the set unconfirmed is confirmed in a second round
(``MAX_ROUNDS``).

A pair of candidates (:mod:`~taichi_cbr.studies.pairs`) runs with both changes at their fitted
values. A post-processing member (seating, frame compliance) is a transform of the baseline's own seed
curves at its fitted values: its fit ran no interpolation between simulations, and it is recorded
as confirmed exactly (no simulation). The baseline is simulated already; the discrepancy names no
physics to simulate.

Each confirmation also records the recording against the confirmed envelope (the 95 % band of one
fresh specimen from the confirmed seeds' curves, :func:`~taichi_cbr.studies.signatures.prediction_half_width`,
times the force factor): ``inside_band`` when it lies outside at fewer than half of
the counted depths (the rule that rules the baseline out, :func:`~taichi_cbr.studies.explanations.band_check`),
with the depths outside counted.
"""

from __future__ import annotations

import math

import numpy as np

from taichi_cbr.studies import explanations as expl
from taichi_cbr.studies import signatures as sig

__all__ = ["LABEL_PREFIX", "MAX_ROUNDS", "fitted_value", "confirmation_label", "plan", "interval_plans",
           "score_confirmation", "exact_confirmation", "failed_confirmation", "revise", "public",
           "confirmation_table"]

#: the run label of a confirmation: ``confirm:<candidate>=<value>`` (the ledger's and the cache's)
LABEL_PREFIX = "confirm:"
#: rounds of confirmation: members entering the set after a revision are confirmed once more
MAX_ROUNDS = 2


def fitted_value(member: dict, candidate) -> float | None:
    """The fitted value of ``candidate``'s own parameter in ``member`` (None when it has none)."""
    v = (member.get("fitted") or {}).get(candidate.fitted_name)
    return None if v is None else float(v)


def confirmation_label(candidate, value: float) -> str:
    return f"{LABEL_PREFIX}{candidate.name}={value:.6g}"


def plan(member: dict, candidates: dict, base):
    """What confirms ``member``: ``(label, setup, free_scale, values)`` for a simulated candidate at
    its fitted value or a pair of them (:mod:`~taichi_cbr.studies.pairs`) with both values; None
    for the baseline, the discrepancy and a post-processing candidate (nothing to simulate)."""
    from taichi_cbr.studies.pairs import pair_setup

    if member.get("class") == "pair":
        ca, cb = (candidates[m] for m in member["members"])
        va, vb = fitted_value(member, ca), fitted_value(member, cb)
        label = f"{LABEL_PREFIX}{ca.name}={va:.6g}+{cb.name}={vb:.6g}"
        return label, pair_setup(ca, va, cb, vb, base), bool(member["free_scale"]), {ca.fitted_name: va,
                                                                                     cb.fitted_name: vb}
    c = candidates.get(member["name"])
    if c is None or not c.simulated:
        return None
    v = fitted_value(member, c)
    if v is None:
        return None
    return confirmation_label(c, v), c.setup(v, base), bool(c.free_scale), {c.fitted_name: v}


def interval_plans(member: dict, candidates: dict, base) -> list:
    """The two ends of ``member``'s credible interval of its own parameter, low then high, each as
    :func:`plan`'s ``(label, setup, free_scale, values)``, or None for an end at the fitted value (a
    posterior whose mode is at its grid's end: that end is the fitted run). Empty for a pair, the
    baseline, the discrepancy, a post-processing candidate and an interval that is the fitted value."""
    c = candidates.get(member["name"])
    if member.get("class") == "pair" or c is None or not c.simulated:
        return []
    v = fitted_value(member, c)
    ends = (member.get("intervals") or {}).get(c.fitted_name)
    if v is None or ends is None or len(ends) != 2 or not all(e is not None and math.isfinite(float(e)) for e in ends):
        return []
    out = [None if float(e) == v else (confirmation_label(c, float(e)), c.setup(float(e), base), bool(c.free_scale),
                                       {c.fitted_name: float(e)}) for e in ends]
    return out if any(p is not None for p in out) else []


def score_confirmation(member: dict, free_scale: bool, values: dict, per_seed, scorer, at_mm, chi_base: float,
                       rmse_base: float, scatter, rmse) -> dict:
    """The confirmed fit of ``member`` (simulated at ``values``) from its seed curves ``per_seed``
    (S, n) at the counted depths ``at_mm``: chi2 (with a force factor re-fitted where ``free_scale``),
    its log evidence (module docstring; ``scatter`` the diagnosis'
    :class:`~taichi_cbr.studies.evidence.Scatter`), the RMSE [%] (``rmse(lab, model)``), whether it
    improves on the baseline, and the recording against the confirmed envelope
    (:func:`~taichi_cbr.studies.explanations.band_check`)."""
    ps = np.atleast_2d(np.asarray(per_seed, float))
    mean = ps.mean(axis=0)
    chi, a = scorer.misfit(mean, free_scale)
    model = a * mean
    # the band one fresh specimen of the confirmed model falls in (from its S curves alone)
    half = a * (sig.prediction_half_width(ps, ps.shape[0]) if ps.shape[0] > 1 else np.zeros_like(mean))
    at_fit = float(scatter.log_density(scorer.y - mean, mean if free_scale else None))
    log_evidence = float(member["log_evidence"]) + at_fit - float(member.get("log_density_at_fit", at_fit))
    r = float(rmse(scorer.y, model))
    band = expl.band_check(at_mm, scorer.y, model, half)
    improved = bool(chi < chi_base and r < rmse_base)
    single = next(iter(values.values())) if len(values) == 1 else None
    return {"name": member["name"], "simulated": True, "value": single, "values": dict(values),
            "force_factor": float(a) if free_scale else None,
            "chi2_interpolated": float(member["chi2"]), "chi2": float(chi),
            "log_density_interpolated": member.get("log_density_at_fit"), "log_density": at_fit,
            "log_evidence": log_evidence, "rmse_percent": r, "rmse_baseline_percent": float(rmse_base),
            "chi2_baseline": float(chi_base), "improved": improved, "model_kN": model.tolist(),
            "band_half_kN": half.tolist(), "outside_fraction": band["outside_fraction"],
            "outside_depths": band["outside_depths"], "inside_band": not band["baseline_excluded"],
            "seeds": int(ps.shape[0])}


def exact_confirmation(member: dict, rmse_after: float, rmse_base: float, chi_base: float) -> dict:
    """A post-processing member: its fit is exact (a transform of the baseline's seed curves)."""
    return {"name": member["name"], "simulated": False, "value": None, "force_factor": None,
            "chi2_interpolated": float(member["chi2"]), "chi2": float(member["chi2"]),
            "log_evidence": float(member["log_evidence"]), "rmse_percent": float(rmse_after),
            "rmse_baseline_percent": float(rmse_base), "chi2_baseline": float(chi_base),
            "improved": bool(member["chi2"] < chi_base and rmse_after < rmse_base),
            "note": "a transform of the baseline's seed curves: no interpolation between simulations, no run needed"}


def failed_confirmation(member: dict, error: Exception) -> dict:
    return {"name": member["name"], "simulated": True, "failed": f"{type(error).__name__}: {error}",
            "chi2_interpolated": float(member["chi2"]), "improved": False}


def revise(ranked: list[dict], confirmations: dict) -> list[dict]:
    """The hypotheses of ``ranked`` (:func:`~taichi_cbr.studies.explanations.posterior`'s output)
    with every confirmed one's evidence replaced by its confirmation's (a failed confirmation keeps
    the interpolated evidence and says so), re-normalised: the new posterior, most probable first.
    A confirmed member's ``model_kN`` becomes the confirmed curve."""
    out = []
    for h in ranked:
        h = {k: v for k, v in h.items() if k != "probability"}
        c = confirmations.get(h["name"])
        if c is not None and "failed" not in c and c.get("simulated"):
            h.update(chi2=c["chi2"], log_evidence=c["log_evidence"], model_kN=list(c["model_kN"]),
                     confirmed=True, chi2_interpolated=c["chi2_interpolated"])
            if c.get("force_factor") is not None:
                h["fitted"] = {**h["fitted"], "force_factor": c["force_factor"]}
        elif c is not None:
            h["confirmed"] = "failed" not in c
        out.append(h)
    return expl.posterior(out)


def public(confirmation: dict) -> dict:
    """A confirmation as diagnosis.json records it (its curves rounded)."""
    out = dict(confirmation)
    for key in ("model_kN", "band_half_kN"):
        if key in out:
            out[key] = [round(float(x), 6) for x in out[key]]
    return out


def confirmation_table(confirmations: dict, labels: dict) -> dict:
    """The report's table of the confirmations (``labels``: name -> what it is in words)."""
    rows = []
    for name, c in confirmations.items():
        if "failed" in c:
            rows.append([name, labels.get(name, name), "failed: " + c["failed"], "", "", "", ""])
            continue
        rows.append([name, labels.get(name, name), "simulated" if c["simulated"] else "exact (transform)",
                     f"{c['chi2_interpolated']:.1f} -> {c['chi2']:.1f}",
                     f"{c['rmse_baseline_percent']:.1f} -> {c['rmse_percent']:.1f}",
                     "yes" if c["improved"] else "no",
                     "" if not c["simulated"] else
                     f"{c['outside_depths']} ({c['outside_fraction']:.0%})"])
    return {"caption": "confirmation by simulation: each member of the set run at its fitted value on the seeds; chi2 "
                       "interpolated -> simulated; RMSE of the baseline -> of the confirmed curve; depths outside the "
                       "confirmed envelope (95 % band of one fresh specimen)",
            "columns": ["name", "what", "how", "chi2", "RMSE %", "improves on the baseline", "depths outside"],
            "rows": rows}
