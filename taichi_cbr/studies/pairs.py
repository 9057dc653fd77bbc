"""Two effects together: the best pair of simulated candidates as one more hypothesis class.

Pure numpy and the standard library (no Taichi), used by :mod:`taichi_cbr.studies.diagnosis`.

Each simulated candidate of the penetration stage has its seed curves on a grid (the baseline's own
formed specimens, common random numbers). Two of them acting together are approximated, seed by
seed, by multiplying their relative effects on the baseline,

    f_ab,s(d) = f_a,s(d; v_a) f_b,s(d; v_b) / f_base,s(d),

with each candidate's curves interpolated between its grid nodes as for a single fit; the pair is
fitted over both values on a grid of ``N_FINE`` x ``N_FINE`` points (and a common force factor where
either candidate has one). Its evidence integrates that grid under the product of the two
candidates' priors (the force factor integrated out, :mod:`~taichi_cbr.studies.evidence`), and the **pair class** carries the mass of one hypothesis class spread
equally over the pairs tried (its evidence is the mean of theirs, as the discrepancy's orders).

Where the data ask for it: the class is tried only when no single hypothesis fits the recording
within the scatter, i.e. when the least chi2 / lambda of the baseline and the single candidates
exceeds the ``ASK_LEVEL`` quantile of chi2 with n - k degrees of freedom. A pair nested around a
single effect that already fits would only dilute that effect's probability with its extra
parameter's worth of Occam factor.

Left out of pairs: candidates of the forming stage (density: its specimens are not the baseline's,
so the product of relative effects has no common specimen) and the post-processing candidates (a
transform of interpolated curves); and the pairs in ``CONFLICTS``, whose two candidates would set
the same input (none now: Hertz contacts and rolling resistance compose as ``hertz+rolling``). The confirmation by simulation (:mod:`~taichi_cbr.studies.confirmation`)
runs the pair's two changes together (:func:`pair_setup`) and replaces the product's evidence by the
simulated one.
"""

from __future__ import annotations

import itertools
import math
from statistics import NormalDist

import numpy as np

from taichi_cbr.studies import evidence as ev
from taichi_cbr.studies import explanations as expl
from taichi_cbr.studies import signatures as sig

__all__ = ["N_FINE", "ASK_LEVEL", "CONFLICTS", "pairable", "pair_name", "chi2_quantile", "data_ask_for_pairs",
           "fit_pairs", "pair_setup"]

#: points per candidate's value on the pair's grid
N_FINE = 25
#: a pair is tried when the best single hypothesis' chi2 / lambda exceeds this quantile of chi2_(n-k)
ASK_LEVEL = 0.99
#: candidate pairs that set the same input and cannot act together (Hertz and rolling compose as
#: the contact model hertz+rolling: no conflict)
CONFLICTS: tuple = ()


def chi2_quantile(level: float, dof: int) -> float:
    """The ``level`` quantile of chi2 with ``dof`` degrees of freedom (Wilson-Hilferty)."""
    k = max(int(dof), 1)
    z = NormalDist().inv_cdf(level)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


def pairable(candidate) -> bool:
    return candidate.stage == "penetration"


def pair_name(a: str, b: str) -> str:
    return f"{a}+{b}"


def data_ask_for_pairs(singles: list[dict], n: int, inflation: float, level: float = ASK_LEVEL) -> dict:
    """Whether the pair class is tried: ``singles`` the baseline and the fitted candidates
    (``{"name", "chi2", "k", "excluded"?}``). Returns ``{"asked", "best_single", "chi2_scaled",
    "quantile"}``: asked when the best single hypothesis' chi2 / ``inflation`` exceeds the ``level``
    quantile of chi2 with n - k degrees of freedom (an excluded baseline counts as not fitting)."""
    usable = [h for h in singles if not h.get("excluded")]
    if not usable:
        return {"asked": True, "best_single": None, "chi2_scaled": None, "quantile": None}
    scores = [(h["chi2"] / inflation - chi2_quantile(level, n - h["k"]), h) for h in usable]
    margin, best = min(scores, key=lambda t: t[0])
    return {"asked": bool(margin > 0), "best_single": best["name"], "chi2_scaled": float(best["chi2"] / inflation),
            "quantile": float(chi2_quantile(level, n - best["k"])), "level": level}


