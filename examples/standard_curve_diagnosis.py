"""Diagnose the default model against the CBR 100 % standard curve of crushed stone.

    python examples/standard_curve_diagnosis.py [--specimen gradation-one] [--preset fast]
                                                [--seeds 1 2 3] [--workers 2] [--out runs/standard_curve]

The standard curve is the load a crushed stone of CBR 100 % carries on the 50 mm piston:
13.4 / 20.2 / 25.8 / 31.2 / 35.3 kN at 2.5 / 5 / 7.5 / 10 / 12.5 mm
(``taichi_cbr.lab.cbr.STANDARD_CRUSHED_STONE_CURVE_MM_KN``). It is tabulated at those depths only;
this script reads it as a lab recording at 0.5 mm spacing, straight lines between the tabulated
points and from the origin to the first (``standard_curve.csv``, with a comment saying so), and runs
``taichi-cbr diagnose`` on it against the default physics: what the diagnosis locates, which
candidate it names, the fitted parameters and the fit before and after. Everything the diagnosis
simulates is kept in ``<out>/diagnosis/cache``: a rerun resumes.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def write_standard_curve(path: Path, spacing_mm: float = 0.5) -> Path:
    """The standard curve as a recording CSV (depth_mm,force_kN) at ``spacing_mm``."""
    from taichi_cbr import __version__
    from taichi_cbr.lab.cbr import STANDARD_CRUSHED_STONE_CURVE_MM_KN

    table = np.array(((0.0, 0.0),) + tuple(STANDARD_CRUSHED_STONE_CURVE_MM_KN))
    depth = np.arange(0.0, table[-1, 0] + 1e-9, spacing_mm)
    force = np.interp(depth, table[:, 0], table[:, 1])
    lines = ["# source: CBR 100 % standard curve of crushed stone (2.5 / 5 / 7.5 / 10 / 12.5 mm), "
             f"read at {spacing_mm:g} mm by straight lines from the origin",
             f"# written by: examples/standard_curve_diagnosis.py, taichi_cbr {__version__}",
             "depth_mm,force_kN"] + [f"{d:.2f},{f:.4f}" for d, f in zip(depth, force)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    from taichi_cbr.studies.diagnosis import HELD_OUT_RULES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--specimen", default="gradation-one")
    ap.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--workers", type=int, default=None, help="local pool size (default: CPU cores)")
    ap.add_argument("--max-simulated", type=int, default=None,
                    help="simulate only the N best-matching simulated candidates (default all)")
    ap.add_argument("--held-out-rule", default="max", choices=HELD_OUT_RULES,
                    help="how the held-out seeds set the threshold (DiagnosisConfig.held_out_rule); "
                         "'scaled' writes into <out>/diagnosis-scaled and shares the simulations")
    ap.add_argument("--null-seeds", type=int, nargs="*", default=None,
                    help="effect-free seeds: with the seeds, the sample of the scatter of one specimen "
                         "(DiagnosisConfig.null_seeds; default the six seeds after the largest seed, as "
                         "'taichi-cbr diagnose'; --null-seeds alone: none, and the output goes to "
                         "<out>/diagnosis[-rule]-held-out)")
    ap.add_argument("--out", default="runs/standard_curve")
    args = ap.parse_args(argv)
    from taichi_cbr.studies.diagnosis import default_null_seeds

    if args.null_seeds is None:
        args.null_seeds = list(default_null_seeds(args.seeds))

    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.specimen import default_porosity
    from taichi_cbr.studies.diagnosis import DiagnosisConfig, diagnose
    from taichi_cbr.studies.diagnosis_report import summary_lines
    from taichi_cbr.studies.executor import get_executor

    out = Path(args.out)
    diagnosis_dir = ("diagnosis" if args.held_out_rule == "max" else f"diagnosis-{args.held_out_rule}") + (
        "" if args.null_seeds else "-held-out")
    recording = write_standard_curve(out / "standard_curve.csv")
    spec = named_specimen(args.specimen, porosity=default_porosity(args.specimen, args.preset))
    executor = get_executor(None, args.workers, threads_per_task=1)
    try:
        result = diagnose(recording, spec, preset=args.preset,
                          config=DiagnosisConfig(seeds=tuple(args.seeds), max_simulated_candidates=args.max_simulated,
                                                 held_out_rule=args.held_out_rule, null_seeds=tuple(args.null_seeds)),
                          executor=executor, out_dir=out / diagnosis_dir, store_dir=out / "diagnosis" / "store")
    finally:
        executor.close()
    print("\n".join(summary_lines(result)))
    print(f"  outputs in {out / diagnosis_dir}/ (diagnosis.json, diagnosis.png, report.html)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
