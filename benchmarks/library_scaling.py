"""A library built on the local process pool and on a Dask cluster: the same runs, and the time.

    python benchmarks/library_scaling.py [--specimen single-4.75] [--preset tiny] [--workers 2]
                                         [--candidate rolling --candidate ball_stiffness] [--out runs/library-scaling]

Builds the same library twice with ``taichi-cbr library build``: once on the local pool of
``--workers`` processes, once on a local Dask cluster of as many single-threaded worker processes
(``dask.distributed.LocalCluster``, passed by its address as ``--scheduler``), each into its own
empty folder, and prints each build's wall time and the comparison of every run's force-depth
curve (the same run keys, the same numbers bit for bit). Needs ``pip install 'taichi_cbr[cluster]'``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def _build(out: Path, args, scheduler: str | None) -> float:
    cmd = [sys.executable, "-m", "taichi_cbr", "library", "build", "--specimen", args.specimen, "--preset",
           args.preset, "--contact-model", args.contact_model, "--speed", str(args.speed), "--seeds",
           *map(str, args.seeds), "--out", str(out), "--quiet"]
    for c in args.candidate:
        cmd += ["--candidate", c]
    cmd += ["--scheduler", scheduler] if scheduler else ["--workers", str(args.workers)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def _curves(folder: Path) -> dict:
    manifest = json.loads((folder / "library.json").read_text())
    out = {}
    for run in manifest["runs"]:
        rec = json.loads((folder / "runs" / f"{run['key']}.json").read_text())
        out[run["key"]] = (rec["result"]["depth_mm"], rec["result"]["force_kN"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--specimen", default="single-4.75")
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--contact-model", default="linear")
    ap.add_argument("--speed", type=float, default=50.0, help="mm/s")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--candidate", action="append", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/library-scaling")
    args = ap.parse_args(argv)
    args.candidate = args.candidate or ["rolling", "ball_stiffness"]
    from dask.distributed import LocalCluster

    root = Path(args.out)
    for name in ("pool", "dask"):
        shutil.rmtree(root / name, ignore_errors=True)
    t_pool = _build(root / "pool", args, None)
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        t_dask = _build(root / "dask", args, cluster.scheduler_address)
    pool, dask = _curves(root / "pool"), _curves(root / "dask")
    same_keys = set(pool) == set(dask)
    same = same_keys and all(pool[k] == dask[k] for k in pool)
    print(f"{args.specimen} · {args.preset} · {args.contact_model} · seeds {args.seeds} · candidates "
          f"{', '.join(args.candidate)} · {len(pool)} runs · {os.cpu_count()} CPUs")
    print(f"local pool, {args.workers} workers: {t_pool:.1f} s")
    print(f"Dask LocalCluster, {args.workers} workers: {t_dask:.1f} s")
    print(f"the same run keys: {same_keys}; every curve the same bits: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
