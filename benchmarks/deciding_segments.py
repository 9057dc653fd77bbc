"""Does the proposed segment decide between the explanations the force-depth curve confuses?

    python benchmarks/deciding_segments.py --purpose scoring --store runs/suite-fast-c11/cache \
        --out runs/deciding-segments --workers 2

For each case (a candidate's own effect at a magnitude inside its grid, ``CASES``' or given as
``--cases rolling=0.22``, on a fresh specimen seed; by default rolling resistance, Hertz contacts,
crushing and a denser specimen: the effects
whose explanations the curve confuses with indenter speed, crushing, Hertz and rolling) the
virtual test is run once with the diagnosis' probe segments after the push (a hold of 20 ms, an
unload, a reload: ``studies/deciding.py``, ``PROBE_SEGMENTS``), and read like a lab:

* the push as the concealed-effect suite reads it (``diagnosis_suite.read_like_a_lab``: every 0.5 mm,
  a seating offset of 0-0.15 mm, 2 % multiplicative noise);
* the segments' rows with the same depth offset, 0.5 % noise on every force and the times of a lab
  at 1 mm/min (the virtual test's times times v_sim / v_lab: the piston would travel as far; a
  hold's rows stretched to the hold's whole duration, which its binned rows span less of);
* in one CSV with a ``segment`` column, and the push alone in a second one.

Each recording with segments is diagnosed once (confirmation on: every member of the set runs at
its fitted value on the seeds with the recording's segments, which are the probe's). diagnosis.json
holds the set the push alone gives (``deciding_measurement.set_before``), the members' measures per
seed and the set after the recorded measures weighed in. The script reports per case: the set
before, how far apart the truth and each other member lie on the most separating measure
(z = |mean_a - mean_b| / sqrt(sd_a^2 + sd_b^2) over the seeds; beyond the scatter at z >= 2, as
``deciding.SEPARATES_Z``), the set after and whether the truth is in it. The draw (its seeds and
purpose) is recorded in benchmarks/diagnosis_draws.json like the suite's.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import diagnosis_suite as suite  # noqa: E402  (the ledger, the lab's reading)

#: case -> (candidate, value, the explanation the curve confuses it with)
CASES = {
    "rolling": ("rolling", 0.3, "speed"),
    "hertz": ("hertz", 6e9, "crushing"),
    "crushing": ("crushing", 2.5e6, "hertz"),
    "density": ("density", -0.02, "rolling"),
}
#: a lab's rate when it states none (deciding.LAB_RATE_MM_PER_MIN)
LAB_RATE_MM_PER_MIN = 1.0
#: relative noise of the segments' force readings
SEGMENT_NOISE = 0.005


def lab_recording(curve_csv: str, shift_mm: float, rng, sim_speed_m_s: float):
    """(push depth, push force, the rows of the whole recording as columns) of a virtual test's curve.csv read like a lab."""
    from taichi_cbr.lab.recording import read_recording

    rec = read_recording(curve_csv)
    with open(os.path.join(os.path.dirname(curve_csv), "result.json")) as fh:
        durations = [seg.get("duration_s") for seg in json.load(fh)["penetration"]["segments"]]
    d_push, f_push = suite.read_like_a_lab((np.asarray(rec.depth_mm), np.asarray(rec.force_kN)), shift_mm, rng)
    k = sim_speed_m_s * 1e3 / (LAB_RATE_MM_PER_MIN / 60.0)  # lab seconds per simulated second
    t_push = d_push / (LAB_RATE_MM_PER_MIN / 60.0)
    depth, force, t, seg = [d_push], [f_push], [t_push], [np.zeros(d_push.size, int)]
    t0 = float(rec.segments[0].time_s[0])
    for i, s in enumerate(rec.segments, start=1):
        depth.append(np.asarray(s.depth_mm) + shift_mm)
        force.append(np.maximum(np.asarray(s.force_kN) * (1 + rng.normal(0, SEGMENT_NOISE, len(s.force_kN))), 0.0))
        ts = np.asarray(s.time_s, float)
        if s.kind == "hold" and durations[i - 1] and ts[-1] > ts[0]:  # the binned rows span less than the hold
            ts = ts[0] + (ts - ts[0]) * durations[i - 1] / (ts[-1] - ts[0])
        t.append(t_push[-1] + (ts - t0) * k)
        seg.append(np.full(len(s.depth_mm), i, int))
    kinds = " ".join(f"{i}={kind}" for i, kind in enumerate(["push"] + [s.kind for s in rec.segments]))
    return d_push, f_push, {"depth": np.concatenate(depth), "force": np.concatenate(force),
                            "time_s": np.concatenate(t), "segment": np.concatenate(seg), "kinds": kinds}


