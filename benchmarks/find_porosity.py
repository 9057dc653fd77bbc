"""Find, by trial, the lowest default porosity each named specimen reaches with a preset.

    python benchmarks/find_porosity.py --preset fast [--specimens gradation-one single-19] [--seed 1]
    python benchmarks/find_porosity.py --preset fast --densest [--start 0.30]

``--densest``: one forming per specimen with more balls than the packing takes (target porosity
``--start``, default 0.30) and every layer accepted where the plate stops at the stress cap;
prints the porosity reached in the 120 mm cylinder (the densest this protocol reaches), the
target porosity that would just fill the 120 mm, 1 - (1 - start) x 120 mm / reached height,
and the state of the packing (rattlers, coordination, overlaps, locked-in stresses).

Starts from a guess; when a layer's compaction stalls at the stress cap the forming stage
reports the porosity it reached, and the next trial asks for that plus a margin. Layers that end
short are not topped up here (``top_up_rounds=0``): a target with too few balls fails, as it must
for the search. Prints one
JSON line per specimen (target asked, porosity achieved, trials, time) and a final summary.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    from taichi_cbr.lab.gradation import DEFAULT_POROSITY, NAMED_SPECIMENS, named_specimen
    from taichi_cbr.lab.specimen import FormingError, form_specimen, get_protocol

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--specimens", nargs="*", default=list(NAMED_SPECIMENS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--start", type=float, default=None, help="first guess (default: the current default)")
    ap.add_argument("--margin", type=float, default=0.01)
    ap.add_argument("--max-trials", type=int, default=8)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--densest", action="store_true", help="find the densest packing (see above)")
    args = ap.parse_args(argv)
    if args.densest:
        return densest(args)
    summary = {}
    for name in args.specimens:
        guess = args.start if args.start is not None else DEFAULT_POROSITY[name]
        lo, hi = 0.0, 1.0  # porosity too low (layers jam) / too high (layers fall short)
        t0 = time.perf_counter()
        for trial in range(1, args.max_trials + 1):
            try:
                _, res = form_specimen(named_specimen(name, porosity=guess), get_protocol(args.preset, top_up_rounds=0),
                                       seed=args.seed, progress=False, threads=args.threads)
            except FormingError as exc:
                stall = re.search(r"stalled at ([0-9.]+) mm \(target ([0-9.]+) mm\)", str(exc))
                short = "too few balls" in str(exc)
                if not (stall or short):
                    raise
                if stall:
                    lo = guess
                    stalled, target = float(stall.group(1)), float(stall.group(2))
                    # fewer balls in proportion to the height the layer jammed at, plus a margin
                    nxt = 1.0 - (1.0 - guess) * target / stalled + args.margin
                else:
                    hi = guess
                    nxt = guess - 2 * args.margin
                if lo > 0 and hi < 1:
                    nxt = 0.5 * (lo + hi)
                print(json.dumps({"specimen": name, "trial": trial, "asked": guess,
                                  "failure": "stall" if stall else "short", "message": str(exc)[:200]}), flush=True)
                if hi - lo < 0.004:
                    print(json.dumps({"specimen": name, "no_feasible_porosity_between": [lo, hi]}), flush=True)
                    break
                guess = round(min(max(nxt, lo + 0.002), hi - 0.002), 3)
                continue
            line = {"specimen": name, "preset": args.preset, "seed": args.seed, "porosity_target": guess,
                    "porosity_achieved": round(res.porosity, 4), "n_balls": res.n_balls, "trials": trial,
                    "wall_s": round(time.perf_counter() - t0, 1), "forming_wall_s": round(res.wall_time_s, 1),
                    "layers_mm": [[round(L.compacted_height_m * 1e3, 1), round(L.rebound_height_m * 1e3, 1)]
                                  for L in res.layers]}
            print(json.dumps(line), flush=True)
            summary[name] = line
            break
        else:
            print(json.dumps({"specimen": name, "failed_after_trials": args.max_trials}), flush=True)
    print(json.dumps({"preset": args.preset, "summary": summary}))
    return 0


def densest(args) -> int:
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.specimen import FormingError, form_specimen, get_protocol

    start = args.start if args.start is not None else 0.30
    protocol = get_protocol(args.preset, height_tolerance_m=0.2)  # a layer is accepted wherever it jams
    summary = {}
    for name in args.specimens:
        t0 = time.perf_counter()
        asked = start
        while True:  # the coarse classes may not fit their generation zones at start: ask for fewer balls
            try:
                _, res = form_specimen(named_specimen(name, porosity=asked), protocol, seed=args.seed, progress=False,
                                       threads=args.threads)
                break
            except FormingError as exc:
                if "could not place" not in str(exc) or asked > 0.6:
                    raise
                asked = round(asked + 0.04, 3)
        top = res.layers[-1].rebound_height_m
        line = {"specimen": name, "preset": args.preset, "seed": args.seed, "porosity_asked": asked,
                "densest_porosity": round(res.porosity, 4),
                "target_filling_the_height": round(1.0 - (1.0 - asked) * res.specimen_height_m / top, 4),
                "layers_mm": [[round(L.compacted_height_m * 1e3, 1), round(L.rebound_height_m * 1e3, 1)]
                              for L in res.layers],
                "n_balls": res.n_balls, "coordination": round(res.coordination_number, 3),
                "packing": {k: round(v, 5) for k, v in res.packing.items()},
                "forming_wall_s": round(res.wall_time_s, 1), "wall_s": round(time.perf_counter() - t0, 1)}
        print(json.dumps(line), flush=True)
        summary[name] = line
    print(json.dumps({"preset": args.preset, "densest": summary}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
