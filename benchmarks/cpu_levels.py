"""Does the same seed give the same bits under every CPU level this machine can emulate?

    python benchmarks/cpu_levels.py [--specimen gradation-one] [--preset fast] [--seed 1]
                                    [--depth-mm 8] [--crushing-sigma0 PA] [--workers 2] [--json]

Runs the virtual test (``run_virtual_cbr``, the path of ``taichi-cbr run``) once natively and
once under each lower x86-64 level that numpy can be made to take here
(``NPY_DISABLE_CPU_FEATURES``, :func:`taichi_cbr.io.provenance.emulated_cpu_levels`), each in
its own process with one thread, and prints for each: the sha256 of the formed specimen's
snapshot, the sha256 of the force-depth curve (and the surcharge record), the CBR and the wall
time. Exit status 0 when every digest equals the native one, 1 otherwise. Taichi's kernels are
compiled for the host CPU in every case (they use no CPU-dependent arithmetic:
docs/engine.md, "Same seed, same curve"); what the emulation changes is numpy's SIMD code.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_one(specimen: str, preset: str, seed: int, depth_mm: float, crushing_sigma0: float | None) -> dict:
    """One virtual test in this process; the digests of its formed state and of its curve."""
    import numpy as np

    from taichi_cbr.engine.crushing import CrushingConfig
    from taichi_cbr.engine.snapshot import snapshot_digest
    from taichi_cbr.io.checkpoint import load_checkpoint
    from taichi_cbr.io.provenance import provenance
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity
    from taichi_cbr.lab.virtual_test import run_virtual_cbr

    t0 = time.perf_counter()
    spec = named_specimen(specimen, porosity=default_porosity(specimen, preset))
    crushing = None if crushing_sigma0 is None else CrushingConfig(sigma0_Pa=crushing_sigma0)
    with tempfile.TemporaryDirectory() as tmp:
        outcome = run_virtual_cbr(spec, preset=preset, seed=seed, out_dir=tmp, snapshots=False, progress=False,
                                  threads=1, crushing=crushing, penetration=PenetrationConfig(max_depth_mm=depth_mm))
        formed, _ = load_checkpoint(os.path.join(tmp, "specimen.npz"))
    curve = hashlib.sha256()
    for arr in (outcome.curve_depth_mm, outcome.curve_force_kN):
        curve.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    pen = outcome.result["penetration"]
    crushed = {k: v for k, v in (pen.get("crushing") or {}).items() if k != "wall_s"}  # wall_s is a timing
    curve.update(repr((pen.get("mean_surcharge_stress_Pa"), crushed)).encode())
    return {"formed_digest": snapshot_digest(formed), "curve_digest": curve.hexdigest(),
            "cbr_percent": outcome.result["cbr"]["cbr_percent"], "n_balls": int(len(formed["ball_radius"])),
            "wall_s": time.perf_counter() - t0, "cpu": provenance()["cpu"]}


def _spawn(args, disabled: str | None) -> dict:
    env = dict(os.environ)
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    if disabled:
        env["NPY_DISABLE_CPU_FEATURES"] = disabled
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--specimen", args.specimen, "--preset", args.preset,
           "--seed", str(args.seed), "--depth-mm", str(args.depth_mm)]
    if args.crushing_sigma0 is not None:
        cmd += ["--crushing-sigma0", str(args.crushing_sigma0)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"worker with NPY_DISABLE_CPU_FEATURES={disabled!r} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--specimen", default="gradation-one")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--depth-mm", type=float, default=8.0, help="penetration depth (>= 5 mm)")
    ap.add_argument("--crushing-sigma0", type=float, default=None, help="crush balls during the penetration")
    ap.add_argument("--workers", type=int, default=2, help="processes run side by side")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(run_one(args.specimen, args.preset, args.seed, args.depth_mm, args.crushing_sigma0)))
        return 0

    from taichi_cbr.io.provenance import emulated_cpu_levels, provenance

    native_level = provenance()["cpu"]["numpy_level"]
    runs = [(native_level + " (native)", None)] + [(level + " (emulated)", disabled)
                                                   for level, disabled in emulated_cpu_levels().items()]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        results = list(pool.map(lambda r: _spawn(args, r[1]), runs))
    native = results[0]
    rows = []
    for (label, disabled), res in zip(runs, results):
        same = res["formed_digest"] == native["formed_digest"] and res["curve_digest"] == native["curve_digest"]
        rows.append({"level": label, "npy_disable_cpu_features": disabled, **res, "same_as_native": same})
    report = {"workload": {"specimen": args.specimen, "preset": args.preset, "seed": args.seed,
                           "depth_mm": args.depth_mm, "crushing_sigma0_Pa": args.crushing_sigma0},
              "made_with": provenance(), "runs": rows, "all_same": all(r["same_as_native"] for r in rows),
              "wall_s": time.perf_counter() - t0}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{args.specimen} · preset {args.preset} · seed {args.seed} · {args.depth_mm:g} mm"
              + (f" · crushing sigma0 {args.crushing_sigma0:g} Pa" if args.crushing_sigma0 else "")
              + f" · {report['made_with']['cpu']['model']}")
        for r in rows:
            print(f"  {r['level']:<26} formed {r['formed_digest'][:16]}  curve {r['curve_digest'][:16]}  "
                  f"CBR {r['cbr_percent']:.2f} %  {r['n_balls']} balls  {r['wall_s']:.0f} s  "
                  f"{'same' if r['same_as_native'] else 'DIFFERS'}")
        print(f"  all the same: {report['all_same']} ({report['wall_s']:.0f} s)")
    return 0 if report["all_same"] else 1


if __name__ == "__main__":
    sys.exit(main())
