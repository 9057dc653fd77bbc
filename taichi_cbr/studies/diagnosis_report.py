"""diagnosis.json, diagnosis.png and the terminal summary of a diagnosis (:mod:`taichi_cbr.studies.diagnosis`).

The diagnosis writes its own result file (:func:`write_diagnosis_json`); the report page
(:mod:`taichi_cbr.studies.report`) reads it.
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.io.provenance import provenance
from taichi_cbr.studies import signatures as sig
from taichi_cbr.studies.study_record import write_record
from taichi_cbr.studies.lab_curve import LabCurve
from taichi_cbr.studies.run_store import params_record as _params_dict
from taichi_cbr.studies.run_store import spec_record as _spec_dict

__all__ = ["DIAGNOSIS_NAME", "DIAGNOSIS_FORMAT", "write_diagnosis_json", "fmt_fitted", "diagnosis_record", "plot_diagnosis", "summary_lines"]

DIAGNOSIS_NAME = "diagnosis.json"
DIAGNOSIS_FORMAT = "taichi_cbr.diagnosis-result/1"


def _band_label(env: sig.SeedEnvelope) -> str:
    nulls = env.n_specimens - env.n_seeds
    return (f"baseline, 95 % band of one fresh specimen ({env.n_seeds} seeds"
            f"{f' + {nulls} null seeds' if nulls else ''})")


def write_diagnosis_json(out_dir, data: dict) -> Path:
    """Write ``out_dir/diagnosis.json``, the diagnosis' study record (:func:`taichi_cbr.studies.study_record.write_record`:
    what ``data`` holds; a field of the wrong type raises its RecordError), and return its path."""
    return write_record(out_dir, DIAGNOSIS_NAME, data, "taichi_cbr.diagnosis/1")


def fmt_fitted(c, fitted: dict) -> str:
    """The fitted values in words (``c``, the candidate, is unused)."""
    parts = []
    for k, v in fitted.items():
        if k == "force_factor":
            continue
        parts.append(f"{k} = {v:.3g}")
    if "force_factor" in fitted and fitted["force_factor"] != 1.0:
        parts.append(f"force x {fitted['force_factor']:.2f}")
    return ", ".join(parts)


def diagnosis_record(lab, spec, protocol, base, cfg, seeds, env, noise, noise_info, chi_base, p_base, rmse_base, located,
            bands, rows, ranked, scale_row, verdict, message, best, rmse_after, counts, wall, store) -> dict:
    import taichi

    n = int(lab.counted.sum())
    table_rows = []
    for r in ranked:
        table_rows.append([r["name"], r["effect"], fmt_fitted(None, r["fitted"]), r["k"], round(r["chi2"], 2),
                           round(r["bic"], 2), round(r["delta_bic_vs_baseline"], 2),
                           None if r["delta_bic_vs_force_factor"] is None else round(r["delta_bic_vs_force_factor"], 2),
                           f"{r['seeds_improved']}/{len(seeds)}", round(r["rmse_percent"], 2), r["accepted"],
                           r["cost"]["simulations_run"] + r["cost"]["simulations_from_disk"]])
    for r in rows:
        if r["status"] != "fitted":
            table_rows.append([r["name"], r["effect"], r["status"], r["k"], None, None, None, None, None, None, False,
                               0])
    return {
        "title": f"Diagnosis: {spec.name} against {Path(lab.paths[0]).name}",
        "format_detail": DIAGNOSIS_FORMAT,
        "subject": {"recordings": list(lab.paths), "specimen": spec.name, "preset": protocol.name},
        "summary": {"verdict": verdict, "message": message, "rmse_before_percent": rmse_base,
                    "rmse_after_percent": rmse_after, "baseline_chi2": chi_base, "counted_depths": n,
                    "baseline_chi2_tail_probability": p_base, "seed_level_scatter_percent": env.level_sd * 100.0,
                    "recording_noise_percent": noise_info["fraction"] * 100.0,
                    "simulations_run": counts["simulations_run"], "simulations_from_disk": counts["simulations_from_disk"],
                    "specimens_formed": counts["specimens_formed"], "wall_s": wall},
        "findings": [message] + [f"{r['side']} the envelope from {r['from_mm']:g} to {r['to_mm']:g} mm "
                                 f"({r['mean_relative_percent']:+.0f} %, max |z| {r['max_z']:.1f})" for r in located],
        "warnings": ([] if len(seeds) >= 3 else [f"{len(seeds)} seeds: the scatter of the simulation is poorly known"]),
        "tables": [{"caption": "candidates ranked by BIC (lower is better); accepted = passes the threshold criterion "
                               "(held-out dBIC and RMSE cut, paired seeds)",
                    "columns": ["name", "effect", "fitted", "k", "chi2", "BIC", "dBIC vs baseline",
                                "dBIC vs force factor", "seeds better", "RMSE %", "accepted", "simulations"],
                    "rows": table_rows},
                   {"caption": "signature features: recording against the seeds' band (2 sd)",
                    "columns": ["feature", "unit", "recording", "seed mean", "band low", "band high", "z", "leaves"],
                    "rows": [[k, sig.FEATURES[k][0], b["value"], b["seed_mean"],
                              None if b["band"] is None else b["band"][0], None if b["band"] is None else b["band"][1],
                              b["z"], b["departs"]] for k, b in bands.items()]}],
        "parameters": {"seeds": seeds, "config": {k: (list(v) if isinstance(v, tuple) else v)
                                                  for k, v in asdict(cfg).items()},
                       "base_params": _params_dict(base.params), "protocol": asdict(protocol),
                       "penetration": asdict(base.penetration),
                       "crushing": None if base.crushing is None else asdict(base.crushing),
                       "specimen": _spec_dict(spec), "store_dir": None if store is None else str(store)},
        "verdict": verdict, "message": message, "rmse_before_percent": rmse_base, "rmse_after_percent": rmse_after,
        "best": None if best is None else {k: v for k, v in best.items() if k != "model_kN"},
        "seeds": seeds,
        "versions": {"taichi_cbr": __version__, "taichi": ".".join(map(str, taichi.__version__)),
                     "numpy": np.__version__, "python": sys.version.split()[0]},
        "made_with": provenance(),
        "recording": {"paths": list(lab.paths), "depth_mm": lab.depth_mm.tolist(), "force_kN": lab.force_kN.tolist(),
                      "noise": noise_info, "counted_depths_mm": lab.counted_depths_mm.tolist()},
        "baseline": {"mean_kN": env.mean_kN.tolist(), "per_seed_kN": env.per_seed_kN.tolist(),
                     "level_sd": env.level_sd, "jitter_sd_kN": env.jitter_sd_kN.tolist(), "chi2": chi_base,
                     "chi2_tail_probability": p_base, "noise_kN": np.asarray(noise).tolist()},
        "located": located, "features": bands,
        "criterion": {"definition": "chi2 = r^T C^-1 r, C = (1 + 1/S) ((1 - w) (tau^2 m m^T + rho^2 diag(sigma_j^2)) "
                                    "+ w S_seeds) + diag(noise^2), w = 0.5; BIC = chi2 + k ln n; explains: dBIC vs baseline >= accept_delta_bic "
                                    "and >= the dBIC the candidate reaches on every held-out seed (S >= 3) or null seed, RMSE "
                                    "cut above the cut it reaches there (as held_out_rule reads them), vs the "
                                    "force factor alone >= nested_delta_bic (candidates that fit one), better on more "
                                    "than half of the seeds in chi2 and RMSE (paired, each seed with its own force factor), RMSE below "
                                    "the baseline's", "n": n,
                      "accept_delta_bic": cfg.accept_delta_bic, "nested_delta_bic": cfg.nested_delta_bic,
                      "held_out_rule": cfg.held_out_rule, "null_seeds": list(cfg.null_seeds)},
        "force_factor_reference": scale_row,
        "candidates": rows, "counts": dict(counts), "wall_s": wall,
    }


def plot_diagnosis(path: Path, lab: LabCurve, env: sig.SeedEnvelope, best, model_after, verdict, name) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_cbr.io.files import write_atomically

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.0, 6.4), dpi=110, sharex=True,
                                  gridspec_kw={"height_ratios": [2.2, 1]})
    d = env.depth_mm
    lo, hi = np.maximum(env.mean_kN - env.band_half_kN, 0.0), env.mean_kN + env.band_half_kN  # forces >= 0
    ax.fill_between(d, lo, hi, color="#9ecae1", alpha=0.5, lw=0, label=_band_label(env))
    for f in env.per_seed_kN:
        ax.plot(d, f, color="#3182bd", lw=0.6, alpha=0.6)
    ax.plot(d, env.mean_kN, color="#08519c", lw=1.8, label="baseline mean")
    if best is not None:
        ax.plot(d, best["model_kN"], color="#c0392b", lw=2.0, label=f"{best['effect']}: {fmt_fitted(None, best['fitted'])}")
    ax.plot(lab.depth_mm, lab.force_kN, "o", ms=3.5, color="black", label="recording", zorder=5)
    ax.set_ylabel("penetration force (kN)")
    ax.set_title(f"{name} · {verdict}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    y = lab.counted_force_kN
    scale = max(float(np.mean(np.abs(y))), 1e-12)
    ax2.axhline(0, color="gray", lw=0.8)
    ax2.fill_between(d, -env.band_half_kN / scale * 100, env.band_half_kN / scale * 100, color="#9ecae1", alpha=0.5, lw=0)
    ax2.plot(d, (y - env.mean_kN) / scale * 100, "o-", color="#08519c", ms=3, lw=1, label="recording - baseline")
    if best is not None:
        ax2.plot(d, (y - np.asarray(model_after)) / scale * 100, "s-", color="#c0392b", ms=3, lw=1,
                 label="recording - best candidate")
    ax2.set_xlabel("penetration depth (mm)")
    ax2.set_ylabel("residual (% of mean force)")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    ax2.set_xlim(0, max(8.0, float(d[-1])))
    fig.tight_layout()
    write_atomically(path, fig.savefig)
    plt.close(fig)


def plot_confirmations(path: Path, lab: LabCurve, env: sig.SeedEnvelope, confirmations: dict, labels: dict,
                       name: str) -> None:
    """The recording, the baseline envelope and every confirmed envelope (the 95 % band of one fresh
    specimen from the seeds run at the fitted value, times the force factor), with each one's RMSE
    before and after."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_cbr.io.files import write_atomically

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.0, 4.6), dpi=110)
    d = env.depth_mm
    lo, hi = np.maximum(env.mean_kN - env.band_half_kN, 0.0), env.mean_kN + env.band_half_kN
    ax.fill_between(d, lo, hi, color="#9ecae1", alpha=0.5, lw=0, label=_band_label(env))
    ax.plot(d, env.mean_kN, color="#08519c", lw=1.6, label="baseline mean")
    colours = ("#c0392b", "#27ae60", "#8e44ad", "#d35400", "#16a085")
    k = 0
    for cname, c in confirmations.items():
        if not c.get("simulated") or "failed" in c:
            continue
        col = colours[k % len(colours)]
        k += 1
        m, half = np.asarray(c["model_kN"]), np.asarray(c["band_half_kN"])
        ax.fill_between(d, np.maximum(m - half, 0.0), m + half, color=col, alpha=0.15, lw=0)
        ax.plot(d, m, color=col, lw=1.8, label=f"{labels.get(cname, cname)} at its fitted value: RMSE "
                                               f"{c['rmse_baseline_percent']:.1f} -> {c['rmse_percent']:.1f} %"
                                               f"{'' if c['improved'] else ' (no better)'}")
    ax.plot(lab.depth_mm, lab.force_kN, "o", ms=3.5, color="black", label="recording", zorder=5)
    ax.set_xlabel("penetration depth (mm)")
    ax.set_ylabel("penetration force (kN)")
    ax.set_title(f"{name} · the explanations, simulated at their fitted values", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_xlim(0, max(8.0, float(d[-1])))
    fig.tight_layout()
    write_atomically(path, fig.savefig)
    plt.close(fig)


def summary_lines(result) -> list[str]:
    """The terminal summary of a diagnosis."""
    d = result.data
    lines = [f"{result.verdict}: {result.message}"]
    if d.get("explanations"):
        lines.append("  explanations (posterior, smallest set holding 90 %): " + d["summary"]["explanations"])
    band = d.get("band_check")
    if band and band["outside_depths"]:
        lines.append(f"  outside the band of one fresh specimen at {band['outside_depths']}/{band['counted_depths']} counted depths"
                     + (": the baseline alone is ruled out" if band["baseline_excluded"] else ""))
    lines.append(f"  RMSE {d['rmse_before_percent']:.1f} % -> {d['rmse_after_percent']:.1f} % of the recording's mean force")
    porosity = d["baseline"].get("porosity_per_seed") or []
    if porosity and all(p is not None for p in porosity):
        match = d["baseline"].get("recorded_porosity")
        lines.append(f"  the seeds' specimens: porosity {', '.join(f'{p:.3f}' for p in porosity)}"
                     + ("" if not match else f" (formed at target {match['target']:.4f} for the recorded "
                                             f"{match['recorded']:.3f})"))
    for r in d["located"]:
        lines.append(f"  located: {r['side']} the envelope {r['from_mm']:g}-{r['to_mm']:g} mm "
                     f"({r['mean_relative_percent']:+.0f} %)")
    lines.append("  hypotheses (ln E: log evidence, higher is better; P: posterior; BIC and dBIC: the threshold "
                 "criterion's):")
    rows = {r["name"]: r for r in d["candidates"] if r["status"] == "fitted"}
    for h in d.get("posterior") or []:
        r = rows.get(h["name"])
        extra = "" if r is None else (f"  BIC {r['bic']:7.1f}  dBIC {r['delta_bic_vs_baseline']:+7.1f}  "
                                      f"{r['seeds_improved']}/{len(d['seeds'])} seeds"
                                      f"{'  <- passes the threshold criterion' if r['accepted'] else ''}")
        what = (f"{h['fitted']['terms']} smooth term{'s' if h['fitted']['terms'] != 1 else ''}"
                if h["name"] == "discrepancy" else fmt_fitted(None, h.get("fitted") or {}))
        lines.append(f"    {h['name']:<17} ln E {h['log_evidence']:8.1f}  P {h['probability']:.2f}  {what}{extra}"
                     + ("  (ruled out by the band)" if h.get("excluded") else ""))
    if d.get("threshold_verdict"):
        lines.append(f"  threshold criterion (held-out dBIC and RMSE cut): {d['threshold_verdict']}"
                     + (f" ({d['threshold_best']})" if d.get("threshold_best") else ""))
    for r in d["candidates"]:
        if r["status"] != "fitted":
            lines.append(f"    {r['name']:<17} {r['status']}: {r.get('reason', '')}")
    c = d["counts"]
    lines.append(f"  {c['simulations_run']} simulations run, {c['simulations_from_disk']} read from disk, "
                 f"{c['specimens_formed']} specimens formed; {d['wall_s']:.1f} s")
    return lines
