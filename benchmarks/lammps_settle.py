"""The settle workload in LAMMPS, to compare throughput with taichi_cbr in the same run.

    python benchmarks/lammps_settle.py --positions FILE [--steps 20000] [--load N]

Needs the ``lammps`` Python package (``pip install lammps`` in a separate environment; its
MPI build loads ``libmpi.so.12``: Debian's ``libmpich12``). Not a dependency of taichi_cbr.

Same workload as ``benchmarks/settle.py`` (design of the common benchmark): spheres from the
start-state file (lines ``x y z r`` in metres), density 2700 kg/m^3, linear (Hooke) contacts
kn = kt = 1e7 N/m with shear history, friction 0.5 ball-ball and 0.7 on the floor and the
cylinder wall of radius 75 mm, gravity 9.81 m/s^2, dt = 2e-6 s, no viscous damping (LAMMPS has
no Cundall local damping; the dynamics differ a little, the work per step is the same kind).
Prints one JSON line.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def write_data(path: str, data: np.ndarray) -> None:
    lo = data[:, :3].min(axis=0) - 0.02
    hi = data[:, :3].max(axis=0) + 0.05
    with open(path, "w") as fh:
        fh.write("settle workload\n\n")
        fh.write(f"{len(data)} atoms\n1 atom types\n\n")
        fh.write(f"{min(lo[0], -0.08)} {max(hi[0], 0.08)} xlo xhi\n{min(lo[1], -0.08)} {max(hi[1], 0.08)} ylo yhi\n")
        fh.write(f"-0.001 {hi[2]} zlo zhi\n\nAtoms # sphere\n\n")
        for k, (x, y, z, r) in enumerate(data, start=1):
            fh.write(f"{k} 1 {2 * float(r)!r} 2700.0 {float(x)!r} {float(y)!r} {float(z)!r}\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--positions", required=True, help="start state file: lines 'x y z r' [m]")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--load", type=int, default=0, help="N CPU-bound background processes while measuring")
    args = ap.parse_args(argv)
    from lammps import lammps

    data = np.loadtxt(args.positions, comments="#", ndmin=2)
    tmp = tempfile.mkdtemp()
    datafile = os.path.join(tmp, "settle.data")
    write_data(datafile, data)
    lmp = lammps(cmdargs=["-log", "none", "-screen", "none"])
    for line in (
        "units si", "atom_style sphere", "boundary f f f", "newton off", "comm_modify vel yes",
        f"read_data {datafile}",
        "pair_style gran/hooke/history 1e7 1e7 0.0 0.0 0.5 1", "pair_coeff * *",
        "neighbor 0.0003 bin", "neigh_modify delay 0 every 1 check yes",
        "fix integrate all nve/sphere", "fix weight all gravity 9.81 vector 0 0 -1",
        "fix floor all wall/gran hooke/history 1e7 1e7 0.0 0.0 0.7 1 zplane 0.0 NULL",
        "fix side all wall/gran hooke/history 1e7 1e7 0.0 0.0 0.7 1 zcylinder 0.075",
        "timestep 2e-6", "run 1",
    ):
        lmp.command(line)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(max(0, args.load))]
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        lmp.command(f"run {args.steps} pre no post no")
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        for p in busy:
            p.kill()
    n = len(data)
    print(json.dumps({"code": "lammps", "version": lmp.version(), "n": n, "steps": args.steps, "load": args.load,
                      "wall_s": round(wall, 3), "particle_steps_per_s": float(f"{n * args.steps / wall:.4g}"),
                      "cpu_s": round(cpu, 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
