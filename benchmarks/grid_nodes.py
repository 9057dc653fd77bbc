"""Which grid nodes of the diagnosis buy verdicts, and which only cost time.

For a finished suite draw (``benchmarks/diagnosis_suite.py --out DIR``), every recording is
diagnosed again from the suite's run store with the full candidate table, then once for each
simulated node of each candidate's grid left out (the candidate keeps its other nodes and the
baseline's value where that is a node; a candidate of two nodes cannot lose one and is left out
whole instead), and for each candidate left out whole. No simulation runs: every remaining run is
in the store (confirmation off, as a library diagnosis). Printed per node: how many recordings
change their verdict, their set, and whether the set covers the truth (the suite's answer key),
and the node's cost, the worker seconds of its runs in the store.

    python benchmarks/grid_nodes.py --suite runs/suite-fast-s1 [--left-out ball_stiffness=5 density] [--json out.json]

A node whose removal changes nothing on the draw buys nothing there; the draw is the judge only
for the kinds of recordings it holds (say which draw, and whether it was used for choosing).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from dataclasses import replace

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from taichi_cbr.lab.gradation import named_specimen  # noqa: E402
from taichi_cbr.lab.params import MicroParameters  # noqa: E402
from taichi_cbr.lab.penetration import PenetrationConfig  # noqa: E402
from taichi_cbr.lab.specimen import default_porosity, get_protocol  # noqa: E402
from taichi_cbr.studies import scoring  # noqa: E402
from taichi_cbr.studies.candidates import BaseSetup, get_candidates  # noqa: E402
from taichi_cbr.studies.diagnosis import DiagnosisConfig, diagnose  # noqa: E402
from taichi_cbr.studies.diagnosis_runs import grid_label  # noqa: E402
from taichi_cbr.studies.executor import SerialExecutor  # noqa: E402


def _recordings(suite: str, key: dict) -> dict:
    out = {}
    for name in key:
        paths = sorted(glob.glob(os.path.join(suite, "recordings", f"{name}.csv"))
                       + glob.glob(os.path.join(suite, "recordings", f"{name}-r*.csv")))
        if paths:
            out[name] = paths
    return out


def _node_seconds(store: str) -> dict:
    """label -> worker seconds of its runs in the store (every seed)."""
    secs: dict = {}
    for path in glob.glob(os.path.join(store, "runs", "*.json")):
        with open(path) as fh:
            run = json.load(fh)
        secs[run["label"]] = secs.get(run["label"], 0.0) + float(run["result"].get("wall_s") or 0.0)
    return secs


def _variants(table, base) -> list[tuple[str, str, tuple, list[str]]]:
    """``[(what, candidate, table, labels dropped)]``: each simulated node left out, each candidate left out."""
    out = []
    for i, c in enumerate(table):
        rest = table[:i] + table[i + 1:]
        out.append(("candidate", c.name, rest, [grid_label(c, v) for v in c.values(base)] if c.simulated else []))
        if not c.simulated:
            continue
        values = c.values(base)
        bv = c.baseline_value(base)
        keeps_baseline = bv is not None and c.low <= bv <= c.high and all(abs(bv - v) > 1e-12 * max(1, abs(v))
                                                                          for v in values)
        if len(values) + (1 if keeps_baseline else 0) < 3:
            continue  # two nodes: one left out is no interpolation at all
        for v in values:
            kept = tuple(x for x in values if x != v)
            fewer = replace(c, grid=kept, grid_for=None)
            out.append(("node", f"{c.name}={v:.3g}", table[:i] + (fewer,) + table[i + 1:], [grid_label(c, v)]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", required=True, help="a finished suite folder (suite*.json, answer_key.json, recordings/, cache/)")
    ap.add_argument("--json", help="write the table here")
    ap.add_argument("--left-out", nargs="+", metavar="NAME",
                    help="only these variants: a candidate's name (left out whole) or NAME=VALUE (one node, as printed)")
    args = ap.parse_args(argv)
    suite_files = sorted(glob.glob(os.path.join(args.suite, "suite*.json")))
    if not suite_files:
        ap.error(f"{args.suite}: no suite*.json (a finished suite draw)")
    with open(suite_files[0]) as fh:
        suite = json.load(fh)
    draw = suite["draw"]
    key = suite["answer_key"]
    settings = draw["settings"]
    spec = named_specimen(draw["specimen"], porosity=default_porosity(draw["specimen"], draw["preset"]))
    speed = settings.get("speed_mm_s") or 0.0
    pen = PenetrationConfig(speed_m_s=speed * 1e-3 if speed > 0 else None)
    base = BaseSetup(spec, get_protocol(draw["preset"]), MicroParameters(), pen)
    store = os.path.join(args.suite, "cache")
    cands = settings.get("candidates")
    table = get_candidates(tuple(cands) if cands else None)
    config = DiagnosisConfig(seeds=tuple(draw["diagnosis_seeds"]), candidates=tuple(cands) if cands else None,
                             held_out_rule=settings.get("held_out_rule", "max"),
                             null_seeds=tuple(settings.get("null_seeds") or ()), confirm=False, probe=False)
    recordings = _recordings(args.suite, key)
    truth = scoring.read_answer_key(key)
    ex = SerialExecutor()
    t0 = time.perf_counter()

    def run_all(candidate_table):
        got = {}
        for name, paths in recordings.items():
            try:
                res = diagnose(paths, spec, preset=draw["preset"], penetration=pen, config=config, executor=ex,
                               store_dir=store, progress=False, plot=False, candidate_table=candidate_table)
            except Exception as exc:  # a diagnosis that fails changes its verdict
                got[name] = {"verdict": f"failed: {type(exc).__name__}", "set": (), "covers": False, "ran": 0}
                continue
            members = [h["name"] for h in res.data["explanations"]]
            got[name] = {"verdict": res.verdict, "set": tuple(members),
                         "covers": scoring.covers(truth[name], res.data),
                         "ran": res.data["counts"]["simulations_run"]}
        return got

    full = run_all(table)
    if any(v["ran"] for v in full.values()):
        print("grid_nodes: the full table simulated runs the store lacked: the suite's store is not complete",
              file=sys.stderr)
    secs = _node_seconds(store)
    rows = []
    print(f"grid_nodes: {len(recordings)} recordings of {draw['draw_id']} ({draw['purpose']}), {draw['specimen']} "
          f"{draw['preset']}; full table: sets cover the truth on {sum(v['covers'] for v in full.values())}")
    print(f"{'left out':<28} {'verdict changed':>15} {'set changed':>12} {'coverage':>9} {'worker s':>9}")
    for what, name, variant, labels in _variants(table, base):
        if args.left_out and name not in args.left_out:
            continue
        got = run_all(variant)
        row = {"kind": what, "left_out": name,
               "verdict_changed": sum(got[r]["verdict"] != full[r]["verdict"] for r in recordings),
               "set_changed": sum(got[r]["set"] != full[r]["set"] for r in recordings),
               "covers": sum(got[r]["covers"] for r in recordings),
               "covers_full": sum(full[r]["covers"] for r in recordings),
               "worker_s": sum(secs.get(lb, 0.0) for lb in labels),
               "changed": [r for r in recordings if got[r]["set"] != full[r]["set"]]}
        rows.append(row)
        print(f"{what + ' ' + name:<28} {row['verdict_changed']:>15} {row['set_changed']:>12} "
              f"{row['covers']:>4}/{row['covers_full']:<4} {row['worker_s']:>9.0f}", flush=True)
    print(f"grid_nodes: {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"suite": args.suite, "draw": draw["draw_id"], "purpose": draw["purpose"], "rows": rows}, fh,
                      indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
