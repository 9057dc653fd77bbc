"""The measurement that would decide between the explanations of a set, and its use when recorded.

Pure numpy, scipy.stats and the standard library (no Taichi), used by :mod:`taichi_cbr.studies.diagnosis`.

When a diagnosis ends with more than one explanation, the force-depth push alone does not tell
them apart. A test can go on after the push (:mod:`taichi_cbr.lab.segments`): hold the piston,
unload it, reload it. The confirmation runs of the set's members (:mod:`taichi_cbr.studies.
confirmation`) are made with those segments appended (``PROBE_SEGMENTS``; the push to 8 mm, and
so the fit, is the same run to the bit), and each member's measures are read per seed: the force
kept after the hold [%], the elastic rebound of the unload [mm], the reload stiffness [kN/mm] and
the reload's force against the force before the unload [-]. For every measure and every pair of
members

    z_ab = |mean_a - mean_b| / sqrt(sd_a^2 + sd_b^2)   (sd over the seeds, ddof 1),

and the measure proposed is the one whose smallest z over the pairs is largest; it separates the
set beyond the seeds' scatter when that z is at least ``SEPARATES_Z``.

**A recording with segments.** A recording that carries the same kinds of segments (a
``segment`` column) is compared on them: the members' runs then take the recording's segments
(:func:`virtual_segments`: a lab hold of T at its rate v_lab lasts T v_lab / v_sim in the virtual
test, so that the piston would have travelled the same distance at either rate; unload and reload
as recorded), and every member with a prediction gets the log likelihood of the recorded measures

    ln L_h = sum_m ln t_(n-1)(x_m; mean_h,m, sqrt(sd_h,m^2 (1 + 1/n) + e_m^2)),

the predictive distribution of one more specimen from n seeds of unknown mean and scatter (Student's
t with n - 1 degrees of freedom, scale sd sqrt(1 + 1/n); Gelman et al., Bayesian Data Analysis,
3rd ed., sec. 3.2), widened by e_m, the reading error of measure m (``READING_ERROR``: relative and
absolute parts; with one seed, a normal of e_m alone). Three seeds' sd is itself uncertain: the t's
tails keep a member whose seeds happen to agree closely from being ruled out by one reading.
A measure in kN (the reload stiffness) is predicted at the member's fitted force factor
(:func:`predictions`): the push fitted the recording as that factor times the member's curve, so
its reload is that factor times the simulated one; lengths and ratios are the simulated ones. A
post-processing explanation (seating, frame compliance) predicts the segments from the baseline's
runs (:func:`post_processed_measures`). Hypotheses without a prediction (the discrepancy,
members not simulated, hypotheses outside the set) get the largest ln L of those with one: they
cannot gain from a measurement they do not predict, and the ones that predict it badly lose
against them. The posterior is renormalised and the set read again.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PROBE_SEGMENTS", "MEASURES", "SEPARATES_Z", "READING_ERROR", "INTERVAL_WEIGHTS", "LAB_RATE_MM_PER_MIN",
           "member_measures", "post_processed_measures", "at_force_factor", "predictions", "interval_end_predictions",
           "separations", "proposal", "virtual_segments", "recorded_measures", "log_likelihoods", "update_posterior"]

#: the segments a diagnosis appends to its confirmation runs to propose a deciding measurement:
#: hold 20 ms (at `fast`'s 19 mm/s the piston would travel 0.4 mm in that time), unload to contact
#: lost, reload to the depth the unload started from
PROBE_SEGMENTS = (("hold", {"time_s": 0.02}), ("unload", {}), ("reload", {}))
#: kind -> (measure, unit, words)
MEASURES = {"hold": (("force_kept_percent", "%", "the force kept after the hold"),),
            "unload": (("rebound_mm", "mm", "the elastic rebound of the unload"),),
            "reload": (("stiffness_kN_per_mm", "kN/mm", "the reload stiffness"),
                       ("force_ratio", "", "the reload's force against the force before the unload"))}
#: a measure separates two explanations when their means differ by this many combined seed sd
SEPARATES_Z = 2.0
#: measure -> (relative, absolute) reading error of a lab's measure
READING_ERROR = {"force_kept_percent": (0.0, 1.0), "rebound_mm": (0.02, 0.01), "stiffness_kN_per_mm": (0.05, 0.0),
                 "force_ratio": (0.0, 0.02)}
#: weights of the low end, the fitted value and the high end of a member's 95 % credible interval
#: (explanations.INTERVAL_LEVEL) in its segments' likelihood: three-point Gauss-Hermite quadrature
#: (nodes at the mean and +-sqrt(3) sd, weights 1/6, 2/3, 1/6), the interval's ends (+-1.96 sd of a
#: normal) standing in for the outer nodes
INTERVAL_WEIGHTS = (1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0)
#: a lab's penetration rate when the recording states none (GB/T 50123, ASTM D1883: 1 mm/min)
LAB_RATE_MM_PER_MIN = 1.0


def probe_segments():
    """:data:`PROBE_SEGMENTS` as :class:`~taichi_cbr.lab.segments.Segment` objects."""
    from taichi_cbr.lab.segments import Segment

    return tuple(Segment(kind, **fields) for kind, fields in PROBE_SEGMENTS)


def _key(segment: int, kind: str, name: str) -> str:
    return f"{segment}:{kind}:{name}"


def measures_of_run(result: dict) -> dict:
    """``{"<segment>:<kind>:<measure>": value}`` of one run's segments (its ``penetration.segments``)."""
    out = {}
    for seg in (result.get("penetration") or {}).get("segments") or ():
        for name, _unit, _words in MEASURES.get(seg["kind"], ()):
            v = seg.get(name)
            if v is not None and math.isfinite(float(v)):
                out[_key(int(seg["segment"]), seg["kind"], name)] = float(v)
    return out