def pair_table(measures: dict, names: list[str]) -> list[dict]:
    """Per pair of ``names`` with measures: the most separating measure and its z."""
    from taichi_cbr.studies import deciding

    have = [n for n in names if n in measures]
    out = []
    for i, a in enumerate(have):
        for b in have[i + 1:]:
            seps = deciding.separations({a: measures[a], b: measures[b]})
            if seps:
                best = seps[0]
                out.append({"a": a, "b": b, "measure": best["measure"], "z": best["min_z"],
                            "means": {n: best["members"][n]["mean"] for n in (a, b)},
                            "sds": {n: best["members"][n]["sd"] for n in (a, b)}})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--purpose", required=True, choices=("choosing", "scoring"))
    ap.add_argument("--cases", nargs="+", type=_case, default=list(CASES), metavar="CASE[=VALUE]",
                    help=f"cases ({', '.join(CASES)}), each at its default magnitude or at VALUE (rolling=0.22); "
                         "a case may come more than once at other values")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--null-seeds", type=int, nargs="*", default=[4, 5, 6, 7, 8, 9])
    ap.add_argument("--baseline-prior", type=float, default=None, metavar="P",
                    help="DiagnosisConfig.baseline_prior (default: the diagnosis' default)")
    ap.add_argument("--store", default=None, help="the run store the diagnoses share (default OUT/cache)")
    ap.add_argument("--out", default="runs/deciding-segments")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    args.cases = [_case(c) for c in args.cases]
    if len(set(args.cases)) != len(args.cases):
        ap.error("every case and value once")

    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.recording import write_curve_csv
    from taichi_cbr.lab.specimen import default_porosity, get_protocol
    from taichi_cbr.studies import deciding
    from taichi_cbr.studies.candidates import BaseSetup, baseline_speed, get_candidates
    from taichi_cbr.studies.diagnosis import DiagnosisConfig, diagnose
    from taichi_cbr.studies.executor import get_executor
    from taichi_cbr.studies.tasks import virtual_test_folder_task

    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    draws = suite.read_ledger()
    draw_file = os.path.join(out, "draw.json")
    earlier = None
    if os.path.isfile(draw_file):  # a rerun into the same folder: the same recordings, no new draw
        with open(draw_file) as fh:
            earlier = json.load(fh)
        if earlier["cases"] != [f"{c} with the probe's segments" for c in args.cases]:
            ap.error(f"{args.out} holds draw {earlier['draw_id']} of other cases: give another --out")
    draw_seed, first = suite.fresh_seeds(draws) if earlier is None else (earlier["draw_seed"],
                                                                         earlier["recording_seeds"][0])
    seeds = list(range(first, first + len(args.cases)))
    entry = {"draw_id": f"draw-{len(draws) + 1:04d}", "purpose": args.purpose, "draw_seed": draw_seed,
             "recording_seeds": seeds, "preset": "fast", "specimen": "single-9.5",
             "cases": [f"{c} with the probe's segments" for c in args.cases], "replicates": 1,
             "diagnosis_seeds": args.seeds,
             "settings": {"speed_mm_s": 0.0, "candidates": None, "confirm": True, "null_seeds": args.null_seeds,
                          "baseline_prior": args.baseline_prior, "segments": [list(s) for s in deciding.PROBE_SEGMENTS],
                          "values": {c: _split(c)[1] for c in args.cases}},
             "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%MZ"), "commit": suite._commit(),
             "out": args.out, "status": "started", "note": args.note or "benchmarks/deciding_segments.py"}
    if earlier is not None:
        entry["rerun_of"] = earlier["draw_id"]
        print(f"deciding: WARNING: a rerun of {earlier['draw_id']} ({earlier['purpose']}, {earlier['date']}, "
              f"commit {earlier['commit']}) on its recordings: no new draw", flush=True)
    else:
        refusal, _same = suite.check_draw(entry, draws)
        if refusal:
            print(f"deciding_segments: {refusal}", file=sys.stderr)
            return 2
        with open(draw_file, "w") as fh:
            json.dump(entry, fh, indent=1)
    draws.append(entry)
    suite.write_ledger(draws)
    print(f"deciding: {entry['draw_id']} ({args.purpose}): draw seed {draw_seed}, recording seeds "
          f"{suite._ranges(seeds)}", flush=True)

    store = os.path.abspath(args.store) if args.store else os.path.join(out, "cache")
    spec = named_specimen("single-9.5", porosity=default_porosity("single-9.5", "fast"))
    plain_pen = PenetrationConfig()
    base = BaseSetup(spec, get_protocol("fast"), MicroParameters(), plain_pen)
    probe_pen = PenetrationConfig(segments=deciding.probe_segments())
    probe_base = BaseSetup(spec, base.protocol, base.params, probe_pen)
    v_sim = baseline_speed(base)
    executor = get_executor(None, args.workers)
    t0 = time.perf_counter()
    try:
        futures = {}
        for case, seed in zip(args.cases, seeds):
            name, value = _split(case)
            cand, _default, _partner = CASES[name]
            setup = get_candidates([cand])[0].setup(value, probe_base)
            kw = {"preset": setup.protocol, "params": setup.params, "penetration": setup.penetration,
                  "crushing": setup.crushing, "snapshots": False}
            folder = os.path.join(out, "planted", case)
            if not os.path.isfile(os.path.join(folder, "result.json")):
                futures[case] = executor.submit(virtual_test_folder_task, setup.spec, seed, folder, kw)
        for case, fut in futures.items():
            fut.result()
            print(f"deciding: planted {case} ({time.perf_counter() - t0:.0f} s)", flush=True)
        t_plant = time.perf_counter() - t0
        rng = np.random.default_rng(draw_seed)
        rows = []
        for case, seed in zip(args.cases, seeds):
            name, value = _split(case)
            cand, _default, partner = CASES[name]
            shift = float(rng.uniform(*suite.NUISANCE_SHIFT_MM))
            _d, _f, rec = lab_recording(os.path.join(out, "planted", case, "curve.csv"), shift, rng, v_sim)
            path = os.path.join(out, "recordings", f"{case}.csv")
            os.makedirs(os.path.dirname(path), exist_ok=True)
            write_curve_csv(path, rec["depth"], rec["force"], {"segments": rec["kinds"]},
                            columns={"time_s": rec["time_s"], "segment": rec["segment"]})
            t1 = time.perf_counter()
            cfg = DiagnosisConfig(seeds=tuple(args.seeds), null_seeds=tuple(args.null_seeds), confirm=True, probe=True,
                                  **({} if args.baseline_prior is None else {"baseline_prior": args.baseline_prior}))
            res = diagnose([path], spec, preset="fast", penetration=plain_pen, executor=executor, config=cfg,
                           out_dir=os.path.join(out, "diagnoses", case), store_dir=store, progress=lambda m: None)
            dec = res.data["deciding_measurement"]
            before = list(dec.get("set_before") or [h["name"] for h in res.data["explanations"]])
            after = [h["name"] for h in res.data["explanations"]]
            measures = dec.get("predictions") or dec.get("measures") or {}  # kN measures at each fitted force factor
            pairs = pair_table(measures, before)
            truth_pairs = [p for p in pairs if cand in (p["a"], p["b"])]
            row = {"case": case, "truth": cand, "value": value, "partner": partner, "seed": seed, "seating_shift_mm": shift,
                   "set_before": before, "partner_in_set_before": partner in before, "truth_in_set_before": cand in before,
                   "pairs": pairs, "truth_separated_from_every_other": bool(truth_pairs) and all(
                       p["z"] >= deciding.SEPARATES_Z for p in truth_pairs),
                   "set_after": after, "truth_in_set_after": cand in after, "verdict": res.verdict,
                   "message": res.message, "seconds": time.perf_counter() - t1}
            rows.append(row)
            print(f"deciding: {case} ({row['seconds']:.0f} s): set {' | '.join(before)} -> {' | '.join(after)}; "
                  + "; ".join(f"{p['a']}/{p['b']} z {p['z']:.1f} on {p['measure']}" for p in truth_pairs), flush=True)
    finally:
        executor.close()
    summary = {"draw_id": entry["draw_id"], "purpose": args.purpose, "planting_s": t_plant,
               "total_s": time.perf_counter() - t0, "rows": rows,
               "pairs_with_partner_in_set": sum(r["partner_in_set_before"] for r in rows),
               "partner_separated": sum(any(cand_pair(p, r) and p["z"] >= deciding.SEPARATES_Z for p in r["pairs"])
                                        for r in rows if r["partner_in_set_before"]),
               "truth_alone_after": sum(r["set_after"] == [r["truth"]] for r in rows),
               "truth_in_set_after": sum(r["truth_in_set_after"] for r in rows),
               "mean_set_before": float(np.mean([len(r["set_before"]) for r in rows])) if rows else None,
               "mean_set_after": float(np.mean([len(r["set_after"]) for r in rows])) if rows else None}
    with open(os.path.join(out, "deciding_segments.json"), "w") as fh:
        json.dump(summary, fh, indent=2, default=float)
    draws = suite.read_ledger()
    for d in draws:
        if d["draw_id"] == entry["draw_id"]:
            d["status"] = "finished"
    suite.write_ledger(draws)
    print(f"deciding: the curve's partner in the set before the segments on {summary['pairs_with_partner_in_set']} of "
          f"{len(rows)}; separated beyond the scatter (z >= {deciding.SEPARATES_Z:g}) on {summary['partner_separated']} of those; "
          f"set size {summary['mean_set_before']:.2f} -> {summary['mean_set_after']:.2f}; the truth alone after on "
          f"{summary['truth_alone_after']}, in the set after on {summary['truth_in_set_after']} of {len(rows)}; "
          f"planting {t_plant:.0f} s, all {summary['total_s']:.0f} s", flush=True)
    return 0


def _case(text: str) -> str:
    name, _, value = text.partition("=")
    if name not in CASES:
        raise argparse.ArgumentTypeError(f"{name!r} is no case: one of {', '.join(CASES)}")
    try:
        return f"{name}={float(value) if value else CASES[name][1]:g}"
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the value after '=' must be a number") from None


def _split(case: str) -> tuple[str, float]:
    name, _, value = case.partition("=")
    return name, float(value) if value else CASES[name][1]


def cand_pair(p: dict, row: dict) -> bool:
    """Whether pair ``p`` is the row's truth against its confused partner."""
    return {p["a"], p["b"]} == {row["truth"], row["partner"]}


if __name__ == "__main__":
    sys.exit(main())
