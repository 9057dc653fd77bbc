"""Is the surcharge held? One virtual CBR test, and the stress on the surcharge ring per millimetre.

    python benchmarks/surcharge.py --preset fast [--specimen gradation-one] [--seed 1] [--threads 2]
    python benchmarks/surcharge.py --preset paper
    python benchmarks/surcharge.py --specimen-file runs/g1/specimen.npz     # penetration only

Forms the specimen (or loads one), penetrates it at the default quasi-static speed and prints the
mean stress on the ring over every millimetre of depth and over the hold against the target (the
load blocks' 3.15 kPa), the worst relative error, whether it is within the tolerance
(taichi_cbr.lab.penetration.SURCHARGE_TOLERANCE), and, as its last line, one JSON object with these
figures and the wall times.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--specimen", default="gradation-one")
    ap.add_argument("--specimen-file", default=None, help="penetrate this formed specimen instead of forming one")
    ap.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--porosity", type=float, default=None)
    ap.add_argument("--speed", type=float, default=None, metavar="MM_PER_S", help="default: quasi-static")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--surcharge-mode", default="weight", choices=("weight", "servo"))
    ap.add_argument("--inertia", type=float, default=None,
                    help="the ring's mass while it presses, over the load blocks' (PenetrationConfig.surcharge_inertia; "
                         "default: its default)")
    ap.add_argument("--start-gap", type=float, default=None, metavar="M",
                    help="the ring's start above the highest ball (penetration.SURCHARGE_START_GAP_M)")
    ap.add_argument("--ring-max-speed", type=float, default=None, metavar="M_PER_S",
                    help="speed limit of the light ring (penetration.LIGHT_RING_MAX_SPEED_M_S)")
    ap.add_argument("--tables", action="store_true", help="write the per-step table (--export tables) into --out")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--out", default=None, help="keep the run's outputs here (default: a temporary folder)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity
    from taichi_cbr.lab.virtual_test import run_virtual_cbr

    if args.ring_max_speed is not None:
        import taichi_cbr.lab.penetration as penetration_stage

        penetration_stage.LIGHT_RING_MAX_SPEED_M_S = args.ring_max_speed
    if args.start_gap is not None:
        import taichi_cbr.lab.penetration as penetration_stage

        penetration_stage.SURCHARGE_START_GAP_M = args.start_gap
    spec = None
    if args.specimen_file is None:
        porosity = args.porosity if args.porosity is not None else default_porosity(args.specimen, args.preset)
        spec = named_specimen(args.specimen, porosity=porosity)
    out = args.out or tempfile.mkdtemp(prefix="surcharge_bench_")
    pen = PenetrationConfig(speed_m_s=None if args.speed is None else args.speed * 1e-3,
                            surcharge_mode=args.surcharge_mode,
                            **({} if args.inertia is None else {"surcharge_inertia": args.inertia}))
    outcome = run_virtual_cbr(spec, preset=args.preset, seed=args.seed, out_dir=out, snapshots=False, progress=not args.quiet,
                              export="tables" if args.tables else None,
                              threads=args.threads, penetration=pen, specimen_file=args.specimen_file)
    r = outcome.result
    p = r["penetration"]
    check = p["surcharge_check"]
    stage = p["stages"][0]
    target = check["target_Pa"]
    print(f"{r['specimen']['name']} · preset {r['preset']} · seed {r['seed']} · {r['forming']['n_balls']} balls · "
          f"speed {p['speed_m_s'] * 1e3:.3g} mm/s")
    print(f"surcharge stage: {stage['sim_time_s'] * 1e3:.1f} ms, mean stress over its last "
          f"{stage['stress_averaged_over_s'] * 1e3:.1f} ms {stage['stress_Pa'] / 1e3:.3f} kPa, held {stage['held']}, "
          f"ring mass {stage['ring_mass_kg']:.3g} kg")
    for w in check["windows"]:
        where = "hold" if w.get("hold") else f"{w['from_mm']:.2f}-{w['to_mm']:.2f} mm"
        print(f"  {where:>14}: mean {w['mean_Pa'] / 1e3:7.3f} kPa ({(w['mean_Pa'] - target) / target:+.2%}), "
              f"min {w['min_Pa'] / 1e3:7.3f}, max {w['max_Pa'] / 1e3:8.3f}")
    print(f"target {target / 1e3:.3f} kPa, mean {check['mean_Pa'] / 1e3:.4f} kPa, worst window "
          f"{check['worst_error']:.2%} (tolerance {check['tolerance']:.0%}): {'held' if check['held'] else 'NOT held'}")
    print(json.dumps({"specimen": r["specimen"]["name"], "preset": r["preset"], "seed": r["seed"],
                      "surcharge_mode": args.surcharge_mode, "inertia": pen.surcharge_inertia, "cbr_percent": r["cbr"]["cbr_percent"],
                      "n_balls": r["forming"]["n_balls"], "speed_mm_s": p["speed_m_s"] * 1e3,
                      "target_Pa": target, "mean_Pa": check["mean_Pa"], "worst_error": check["worst_error"],
                      "held": check["held"], "surcharge_stage_held": stage["held"],
                      "window_means_Pa": [w["mean_Pa"] for w in check["windows"]],
                      "forming_wall_s": r["times"]["forming_wall_s"],
                      "penetration_wall_s": r["times"]["penetration_wall_s"],
                      "total_wall_s": time.perf_counter() - t0, "out": out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