def member_measures(results_per_seed: list[dict]) -> dict:
    """``{measure key: [value per seed]}`` over the seeds' runs (only measures every seed has)."""
    per = [measures_of_run(r) for r in results_per_seed]
    keys = set(per[0]) if per else set()
    for p in per[1:]:
        keys &= set(p)
    return {k: [p[k] for p in per] for k in sorted(keys)}


def post_processed_measures(name: str, fitted: dict, baseline_results: list[dict]) -> dict | None:
    """``{measure key: [value per seed]}`` of a post-processing explanation, from the baseline's
    runs with the segments (one per seed), or None for an explanation that is no such transform.

    ``seating`` moves the depth zero only: the baseline's measures. ``frame_compliance`` C [mm/kN]
    adds C F to every recorded displacement (:class:`~taichi_cbr.lab.transforms.FrameCompliance`;
    Oliver & Pharr 1992, eq. 1): an unload from F0 to F1 rebounds C (F0 - F1) more, and a reload's
    stiffness k is read as 1 / (1/k + C); a hold's force kept and the reload's force ratio are
    the baseline's."""
    if name not in ("seating", "frame_compliance") or not baseline_results:
        return None
    c = float((fitted or {}).get("compliance_mm_per_kN", 0.0)) if name == "frame_compliance" else 0.0
    per = []
    for result in baseline_results:
        m = measures_of_run(result)
        for seg in (result.get("penetration") or {}).get("segments") or ():
            kind, i = seg["kind"], int(seg["segment"])
            if kind == "unload" and _key(i, kind, "rebound_mm") in m:
                drop = float(seg.get("from_force_kN", 0.0)) - float(seg.get("to_force_kN", 0.0))
                m[_key(i, kind, "rebound_mm")] += c * drop
            if kind == "reload" and m.get(_key(i, kind, "stiffness_kN_per_mm"), 0.0) > 0.0:
                m[_key(i, kind, "stiffness_kN_per_mm")] = 1.0 / (1.0 / m[_key(i, kind, "stiffness_kN_per_mm")] + c)
        per.append(m)
    keys = set.intersection(*(set(p) for p in per))
    return {k: [p[k] for p in per] for k in sorted(keys)} or None


def _in_kN(key: str) -> bool:
    _seg, kind, name = key.split(":")
    return any(n == name and unit.startswith("kN") for n, unit, _w in MEASURES.get(kind, ()))


def at_force_factor(measures: dict, factor: float | None) -> dict:
    """``measures`` (measure key -> values per seed) with every measure in kN times ``factor``
    (None: 1)."""
    f = 1.0 if factor is None else float(factor)
    return {k: ([v * f for v in vals] if _in_kN(k) else list(vals)) for k, vals in measures.items()}