def _fine(candidate, nodes, n_fine: int):
    """The candidate's values and interpolated seed curves on ``n_fine`` points: ``(values (m,),
    per_seed (m, S, n), prior weights (m,))`` (the interpolation of the single fit, linear in the
    log where the candidate's range is searched in log scale; the weights its prior's,
    :func:`~taichi_cbr.studies.evidence.grid_prior_weights`)."""
    nodes = sorted(nodes, key=lambda t: t[0])
    u = np.array([math.log(v) if candidate.log else float(v) for v, _ in nodes])
    stacks = np.stack([np.asarray(m.per_seed, float) for _, m in nodes])
    fine = np.linspace(u[0], u[-1], n_fine)
    out = []
    for x in fine:
        j = int(np.clip(np.searchsorted(u, x) - 1, 0, len(u) - 2))
        t = 0.0 if u[j + 1] == u[j] else (x - u[j]) / (u[j + 1] - u[j])
        out.append((1 - t) * stacks[j] + t * stacks[j + 1])
    values = np.exp(fine) if candidate.log else fine
    return values, np.stack(out), candidate.prior_weights(values)


def fit_pairs(fits: dict, base_per_seed, scorer, scatter, n_fine: int = N_FINE) -> dict | None:
    """The pair class from the single candidates' grids ``fits`` (name -> (candidate, "simulated",
    nodes [(value, model with per_seed (S, n))]); others are skipped) and the baseline's seed curves
    ``base_per_seed`` (S, n), under the diagnosis' ``scatter`` (:class:`~taichi_cbr.studies.evidence.Scatter`).
    Returns None when fewer than two candidates can pair, else the class as a hypothesis (``name``
    the best pair's, ``pairs`` every pair's best fit and log evidence)."""
    usable = {name: (c, nodes) for name, (c, kind, nodes) in fits.items() if kind == "simulated" and pairable(c)}
    names = sorted(usable)
    y = scorer.y
    base = np.asarray(base_per_seed, float)
    safe = np.where(np.abs(base) > 1e-12, base, 1e-12)
    fine = {name: _fine(usable[name][0], usable[name][1], n_fine) for name in names}
    q = expl.normal_quantile(0.5 + expl.INTERVAL_LEVEL / 2.0)
    tried = []
    for a, b in itertools.combinations(names, 2):
        if frozenset({a, b}) in CONFLICTS:
            continue
        ca, cb = usable[a][0], usable[b][0]
        free = ca.free_scale or cb.free_scale
        k = ca.k + cb.k - (1 if ca.free_scale and cb.free_scale else 0)
        va, fa, wa = fine[a]
        vb, fb, wb = fine[b]
        # every point's mean curve: mean over seeds of f_a f_b / f_base
        means = np.einsum("isn,jsn->ijn", fa / safe, fb) / base.shape[0]
        means = means.reshape(va.size * vb.size, -1)
        weights = np.outer(wa, wb).ravel()
        fam = ev.family_evidence(scatter, y, means, weights, free)
        best = fam["mode"]  # the fitted values: the posterior's mode
        i, j = divmod(best, vb.size)
        fitted = {ca.fitted_name: float(va[i]), cb.fitted_name: float(vb[j])}
        intervals = {ca.fitted_name: ev.credible_interval(np.repeat(va, vb.size), fam["posterior"], expl.INTERVAL_LEVEL),
                     cb.fitted_name: ev.credible_interval(np.tile(vb, va.size), fam["posterior"], expl.INTERVAL_LEVEL)}
        model = means[best]
        if free:  # the level the recording asks for there (as for a single candidate)
            a_fit, intervals["force_factor"] = sig.force_factor_interval(y, model, scorer.cov, scatter.inflation, q)
            fitted["force_factor"] = a_fit
            model = a_fit * model
        tried.append({"name": pair_name(a, b), "members": [a, b], "k": k, "chi2": float(scorer.misfit(model, False)[0]),
                      "log_evidence": fam["log_evidence"],
                      "log_density_at_fit": float(fam["log_density"][best]), "fitted": fitted,
                      "intervals": intervals, "free_scale": bool(free), "model_kN": model.tolist(),
                      "label": f"{ca.effect} and {cb.effect} together"})
    if not tried:
        return None
    les = np.array([p["log_evidence"] for p in tried])
    top = tried[int(np.argmax(les))]
    le = ev.logsumexp(les) - math.log(len(tried))
    return {**top, "log_evidence": float(le), "class": "pair",
            "pairs": [{k: p[k] for k in ("name", "chi2", "k", "log_evidence", "fitted")} for p in tried],
            "approximation": "f_ab = f_a f_b / f_base per seed, each interpolated on its grid"}


def pair_setup(ca, va: float, cb, vb: float, base):
    """The run of candidates ``ca`` at ``va`` and ``cb`` at ``vb`` together: ``cb``'s change applied
    to ``ca``'s setup, on the baseline's formed specimens (both act in the penetration)."""
    from taichi_cbr.studies.candidates import BaseSetup

    first = ca.setup(va, base)
    on_first = BaseSetup(first.spec, first.protocol, first.params, first.penetration, first.crushing)
    both = cb.setup(vb, on_first)
    if not (first.reuse and both.reuse):
        raise ValueError(f"{ca.name} and {cb.name}: a pair acts on the baseline's formed specimens only")
    return both
