"""Does every named specimen form at its default porosity with any seed?

    python benchmarks/forming_seeds.py [--presets tiny fast paper] [--specimens ...] [--seeds 1 2 ... 10]
                                       [--workers 2] [--out runs/forming_seeds]

Forms each specimen at its default porosity (taichi_cbr.lab.specimen.default_porosity) and the
preset's default forming, once per seed, through the executor (a local pool; --scheduler for a
Dask cluster); each finished forming is a file in ``<out>/tasks`` (a rerun with the same defaults skips it). Prints one
line per forming (formed or the reason it failed, porosity, packing state, balls topped up, wall
time) and a table of success counts per specimen and preset.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def form_one(specimen: str, preset: str, seed: int) -> dict:
    """Form one specimen; a FormingError is a result (the default failed), not an error."""
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.specimen import FormingError, default_porosity, form_specimen, get_protocol

    t0 = time.perf_counter()
    porosity = default_porosity(specimen, preset)
    try:
        _, res = form_specimen(named_specimen(specimen, porosity=porosity), get_protocol(preset), seed=seed,
                               progress=False, threads=1)
    except FormingError as exc:
        return {"formed": False, "target": porosity, "message": str(exc), "wall_s": time.perf_counter() - t0}
    return {"formed": True, "target": porosity, "porosity": res.porosity, "n_balls": res.n_balls,
            "coordination": res.coordination_number, "packing": res.packing, "wall_s": time.perf_counter() - t0,
            "top_up_balls": sum(layer.top_up_balls for layer in res.layers), "n_planned": sum(res.counts_planned)}


def main(argv=None) -> int:
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS
    from taichi_cbr.studies.executor import get_executor
    from dataclasses import asdict

    from taichi_cbr.lab.specimen import default_porosity, get_protocol
    from taichi_cbr.studies.sweep import task_key

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["tiny", "fast", "paper"])
    ap.add_argument("--specimens", nargs="+", default=list(NAMED_SPECIMENS))
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 11)))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", default="runs/forming_seeds")
    args = ap.parse_args(argv)
    from taichi_cbr import __version__

    folder = Path(args.out) / "tasks"
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [(s, p, seed) for p in args.presets for s in args.specimens for seed in args.seeds]
    results = {}
    with get_executor(args.scheduler, args.workers) as executor:
        futures = {}
        for job in jobs:
            key = {**dict(zip(("specimen", "preset", "seed"), job)), "porosity": default_porosity(job[0], job[1]),
                   "protocol": asdict(get_protocol(job[1]))}
            path = folder / f"{task_key(key)}.json"
            if path.exists():
                results[job] = json.loads(path.read_text())["result"]
                continue
            futures[executor.submit(form_one, *job)] = (job, path)
        for fut in executor.as_completed(list(futures)):
            job, path = futures[fut]
            results[job] = fut.result()
            path.write_text(json.dumps({"job": job, "result": results[job], "package_version": __version__}))
            r = results[job]
            text = (f"porosity {r['porosity']:.3f}, coordination {r['coordination']:.2f}"
                    + (f", {r['top_up_balls']} balls topped up" if r.get("top_up_balls") else "") if r["formed"]
                    else r["message"][:160])
            print(f"{job[1]:>5} {job[0]:<16} seed {job[2]:>2}: {'formed' if r['formed'] else 'FAILED'} ({text}) "
                  f"in {r['wall_s']:.0f} s", flush=True)
    print(f"\n| preset | specimen | target | formed / seeds | topped up | porosity (min-max) | rattlers | max overlap/r |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for preset in args.presets:
        for specimen in args.specimens:
            rs = [results[(specimen, preset, seed)] for seed in args.seeds if (specimen, preset, seed) in results]
            ok = [r for r in rs if r["formed"]]
            por = f"{min(r['porosity'] for r in ok):.3f}-{max(r['porosity'] for r in ok):.3f}" if ok else ""
            rat = f"{max(r['packing']['rattler_fraction'] for r in ok):.2f}" if ok else ""
            ovl = f"{max(r['packing']['overlap_max_over_radius'] for r in ok):.4f}" if ok else ""
            # seeds whose forming added balls to a short layer (taichi_cbr.lab.specimen, "Top-up"), and
            # the most it added relative to the planned count
            topped = [r for r in ok if r.get("top_up_balls")]
            top = (f"{len(topped)} (at most +{max(r['top_up_balls'] / r['n_planned'] for r in topped):.1%})"
                   if topped else "0")
            print(f"| {preset} | {specimen} | {rs[0]['target'] if rs else ''} | {len(ok)} / {len(rs)} | {top} | {por} | "
                  f"{rat} | {ovl} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