def predictions(measures: dict, hypotheses: list[dict]) -> dict:
    """``{name: {measure key: [value per seed]}}``: each member's simulated ``measures`` as it predicts
    them for the recording, a measure in kN times the force factor the member's push was fitted with
    (``fitted["force_factor"]`` of its hypothesis in ``hypotheses``; 1 without one)."""
    factor = {h["name"]: (h.get("fitted") or {}).get("force_factor") for h in hypotheses}
    return {name: at_force_factor(m, factor.get(name)) for name, m in measures.items()}


def interval_end_predictions(confirmations: dict) -> dict:
    """``{name: [low end's prediction, high end's]}`` of the members whose confirmation carries the
    segments at both ends of its credible interval (``segments_at_interval_ends``, each end's
    measures at the force factor its own push was fitted with)."""
    out = {}
    for name, c in confirmations.items():
        ends = c.get("segments_at_interval_ends") or []
        if len(ends) == 2:
            out[name] = [at_force_factor(e["measures"], e.get("force_factor")) for e in ends]
    return out


def _stats(values) -> tuple[float, float]:
    v = np.asarray(values, float)
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def separations(by_member: dict) -> list[dict]:
    """Per measure present for every member of ``by_member`` (name -> :func:`member_measures`):
    each member's mean and sd, every pair's z and the smallest z; most separating first."""
    names = list(by_member)
    if len(names) < 2:
        return []
    keys = set.intersection(*(set(m) for m in by_member.values()))
    out = []
    for key in sorted(keys):
        stats = {n: _stats(by_member[n][key]) for n in names}
        pairs = []
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                (ma, sa), (mb, sb) = stats[a], stats[b]
                spread = math.sqrt(sa * sa + sb * sb)
                z = abs(ma - mb) / spread if spread > 0 else (math.inf if ma != mb else 0.0)
                pairs.append({"a": a, "b": b, "z": z})
        out.append({"measure": key, "members": {n: {"mean": s[0], "sd": s[1]} for n, s in stats.items()},
                    "pairs": pairs, "min_z": min(p["z"] for p in pairs)})
    return sorted(out, key=lambda s: -s["min_z"])


def _words(key: str) -> tuple[str, str]:
    _seg, kind, name = key.split(":")
    for n, unit, words in MEASURES.get(kind, ()):
        if n == name:
            return words, unit
    return name, ""


def proposal(seps: list[dict], labels: dict) -> dict | None:
    """The measure to add (the most separating of :func:`separations`) in words, or None."""
    if not seps:
        return None
    best = seps[0]
    words, unit = _words(best["measure"])
    said = ", ".join(f"{labels.get(n, n)} {s['mean']:.3g} ± {s['sd']:.2g}{(' ' + unit) if unit else ''}"
                     for n, s in best["members"].items())
    separates = best["min_z"] >= SEPARATES_Z
    text = (f"{words}: {said} (the closest pair {best['min_z']:.1f} sd apart): "
            + ("a hold, an unload and a reload after the push would separate them" if separates else
               "not beyond the seeds' scatter: this measurement would not decide"))
    return {"measure": best["measure"], "words": words, "min_z": best["min_z"], "separates": separates,
            "text": text, "values": said}


def virtual_segments(recorded, lab_rate_mm_per_min: float, sim_speed_m_s: float):
    """The recording's segments as the virtual test runs them (:class:`~taichi_cbr.lab.segments.
    Segment` each; module docstring): a hold of T lasts T v_lab / v_sim (at least 1 ms, at most the
    longest hold, to three significant digits); an unload to contact lost; a reload to where the
    unload started; a push to its recorded depth. Returns ``(segments, notes)``."""
    from taichi_cbr.lab.segments import MAX_HOLD_S, Segment

    ratio = (lab_rate_mm_per_min / 60.0) / (sim_speed_m_s * 1e3)
    out, notes = [], []
    for seg in recorded:
        if seg.kind == "hold":
            if seg.time_s is None or len(seg.time_s) < 2:
                t_lab = None
                t = PROBE_SEGMENTS[0][1]["time_s"]
                notes.append(f"segment {seg.label} (hold): no time column, held {t * 1e3:g} ms as the probe's")
            else:
                t_lab = float(seg.time_s[-1] - seg.time_s[0])
                # three significant digits: recordings of the same hold share the virtual test's runs
                t = float(f"{min(max(t_lab * ratio, 1e-3), MAX_HOLD_S):.3g}")
                notes.append(f"segment {seg.label} (hold): {t_lab:g} s at {lab_rate_mm_per_min:g} mm/min is "
                             f"{t * 1e3:.3g} ms at the virtual test's {sim_speed_m_s * 1e3:.3g} mm/s")
            out.append(Segment("hold", time_s=t))
        elif seg.kind == "unload":
            out.append(Segment("unload"))
        elif seg.kind == "reload":
            out.append(Segment("reload"))
        elif seg.kind == "push":
            out.append(Segment("push", depth_mm=float(np.max(seg.depth_mm))))
    return tuple(out), notes


