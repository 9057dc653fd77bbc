"""Time one whole virtual CBR test: forming and penetration separately.

    python benchmarks/cbr_test.py --specimen gradation-one --preset fast [--seed 1] [--threads 2]
    python benchmarks/cbr_test.py --preset fast --vibration-cycles 0        # a variant of the preset
    python benchmarks/cbr_test.py --specimen-file runs/x/specimen.npz --speed 19   # penetration only

Prints progress on stderr and, as its last line, one JSON object with the wall times of
forming and penetration, the particle count, the CBR and the forces at 2.5 / 5 mm.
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
    ap.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--porosity", type=float, default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--vibration-cycles", type=int, default=None,
                    help="vibration cycles per direction instead of the preset's")
    ap.add_argument("--speed", type=float, default=None, help="penetration speed in mm/s (default: the preset's)")
    ap.add_argument("--specimen-file", default=None, help="penetrate this formed specimen (specimen.npz) only")
    ap.add_argument("--out", default=None, help="keep the run's outputs here (default: a temporary folder)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity, get_protocol
    from taichi_cbr.lab.virtual_test import run_virtual_cbr

    porosity = args.porosity if args.porosity is not None else default_porosity(args.specimen, args.preset)
    spec = None if args.specimen_file else named_specimen(args.specimen, porosity=porosity)
    overrides = {} if args.vibration_cycles is None else {"vibration_cycles": args.vibration_cycles}
    protocol = get_protocol(args.preset, **overrides)
    penetration = PenetrationConfig(speed_m_s=None if args.speed is None else args.speed / 1000.0)
    out = args.out or tempfile.mkdtemp(prefix="cbr_bench_")
    outcome = run_virtual_cbr(spec, preset=protocol, seed=args.seed, out_dir=out,
                              penetration=penetration, specimen_file=args.specimen_file, snapshots=False,
                              progress=True, threads=args.threads)
    r = outcome.result
    print(json.dumps({
        "specimen": args.specimen_file or args.specimen, "preset": args.preset, "seed": args.seed,
        "porosity_target": None if args.specimen_file else porosity,
        "n_balls": r["forming"]["n_balls"], "porosity_achieved": round(r["forming"]["porosity"], 4),
        "forming_wall_s": round(r["times"]["forming_wall_s"], 1),
        "penetration_wall_s": round(r["times"]["penetration_wall_s"], 1),
        "total_wall_s": round(time.perf_counter() - t0, 1),
        "forming_sim_s": round(r["forming"]["sim_time_s"], 3), "dt_s": r["parameters"]["dt_s"],
        "cbr_percent": round(r["cbr"]["cbr_percent"], 2),
        "force_2_5_kN": round(r["forces"]["force_at_2.5_mm_kN"], 3),
        "force_5_kN": round(r["forces"]["force_at_5_mm_kN"], 3),
        "force_8_kN": round(r["forces"]["force_at_8_mm_kN"], 3),
        "speed_mm_s": round(r["penetration"]["speed_m_s"] * 1000, 3),
        "static_fraction": r["penetration"].get("static_fraction"),
        "vibration_cycles": None if args.specimen_file else protocol.vibration_cycles,
        "threads": args.threads, "out": out,
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
