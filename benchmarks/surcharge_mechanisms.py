"""The surcharge ring's mechanisms side by side: every formed specimen given, penetrated once per
mechanism, and a table of how well the ring held its stress.

    python benchmarks/surcharge_mechanisms.py --specimen-files runs/surcharge/*/specimen.npz \\
        --mechanisms weight:1 weight:0.01 servo:1 [--workers 2]

A mechanism is ``MODE:INERTIA`` (PenetrationConfig.surcharge_mode and surcharge_inertia). Each
penetration runs benchmarks/surcharge.py in its own process (one thread each, ``--workers`` at a
time) and the table gives, per specimen and mechanism, the mean stress on the ring over the
penetration and the hold against the target, the worst window (every millimetre and the hold),
whether it is within the tolerance and the CBR. The last line is a JSON list of every run's figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))


def penetrate(specimen_file: str, mechanism: str) -> dict:
    mode, inertia = mechanism.split(":")
    cmd = [sys.executable, os.path.join(HERE, "surcharge.py"), "--specimen-file", specimen_file, "--threads", "1",
           "--quiet", "--surcharge-mode", mode, "--inertia", inertia]
    done = subprocess.run(cmd, capture_output=True, text=True)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode != 0 or not lines:
        return {"specimen_file": specimen_file, "mechanism": mechanism, "error": done.stderr[-2000:]}
    row = json.loads(lines[-1])
    row.update(specimen_file=specimen_file, mechanism=mechanism)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--specimen-files", nargs="+", required=True)
    ap.add_argument("--mechanisms", nargs="+", default=["weight:1", "weight:0.01"])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    jobs = [(f, m) for f in args.specimen_files for m in args.mechanisms]
    with ThreadPoolExecutor(args.workers) as pool:
        rows = list(pool.map(lambda job: penetrate(*job), jobs))
    print("| specimen | preset | seed | mechanism | mean [kPa] | worst window | held | CBR [%] | penetration [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        if "error" in r:
            print(f"| {r['specimen_file']} | | | {r['mechanism']} | failed: {r['error'].splitlines()[-1] if r['error'] else ''} |")
            continue
        print(f"| {r['specimen']} | {r['preset']} | {r['seed']} | {r['mechanism']} | {r['mean_Pa'] / 1e3:.3f} | "
              f"{r['worst_error']:.1%} | {'yes' if r['held'] else 'no'} | {r['cbr_percent']:.1f} | "
              f"{r['penetration_wall_s']:.0f} |")
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