def recorded_measures(recording) -> dict:
    """``{measure key: value}`` of a :class:`~taichi_cbr.lab.recording.Recording`'s segments."""
    from taichi_cbr.lab.segments import measures_of

    kinds = ["push"] + [s.kind for s in recording.segments]
    out = {}
    for m in measures_of(kinds, recording.segment_rows()):
        for name, _unit, _words in MEASURES.get(m["kind"], ()):
            v = m.get(name)
            if v is not None and math.isfinite(float(v)):
                out[_key(int(m["segment"]), m["kind"], name)] = float(v)
    return out


def _log_likelihood(recorded: dict, pred: dict) -> tuple[float, dict]:
    from scipy import stats

    total, used = 0.0, {}
    for key, x in recorded.items():
        if key not in pred:
            continue
        n = len(pred[key])
        mean, sd = _stats(pred[key])
        rel, absolute = READING_ERROR.get(key.split(":")[2], (0.05, 0.0))
        s = max(math.sqrt(sd * sd * (1.0 + 1.0 / n) + (rel * abs(x)) ** 2 + absolute ** 2), 1e-12)
        total += float(stats.t.logpdf(x, n - 1, mean, s) if n > 1 else stats.norm.logpdf(x, mean, s))
        used[key] = (x, mean, s)
    return total, used


def log_likelihoods(recorded: dict, by_member: dict, interval_ends: dict | None = None) -> dict:
    """``{member: {"log_likelihood", "measures": {key: (x, mean, scale)}}}`` of the recorded measures
    under each member's prediction (:func:`predictions`; module docstring); measures a member lacks
    are skipped. ``interval_ends``: name -> the predictions at the low and high ends of the member's
    credible interval (:func:`interval_end_predictions`); the member's likelihood is then the mixture
    of the three values with :data:`INTERVAL_WEIGHTS` (``at_fitted_value`` and ``at_interval_ends``
    keep the parts)."""
    from scipy.special import logsumexp

    out = {}
    for name, pred in by_member.items():
        total, used = _log_likelihood(recorded, pred)
        if not used:
            continue
        out[name] = {"log_likelihood": total, "measures": used}
        ends = [_log_likelihood(recorded, e) for e in (interval_ends or {}).get(name, ())]
        if len(ends) == 2 and all(set(u) == set(used) for _t, u in ends):
            lo, hi = ends[0][0], ends[1][0]
            out[name].update(log_likelihood=float(logsumexp([lo, total, hi], b=INTERVAL_WEIGHTS)),
                             at_fitted_value=total, at_interval_ends=[lo, hi])
    return out


def update_posterior(ranked: list[dict], lls: dict) -> list[dict]:
    """The hypotheses of ``ranked`` with each one's log evidence plus its ln L (:func:`log_likelihoods`;
    those without one get the largest ln L: module docstring), renormalised, most probable first."""
    from taichi_cbr.studies import explanations as expl

    if not lls:
        return ranked
    top = max(v["log_likelihood"] for v in lls.values())
    out = []
    for h in ranked:
        h = {k: v for k, v in h.items() if k != "probability"}
        ll = lls.get(h["name"], {}).get("log_likelihood", top)
        h["log_evidence"] = h["log_evidence"] + ll - top
        h["segment_log_likelihood"] = ll - top
        out.append(h)
    return expl.posterior(out)
