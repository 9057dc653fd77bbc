"""Concealed-effect suite for ``taichi-cbr diagnose``: plant one effect per recording, diagnose each.

    python benchmarks/diagnosis_suite.py --preset tiny --n 6 --out runs/diagnosis-suite [--seeds 1 2 3] [--speed 50]

Each recording is made with the tool itself on a specimen seed the diagnosis does not use
(``--recording-seed`` + i): one effect at a magnitude drawn from a lab-plausible range (or none),
then read like a lab (every 0.5 mm, studies/lab_curve.py lab_like_recording), with a small
seating offset of every lab test (shift 0-0.15 mm: a well seated piston; a seating that large is
not an effect here) and 2 % multiplicative noise. The answer key is written apart
(``answer_key.json``; the recordings under ``recordings/`` carry no hint). Every recording is then
diagnosed with the same seeds and one shared cache (a simulation is run once for all
recordings). Prints the confusion matrix (planted effect x diagnosis: a candidate's name,
``none`` for "within the simulation's scatter", ``unexplained``), the RMSE before and after, and
the cost; writes ``suite.json``. Each planted curve has a twin, the same specimen seed without the
effect: the chi^2 of their difference under the diagnosis' covariance says whether the planted
change lies beyond the simulation's scatter (P < 0.01), and the targets (right effect named, RMSE
cut, effect-free recordings within the scatter, no effect named that is not there) are counted
on those, as the issue states them. Effects, in the order they are drawn for i = 0, 1, ...: see
EFFECTS. With --twins every twin is also read like a lab (its own offset and noise) and diagnosed
as an effect-free recording: more effect-free recordings at no simulation cost. With
--with-porosity each diagnosis is given its recorded specimen's formed porosity, as a lab
measures it (a planted density is then no longer concealed and counts as effect-free). With
--replicates R each recording is R replicate specimens, as a lab tests parallel specimens: the same
effect at the same magnitude planted on R specimen seeds (``--recording-seed`` + i + k n for
k = 0 .. R-1; k = 0 is the recording of R = 1), each read with its own offset and noise, and the
diagnosis is given all R files. A rerun into the same --out reuses every simulation.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# effect -> (parameter, low, high, log): the planted magnitude is drawn uniformly (in log for log)
EFFECTS = {
    "none": None,
    "rolling": ("rolling_friction", 0.05, 0.4, True),
    "seating": ("shift_mm", 0.5, 1.5, False),
    "crushing": ("sigma0_Pa", 1e6, 5e6, True),
    "frame_compliance": ("stretch_at_max_force_mm", 0.5, 1.5, False),
    "wall_friction": ("wall_friction", 0.1, 0.3, False),
    "hertz": ("shear_modulus_Pa", 2e9, 2e10, True),
    "density": ("porosity_offset", -0.03, -0.015, False),
    "speed": ("speed_m_s", 0.1, 0.2, True),
}
NUISANCE_SHIFT_MM = (0.0, 0.15)
NOISE_FRACTION = 0.02


def _draw(rng, spec):
    _, lo, hi, log = spec
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi))


def _plant_all(planned, base, cache, executor, progress):
    """The planted records (depth mm, force kN) of all recordings, before lab-side reading, each
    with its twin (the same specimen seed without the effect), run as one batch through the
    executor (specimens formed once, in parallel, then the penetrations). ``planned``: [(effect,
    value, seeds)], one seed per replicate specimen. Returns per recording a list over its seeds
    of ``((d, f), twin, porosity)`` (porosity: the formed porosity of the twin's and of the planted
    specimen), or the Exception that stopped one of them."""
    from taichi_cbr.lab.transforms import FrameCompliance, Seating
    from taichi_cbr.studies.candidates import RunSetup, get_candidates
    from taichi_cbr.studies.diagnosis_runs import Runs

    plain = RunSetup(base.spec, base.protocol, base.params, base.penetration, base.crushing, True)
    jobs = []
    for i, (effect, value, seeds) in enumerate(planned):
        for seed in seeds:
            jobs.append((f"twin-{i}", plain, seed))
            if effect not in ("none", "seating", "frame_compliance"):
                jobs.append((f"planted-{i}", get_candidates([effect])[0].setup(value, base), seed))
    res = Runs(base, executor, cache, progress).run(jobs)
    out = []
    for i, (effect, value, seeds) in enumerate(planned):
        replicates = []
        for seed in seeds:
            twin = res[(f"twin-{i}", seed)]
            planted = res.get((f"planted-{i}", seed), twin)
            bad = next((r for r in (twin, planted) if isinstance(r, Exception)), None)
            if bad is not None:
                replicates = bad
                break
            porosity = {"specimen_porosity": (twin.get("forming") or {}).get("porosity"),
                        "planted_specimen_porosity": (planted.get("forming") or {}).get("porosity")}
            twin = (np.asarray(twin["depth_mm"], float), np.asarray(twin["force_kN"], float))
            d, f = np.asarray(planted["depth_mm"], float), np.asarray(planted["force_kN"], float)
            if effect == "seating":
                d, f = Seating(value, 0.5).apply(d, f)
            elif effect == "frame_compliance":
                d, f = FrameCompliance(value / max(float(np.max(f)), 1e-9)).apply(d, f)
            replicates.append(((d, f), twin, porosity))
        out.append(replicates)
    return out


def _read_like_a_lab(curve, shift_mm: float, rng):
    """A simulated curve read as a lab reads it: seated ``shift_mm`` late, sampled every 0.5 mm
    (studies/lab_curve.py lab_like_recording), with NOISE_FRACTION multiplicative noise drawn
    from ``rng``. Returns ``(depth_mm, force_kN)``."""
    from taichi_cbr.lab.transforms import Seating
    from taichi_cbr.studies.lab_curve import lab_like_recording

    d, f = Seating(shift_mm, 0.0).apply(np.maximum(curve[0], 0.0), curve[1])
    d, f = np.concatenate([[0.0], d]), np.concatenate([[0.0], f])
    depth, force = lab_like_recording(d, f)
    force = np.maximum(force * (1 + rng.normal(0, NOISE_FRACTION, force.size)), 0.0)
    force[0] = 0.0
    return depth, force


def _write_replicates(out, stem, curves, first_rng, other_rng):
    """Read every replicate curve like a lab (the first with ``first_rng``, the others with
    ``other_rng``, so the first is the recording of R = 1) and write ``stem.csv``, ``stem-r2.csv``,
    ...; returns ``(paths, seating shifts)``."""
    from taichi_cbr.lab.recording import write_curve_csv

    paths, shifts = [], []
    for k, curve in enumerate(curves):
        rng = first_rng if k == 0 else other_rng
        shift = float(rng.uniform(*NUISANCE_SHIFT_MM))
        depth, force = _read_like_a_lab(curve, shift, rng)
        paths.append(os.path.join(out, "recordings", f"{stem}.csv" if k == 0 else f"{stem}-r{k + 1}.csv"))
        write_curve_csv(paths[-1], depth, force)
        shifts.append(shift)
    return paths, shifts


def _porosity_note(row) -> str:
    """The recorded specimen's formed porosity against the mean of the diagnosis seeds' specimens:
    forming scatter alone makes a recorded specimen denser or looser than the seeds."""
    p, seeds = row.get("planted_specimen_porosity"), row.get("seeds_porosity") or []
    if p is None or not seeds or any(x is None for x in seeds):
        return ""
    return f"; specimen porosity {p:.3f} ({p - float(np.mean(seeds)):+.3f} against the seeds' {np.mean(seeds):.3f})"


def planted_change(result, planted, twin, window_mm: float) -> dict:
    """How far the planted effect moves the curve, in the diagnosis' own units: chi^2 of the change
    (planted curve minus its twin, at the diagnosis' counted depths; with replicate specimens, the
    mean of the planted curves minus the mean of the twins) under the diagnosis' covariance of the
    seed scatter and the recording noise (for replicates, their spread), and its tail
    probability with n degrees of freedom. ``planted``, ``twin``: lists of (depth, force), one per
    replicate specimen. ``beyond_scatter``: P < 0.01, the level at which the diagnosis itself calls
    a misfit more than the scatter. The issue's targets count the recordings beyond the scatter."""
    from taichi_cbr.studies import signatures as sig
    from taichi_cbr.studies.lab_curve import sample_curve

    at = np.asarray(result.data["recording"]["counted_depths_mm"], float)
    env = sig.seed_envelope(at, np.asarray(result.data["baseline"]["per_seed_kN"], float))
    noise = np.asarray(result.data["baseline"]["noise_kN"], float)
    f_twin = np.mean([sample_curve(np.asarray(d), np.asarray(f), at, window_mm) for d, f in twin], axis=0)
    f_planted = np.mean([sample_curve(np.asarray(d), np.asarray(f), at, window_mm) for d, f in planted], axis=0)
    cov = sig.covariance(env, noise, level_ratio=sig.level_ratio(env, f_twin))
    chi2 = sig.chi2(f_planted - f_twin, cov)
    p = sig.chi2_tail(chi2, at.size)
    return {"chi2": chi2, "n": int(at.size), "tail_probability": p, "beyond_scatter": bool(p < 0.01),
            "rms_change_percent": float(100 * np.sqrt(np.mean((f_planted - f_twin) ** 2)) / max(np.mean(f_twin), 1e-12))}


