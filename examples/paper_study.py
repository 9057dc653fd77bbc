"""The paper's virtual study (section 4.2): five single sizes, three gradations, stiffness sweep.

    python examples/paper_study.py --preset fast --out runs/paper_study [--only singles|gradations|sweep] [--contact-model linear]

Runs the virtual CBR test of every named specimen with the Table 3 stiffnesses, and the
coarse stiffness sweep 2e5 / 2e6 / 2e7 / 2e8 N/m on one single size (``--sweep-specimen``,
default single-9.5) reusing one formed specimen (the stiffness is changed after forming,
as the paper varied it per virtual test). Writes ``study.csv`` (one row per test: forces at
2.5 / 5 / 8 mm, CBR, linearity R^2 of the force-depth curve over 1-8 mm, wall time) and
``study.png`` (all curves), and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SINGLES = ["single-4.75", "single-9.5", "single-13.2", "single-16", "single-19"]
GRADATIONS = ["gradation-one", "gradation-two", "gradation-three"]
SWEEP = [2e5, 2e6, 2e7, 2e8]


def linearity(depth, force, lo=1.0, hi=8.0) -> float:
    sel = (depth >= lo) & (depth <= hi)
    d, f = depth[sel], force[sel]
    if len(d) < 3 or np.ptp(f) == 0:
        return float("nan")
    coef = np.polyfit(d, f, 1)
    resid = f - np.polyval(coef, d)
    return float(1.0 - resid.var() / f.var())


def row_of(label, outcome, wall_s, stiffness=None):
    r = outcome.result
    return {
        "test": label, "ball_stiffness_N_per_m": stiffness if stiffness is not None else "Table 3",
        "n_balls": r["forming"]["n_balls"], "porosity": round(r["forming"]["porosity"], 4),
        "force_2_5_kN": round(r["forces"]["force_at_2.5_mm_kN"], 4), "force_5_kN": round(r["forces"]["force_at_5_mm_kN"], 4),
        "force_8_kN": round(r["forces"]["force_at_8_mm_kN"], 4), "cbr_percent": round(r["cbr"]["cbr_percent"], 2),
        "linearity_r2": round(linearity(outcome.curve_depth_mm, outcome.curve_force_kN), 4),
        "wall_s": round(wall_s, 1),
    }


def _load_outcome(folder: Path):
    from taichi_cbr.lab.recording import read_recording
    from taichi_cbr.lab.virtual_test import VirtualTestOutcome

    rec = read_recording(folder / "curve.csv")
    return VirtualTestOutcome(folder, json.loads((folder / "result.json").read_text()), rec.depth_mm, rec.force_kN, {})


def main(argv=None) -> int:
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.specimen import default_porosity
    from taichi_cbr.lab.virtual_test import run_virtual_cbr

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="fast", choices=("paper", "fast", "tiny"))
    ap.add_argument("--out", default="runs/paper_study")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", choices=("singles", "gradations", "sweep"), default=None)
    ap.add_argument("--sweep-specimen", default="single-9.5")
    ap.add_argument("--specimens", nargs="*", default=None, help="only these specimens (default: all eight)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--contact-model", choices=("linear", "rolling", "hertz"), default=None,
                    help="contact model of every test (default: the package default, rolling; the paper's: linear)")
    args = ap.parse_args(argv)
    params = MicroParameters() if args.contact_model is None else MicroParameters(contact_model=args.contact_model)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, curves = [], {}
    names = {"singles": SINGLES, "gradations": GRADATIONS, "sweep": []}.get(args.only, SINGLES + GRADATIONS)
    if args.specimens:
        names = args.specimens
    for name in names:
        t = time.perf_counter()
        done = out / name / "result.json"
        if done.exists():  # resume: a finished test is read back, not run again
            o = _load_outcome(out / name)
            wall = json.loads(done.read_text())["times"]["total_wall_s"]
        else:
            spec = named_specimen(name, porosity=default_porosity(name, args.preset))
            o = run_virtual_cbr(spec, preset=args.preset, params=params, seed=args.seed, out_dir=out / name,
                                snapshots=False, progress=False, threads=args.threads)
            wall = time.perf_counter() - t
        rows.append(row_of(name, o, wall))
        curves[name] = (o.curve_depth_mm, o.curve_force_kN)
        print(json.dumps(rows[-1]), flush=True)
    if args.only in (None, "sweep"):
        base = out / args.sweep_specimen
        if not (base / "specimen.npz").exists():
            spec = named_specimen(args.sweep_specimen, porosity=default_porosity(args.sweep_specimen, args.preset))
            run_virtual_cbr(spec, preset=args.preset, params=params, seed=args.seed, out_dir=base, snapshots=False,
                            progress=False, threads=args.threads)
        for k in SWEEP:
            t = time.perf_counter()
            folder = out / f"sweep_{k:.0e}"
            if (folder / "result.json").exists():
                o = _load_outcome(folder)
            else:
                o = run_virtual_cbr(None, specimen_file=base / "specimen.npz", out_dir=folder,
                                    params=params.with_values({"ball_stiffness_N_per_m": k}), snapshots=False,
                                    progress=False, threads=args.threads)
            label = f"{args.sweep_specimen} k={k:.0e}"
            rows.append(row_of(label, o, time.perf_counter() - t, k))
            curves[label] = (o.curve_depth_mm, o.curve_force_kN)
            print(json.dumps(rows[-1]), flush=True)
    with open(out / "study.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for label, (d, f) in curves.items():
        ax.plot(d, f, lw=1.2, label=label)
    ax.set_xlabel("penetration depth (mm)")
    ax.set_ylabel("penetration force (kN)")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "study.png")
    print(f"wrote {out / 'study.csv'} and {out / 'study.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
