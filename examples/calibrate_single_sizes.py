"""The paper's calibration flow (section 4.2) on the built-in single sizes, against synthetic "lab" curves.

For each single-size specimen, a "lab" recording is made by the simulator itself at the paper's
Table 3 stiffness (0.88, 0.98, 1.10, 1.25, 2.05 x 1e7 N/m) with seeds of its own (101, 102, ...),
read every 0.5 mm like a lab. Then the calibration runs as the paper did: coarse sweep 2e5, 2e6,
2e7, 2e8 N/m, bisection (steps of 0.05e7 N/m for the 16 and 19 mm classes) until the max relative
error over the recorded depths 1-8 mm is within 5 %, on one formed specimen per calibration seed.
The table at the end says how close each calibration lands to the Table 3 value and how long it took.

    python examples/calibrate_single_sizes.py                         # fast preset, all five sizes
    python examples/calibrate_single_sizes.py --preset tiny --sizes single-9.5 --max-trials 6
    python examples/calibrate_single_sizes.py --scheduler tcp://host:8786 --seeds 1 2 3

Outputs under --out: one folder per size (lab recording CSVs, calibration.json / .png, trials/,
specimens/) and summary.json. Run again into the same folder to resume.

Cost: the fast preset forms full-size specimens (206-6718 balls): minutes per simulation on a
laptop, so all five sizes take hours on two cores; the tiny preset takes minutes but its half-size
mould makes the stiffness hard to identify (see tests/test_calibration.py).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from taichi_cbr.studies.calibration import NoFitInRange, calibrate
from taichi_cbr.studies.lab_curve import lab_like_recording
from taichi_cbr.studies.executor import get_executor
from taichi_cbr.lab.gradation import named_specimen, table3_stiffness
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.recording import write_curve_csv
from taichi_cbr.lab.specimen import default_porosity
from taichi_cbr.studies.sweep import virtual_test_task

SIZES = ("single-4.75", "single-9.5", "single-13.2", "single-16", "single-19")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"))
    ap.add_argument("--sizes", nargs="+", default=list(SIZES), choices=SIZES)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1], help="calibration seeds")
    ap.add_argument("--lab-seeds", type=int, nargs="+", default=[101], help="seeds of the synthetic lab recordings")
    ap.add_argument("--max-trials", type=int, default=None)
    ap.add_argument("--tolerance", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--out", default="runs/calibrate_single_sizes")
    args = ap.parse_args()

    root = Path(args.out)
    rows = []
    with get_executor(args.scheduler, args.workers) as executor:
        for name in args.sizes:
            t0 = time.perf_counter()
            spec = named_specimen(name, porosity=default_porosity(name, args.preset))
            lower = spec.size_classes()[0].d_min_mm
            k_lab = table3_stiffness(lower)
            out = root / name
            out.mkdir(parents=True, exist_ok=True)
            paths = []
            # the "lab": whole virtual tests at the Table 3 stiffness, on seeds of their own
            futures = {s: executor.submit(virtual_test_task, spec, args.preset,
                                          MicroParameters(ball_stiffness_N_per_m=k_lab), s)
                       for s in args.lab_seeds if not (out / f"lab-seed{s}.csv").exists()}
            for s, fut in futures.items():
                run = fut.result()
                depth, force = lab_like_recording(run["depth_mm"], run["force_kN"])
                write_curve_csv(out / f"lab-seed{s}.csv", depth, force,
                                header_comments={"made by": "examples/calibrate_single_sizes.py",
                                                 "ball_stiffness_N_per_m": k_lab, "seed": s, "preset": args.preset})
            paths = [str(out / f"lab-seed{s}.csv") for s in args.lab_seeds]
            t_lab = time.perf_counter() - t0
            try:
                result = calibrate(paths, spec, preset=args.preset, seeds=args.seeds, max_trials=args.max_trials,
                                   tolerance_percent=args.tolerance, executor=executor, out_dir=out)
            except NoFitInRange as exc:
                result = exc.result
            k = result.value
            rows.append({"specimen": name, "table3_N_per_m": k_lab, "calibrated_N_per_m": k, "ratio": k / k_lab,
                         "status": result.status, "max_error_percent": result.final_error.max_percent,
                         "mean_error_percent": result.final_error.mean_percent, "seed_band_percent": result.band_percent,
                         "trials": len(result.trials), "simulations_run": result.counts["simulations_run"],
                         "lab_s": t_lab, "calibration_s": result.wall_s})
            print(f"{name}: Table 3 {k_lab:.3g} N/m -> calibrated {k:.3g} N/m (x{k / k_lab:.2f}), {result.status}, "
                  f"max error {result.final_error.max_percent:.1f} %, {len(result.trials)} trials, "
                  f"{t_lab + result.wall_s:.0f} s", flush=True)
    (root / "summary.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\nspecimen      Table 3     calibrated  ratio  status        max err  band    time")
    for r in rows:
        band = f"{r['seed_band_percent']:.0f} %" if r["seed_band_percent"] is not None else "-"
        print(f"{r['specimen']:<13} {r['table3_N_per_m']:<11.3g} {r['calibrated_N_per_m']:<11.3g} "
              f"{r['ratio']:<6.2f} {r['status']:<13} {r['max_error_percent']:5.1f} %  {band:<7} "
              f"{r['lab_s'] + r['calibration_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