def main(argv=None) -> int:
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS, named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity, get_protocol
    from taichi_cbr.studies.diagnosis import HELD_OUT_RULES
    from taichi_cbr.studies.candidates import BaseSetup
    from taichi_cbr.studies.diagnosis import DiagnosisConfig, diagnose
    from taichi_cbr.studies.executor import get_executor

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="tiny", choices=("paper", "fast", "tiny"))
    ap.add_argument("--specimen", default="single-4.75", choices=NAMED_SPECIMENS,
                    help="specimen (single-4.75: the smoothest curves of the tiny preset)")
    ap.add_argument("--speed", type=float, default=50.0, metavar="MM_PER_S",
                    help="indenter speed of every run (0: the preset's quasi-static default, about 15x the steps)")
    ap.add_argument("--n", type=int, default=9, help="number of recordings (effects drawn in the order of EFFECTS)")
    ap.add_argument("--effects", nargs="+", choices=tuple(EFFECTS), help="effects to plant (default all)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="the diagnosis' seeds")
    ap.add_argument("--recording-seed", type=int, default=101, help="specimen seed of the first recording")
    ap.add_argument("--draw-seed", type=int, default=2026, help="seed of the magnitudes, offsets and noise")
    ap.add_argument("--out", default="runs/diagnosis-suite")
    ap.add_argument("--workers", type=int, default=1, help="local pool size (0: this process)")
    ap.add_argument("--threads", type=int, default=1, help="CPU threads per simulation")
    ap.add_argument("--held-out-rule", default="max", choices=HELD_OUT_RULES,
                    help="how the held-out seeds set the threshold (DiagnosisConfig.held_out_rule)")
    ap.add_argument("--null-seeds", type=int, nargs="*", default=[],
                    help="seeds of effect-free specimens that set the thresholds in place of the held-out seeds "
                         "(DiagnosisConfig.null_seeds)")
    ap.add_argument("--twins", action="store_true",
                    help="also diagnose each planted recording's effect-free twin (its specimen seed without the "
                         "effect, read with its own offset and noise) as an effect-free recording: more effect-free "
                         "recordings at no simulation cost")
    ap.add_argument("--replicates", type=int, default=1, metavar="R",
                    help="replicate specimens per recording (the same effect on R specimen seeds, each read with its "
                         "own offset and noise; the diagnosis gets the R files)")
    ap.add_argument("--with-porosity", action="store_true",
                    help="give each diagnosis the recorded specimen's formed porosity, as a lab measures it "
                         "(DiagnosisConfig.recorded_porosity): the baseline is formed to it, density is no candidate")
    args = ap.parse_args(argv)

    effects = list(args.effects or EFFECTS)
    if args.replicates < 1:
        ap.error(f"--replicates must be at least 1, got {args.replicates}")
    recording_seeds = set(range(args.recording_seed, args.recording_seed + args.n * args.replicates))
    if set(args.seeds) & recording_seeds:
        ap.error("the recordings' seeds must differ from the diagnosis' seeds")
    if set(args.null_seeds) & (set(args.seeds) | recording_seeds):
        ap.error("the null seeds must differ from the diagnosis' seeds and the recordings' seeds")
    variant = "" if args.held_out_rule == "max" else f"-{args.held_out_rule}"
    variant += "-null" if args.null_seeds else ""
    variant += "-twins" if args.twins else ""
    variant += "-porosity" if args.with_porosity else ""
    variant += f"-r{args.replicates}" if args.replicates > 1 else ""
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "recordings"), exist_ok=True)
    cache = os.path.join(out, "cache")
    spec = named_specimen(args.specimen, porosity=default_porosity(args.specimen, args.preset))
    pen = PenetrationConfig(speed_m_s=args.speed * 1e-3 if args.speed > 0 else None)
    base = BaseSetup(spec, get_protocol(args.preset), MicroParameters(), pen)
    rng = np.random.default_rng(args.draw_seed)
    executor = get_executor(None, args.workers, threads_per_task=args.threads)
    key, skipped, t0 = [], [], time.perf_counter()
    planted = {}  # recording -> (planted curve, twin curve), for the size of each planted change
    try:
        planned = []
        for i in range(args.n):  # every magnitude first, then every recording's offset and noise
            effect = effects[i % len(effects)]
            planned.append((effect, None if EFFECTS[effect] is None else _draw(rng, EFFECTS[effect]),
                            [args.recording_seed + i + k * args.n for k in range(args.replicates)]))
        print(f"suite: planting {len(planned)} recordings (each with its effect-free twin)", flush=True)
        curves = _plant_all(planned, base, cache, executor,
                            lambda m: print(m.replace("diagnose:", "suite: planting:"), flush=True))
        # replicate k > 0 reads from its own streams: the first replicate is the recording of R = 1
        rng_replicates = np.random.default_rng([args.draw_seed, 2])
        for i, ((effect, value, seeds), planted_curves) in enumerate(zip(planned, curves)):
            if isinstance(planted_curves, Exception):  # e.g. a denser specimen that cannot be formed: said so
                exc = planted_curves
                skipped.append({"effect": effect, "value": value, "specimen_seed": seeds[0], "specimen_seeds": seeds,
                                "error": f"{type(exc).__name__}: {exc}"})
                print(f"suite: rec-{i:02d}: planting {effect} failed ({type(exc).__name__}: {exc}); left out",
                      flush=True)
                continue
            paths, shifts = _write_replicates(out, f"rec-{i:02d}", [c[0] for c in planted_curves], rng,
                                              rng_replicates)
            planted[paths[0]] = ([c[0] for c in planted_curves], [c[1] for c in planted_curves])
            porosity = {name: float(np.mean([c[2][name] for c in planted_curves]))
                        if all(c[2][name] is not None for c in planted_curves) else None
                        for name in ("specimen_porosity", "planted_specimen_porosity")}
            key.append({"recording": paths[0], "replicates": paths, "effect": effect,
                        "parameter": None if EFFECTS[effect] is None else EFFECTS[effect][0], "value": value,
                        "specimen_seed": seeds[0], "specimen_seeds": seeds, "nuisance_seating_shift_mm": shifts[0],
                        "nuisance_seating_shifts_mm": shifts, "noise_fraction": NOISE_FRACTION, **porosity})
            print(f"suite: planted rec-{i:02d}: {effect}"
                  + ("" if value is None else f" {EFFECTS[effect][0]} = {value:.3g}")
                  + f" (seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})", flush=True)
        if args.twins:  # drawn from their own streams, after every recording: the recordings stay the same
            rng_twins = np.random.default_rng([args.draw_seed, 1])
            rng_twin_replicates = np.random.default_rng([args.draw_seed, 3])
            for k in [k for k in key if k["effect"] != "none"]:
                name = "twin-" + os.path.basename(k["recording"])[len("rec-"):-len(".csv")]
                twins = planted[k["recording"]][1]
                paths, shifts = _write_replicates(out, name, twins, rng_twins, rng_twin_replicates)
                planted[paths[0]] = (twins, twins)
                key.append({"recording": paths[0], "replicates": paths, "effect": "none", "parameter": None,
                            "value": None, "specimen_seed": k["specimen_seed"], "specimen_seeds": k["specimen_seeds"],
                            "nuisance_seating_shift_mm": shifts[0], "nuisance_seating_shifts_mm": shifts,
                            "noise_fraction": NOISE_FRACTION, "twin_of": k["recording"],
                            "specimen_porosity": k["specimen_porosity"],
                            "planted_specimen_porosity": k["specimen_porosity"]})
        t_plant = time.perf_counter() - t0
        with open(os.path.join(out, "answer_key.json"), "w") as fh:
            json.dump(key, fh, indent=2)
        rows = []
        for k in key:
            name = os.path.splitext(os.path.basename(k["recording"]))[0]
            t1 = time.perf_counter()
            res = diagnose(k["replicates"], spec, preset=args.preset, config=DiagnosisConfig(
                               seeds=tuple(args.seeds), held_out_rule=args.held_out_rule, null_seeds=tuple(args.null_seeds),
                               recorded_porosity=k["planted_specimen_porosity"] if args.with_porosity else None),
                           penetration=pen, executor=executor, out_dir=os.path.join(out, f"diagnoses{variant}", name),
                           store_dir=cache,
                           progress=lambda m: None)
            called = res.best["name"] if res.verdict == "explained" else (
                "none" if res.verdict == "within" else res.verdict)  # unexplained or ambiguous
            c = res.data["counts"]
            change = planted_change(res, *planted[k["recording"]], DiagnosisConfig().window_mm)
            # with the measured porosity given, a planted density is no longer concealed: nothing is to be named
            expected = "none" if args.with_porosity and k["effect"] == "density" else k["effect"]
            rows.append({**k, "expected": expected, "diagnosis": called, "planted_change": change, "verdict": res.verdict, "message": res.message,
                         "explanations": [{"name": h["name"], "probability": h["probability"]}
                                          for h in res.data["explanations"]],
                         "threshold_verdict": res.data["threshold_verdict"],
                         "fitted": None if res.best is None else res.best["fitted"],
                         "nearly_as_good": res.data.get("nearly_as_good", []),
                         "rmse_before_percent": res.data["rmse_before_percent"],
                         "rmse_after_percent": res.data["rmse_after_percent"],
                         "simulations_run": c["simulations_run"], "simulations_from_disk": c["simulations_from_disk"],
                         "specimens_formed": c["specimens_formed"], "wall_s": time.perf_counter() - t1,
                         "seeds_porosity": res.data["baseline"].get("porosity_per_seed")})
            print(f"suite: {name}: planted {k['effect']} -> {called}: {res.message}", flush=True)
    finally:
        executor.close()

    labels = [e for e in effects] + [x for x in ("unexplained", "ambiguous") if x not in effects]
    called_labels = sorted({r["diagnosis"] for r in rows} | set(labels), key=lambda x: labels.index(x)
                           if x in labels else len(labels))
    planted_labels = [e for e in labels if any(r["effect"] == e for r in rows)]
    matrix = {p: {c: sum(1 for r in rows if r["effect"] == p and r["diagnosis"] == c) for c in called_labels}
              for p in planted_labels}
    correct = sum(1 for r in rows if r["diagnosis"] == r["expected"])
    w = max(len(x) for x in called_labels + planted_labels) + 1
    print("\nconfusion matrix (rows: planted effect, columns: diagnosis; none = within the scatter)")
    print(" " * w + "".join(f"{c[:w - 1]:>{w}}" for c in called_labels))
    for p in planted_labels:
        print(f"{p:<{w}}" + "".join(f"{matrix[p][c]:>{w}}" for c in called_labels))
    # the targets: on the recordings whose planted change lies beyond the scatter
    beyond = [r for r in rows if r["expected"] != "none" and r["planted_change"]["beyond_scatter"]]
    free = [r for r in rows if r["expected"] == "none"]
    wrong = [r for r in rows if r["verdict"] == "explained" and r["diagnosis"] != r["expected"]]
    right = [r for r in beyond if r["diagnosis"] == r["expected"]]
    cuts = [r["rmse_before_percent"] / max(r["rmse_after_percent"], 1e-12) for r in beyond]
    targets = {
        "beyond_scatter": len(beyond), "named_right": len(right),
        "named_right_fraction": len(right) / len(beyond) if beyond else None,
        "rmse_cut_on_beyond": cuts,
        "rmse_cut_at_least_3x": sum(c >= 3.0 for c in cuts),
        "effect_free": len(free), "effect_free_within_scatter": sum(r["verdict"] == "within" for r in free),
        "named_wrongly": len(wrong),
        # a wrong name whose runner-up within 2 of its BIC is the planted effect: the recording hardly tells them apart
        "named_wrongly_planted_nearly_as_good": sum(r["expected"] in r["nearly_as_good"] for r in wrong),
        "twins": sum("twin_of" in r for r in rows),
        "twins_within_scatter": sum(r["verdict"] == "within" for r in rows if "twin_of" in r),
    }
    print(f"\nplanted change beyond the scatter (chi2 of planted minus twin under the diagnosis' covariance, "
          f"P < 0.01): {len(beyond)} of {sum(r['effect'] != 'none' for r in rows)} recordings with an effect")
    for r in rows:
        ch = r["planted_change"]
        print(f"  {os.path.basename(r['recording'])}: {r['effect']}: change {ch['rms_change_percent']:.1f} % rms, "
              f"chi2 {ch['chi2']:.1f} over {ch['n']} depths (P = {ch['tail_probability']:.2g})"
              f"{' beyond' if ch['beyond_scatter'] else ' within'} -> {r['diagnosis']}")
    print(f"targets: right effect named {len(right)}/{len(beyond)} of those beyond the scatter (target 80 %); "
          f"RMSE cut >= 3x on {targets['rmse_cut_at_least_3x']}/{len(beyond)} of them "
          f"({', '.join(f'{c:.1f}x' for c in cuts) or '-'}); effect-free within the scatter "
          f"{targets['effect_free_within_scatter']}/{len(free)} (target 90 %); effects named that are not there: "
          f"{len(wrong)} (target 0)"
          + (f", of which {targets['named_wrongly_planted_nearly_as_good']} with the planted effect nearly as good "
             f"(BIC within 2)" if targets["named_wrongly_planted_nearly_as_good"] else ""))
    if targets["twins"]:
        print(f"of the effect-free recordings, the planted recordings' twins: {targets['twins_within_scatter']}/"
              f"{targets['twins']} within the scatter")
    before = np.array([r["rmse_before_percent"] for r in rows])
    after = np.array([r["rmse_after_percent"] for r in rows])
    print(f"\ncorrect: {correct}/{len(rows)}" + (f" ({len(skipped)} recording(s) left out: planting failed)"
                                                 if skipped else ""))
    named = [r for r in rows if r["verdict"] == "explained"]
    print(f"RMSE (% of the recording's mean force): before {np.mean(before):.1f} (median {np.median(before):.1f}), "
          f"after {np.mean(after):.1f} (median {np.median(after):.1f}); "
          + (f"cut {', '.join('%.1fx' % (r['rmse_before_percent'] / r['rmse_after_percent']) for r in named)} where an "
             f"effect was named ({len(named)} of {len(rows)}), 1x elsewhere" if named else "no effect named: no cut"))
    sims = sum(r["simulations_run"] for r in rows)
    forms = sum(r["specimens_formed"] for r in rows)
    diag_wall = sum(r["wall_s"] for r in rows)
    print(f"cost: planting {t_plant:.0f} s ({len(rows)} recordings); diagnoses {diag_wall:.0f} s, {sims} simulations run "
          f"and {forms} specimens formed over all recordings (shared cache), per recording after the first "
          f"{np.mean([r['wall_s'] for r in rows[1:]]) if len(rows) > 1 else float('nan'):.1f} s")
    for r in rows:
        fitted = "" if not r["fitted"] else " " + ", ".join(f"{k}={v:.3g}" for k, v in r["fitted"].items())
        print(f"  {os.path.basename(r['recording'])}: {r['effect']}"
              + ("" if r["value"] is None else f" ({r['parameter']} = {r['value']:.3g})")
              + f" -> {r['diagnosis']}{fitted}; RMSE {r['rmse_before_percent']:.1f} -> {r['rmse_after_percent']:.1f} %"
              + _porosity_note(r))
    suite_name = f"suite{variant}.json"
    with open(os.path.join(out, suite_name), "w") as fh:
        json.dump({"preset": args.preset, "specimen": args.specimen, "seeds": args.seeds,
                   "null_seeds": args.null_seeds, "held_out_rule": args.held_out_rule, "rows": rows,
                   "confusion_matrix": matrix, "correct": correct, "targets": targets, "n": len(rows), "planting_failed": skipped,
                   "planting_wall_s": t_plant,
                   "diagnosis_wall_s": diag_wall}, fh, indent=2, default=float)
    print(f"\n{suite_name} and answer_key.json in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
