"""Seeded start states of the settle benchmark (benchmarks/settle.py, docs/performance.md).

    python benchmarks/make_start_states.py [--n 2000 8000] [--seed 12345] [--threads 2] [--force]

Writes into benchmarks/data/ (or ``--out``), for each N:

* ``settle_<N>_cyl.txt``: N spheres, radii uniform in [3.0, 4.0] mm drawn from
  ``numpy.random.default_rng(seed)``, placed at random without overlap by the package's own
  ``taichi_cbr.lab.placement.place_random_nonoverlapping`` in the 150 mm cylinder, between the floor
  and the height at which they fill 30 % of it;
* ``bed_<N>_cyl.txt``: the same balls settled under gravity by the package's engine
  (the workload of ``settle_workload.py``: the benchmark's walls and contacts): a fall with viscous normal
  damping 0.3 and no local damping at dt = 1.5e-6 s, 150000 steps for N <= 2000 and 300000
  above (0.225 s / 0.45 s), then, started again at rest, 50000 steps with the benchmark's own
  settings (local damping 0.7, dt = 2e-6 s).

Both are lines ``x y z r`` in metres (``%.9e``) after ``#`` comment lines, in the placement's
order. The same seed gives the same files byte for byte: the placement is a function of the
seed and the engine's trajectories do not depend on the thread count. A seed other than the
default adds ``_seed<seed>`` to the file names. ``settle.py`` calls :func:`start_state_path`,
which makes a missing file on first use (the 8000-ball bed takes a few minutes on two cores).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
DATA_DIR = HERE / "data"
DEFAULT_SEED = 12345
CYLINDER_RADIUS_M = 0.075
RADIUS_RANGE_M = (3.0e-3, 4.0e-3)
PACKING_FRACTION = 0.30  # solid fraction of the generation zone


# settling: the balls fall with viscous normal damping and no local damping (local damping would
# slow the fall to 0.3 g and leave a loose bed), then, started again at rest, calm down with the
# benchmark's own settings (local damping 0.7, dt 2e-6 s)
FALL_DT_S = 1.5e-6  # below the stable step with normal damping (1.53e-6 s for these balls)
FALL_NORMAL_DAMPING = 0.3
CALM_STEPS = 50_000


def fall_steps_for(n: int) -> int:
    """Steps of the fall that makes bed_<n> from settle_<n> (0.225 s for n <= 2000, else 0.45 s)."""
    return 150_000 if n <= 2000 else 300_000


def file_name(kind: str, n: int, seed: int = DEFAULT_SEED) -> str:
    if kind not in ("settle", "bed"):
        raise ValueError(f"kind must be 'settle' or 'bed', got {kind!r}")
    return f"{kind}_{n}_cyl.txt" if seed == DEFAULT_SEED else f"{kind}_{n}_cyl_seed{seed}.txt"


def random_state(n: int, seed: int) -> tuple[np.ndarray, float]:
    """(n, 4) array ``x y z r`` [m] of the settle start state, and the generation height [m]."""
    sys.path.insert(0, str(HERE.parent))
    from taichi_cbr.lab.placement import place_random_nonoverlapping

    rng = np.random.default_rng(seed)
    radii = rng.uniform(*RADIUS_RANGE_M, n)
    solid = np.sum(4.0 / 3.0 * np.pi * radii**3)
    height = solid / (np.pi * CYLINDER_RADIUS_M**2) / PACKING_FRACTION
    height = max(height, 4.0 * RADIUS_RANGE_M[1])  # a few balls (tests): at least two diameters
    pos = place_random_nonoverlapping(radii, cylinder_radius_m=CYLINDER_RADIUS_M, z_min_m=0.0, z_max_m=height,
                                      rng=rng, label="settle benchmark")
    return np.column_stack([pos, radii]), float(height)


def _write(path: Path, data: np.ndarray, header: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    np.savetxt(tmp, data, fmt="%.9e", header=header, comments="# ")
    os.replace(tmp, path)


def make_settle(n: int, seed: int, out: Path) -> Path:
    data, height = random_state(n, seed)
    path = out / file_name("settle", n, seed)
    _write(path, data, f"settle-{n} cyl seed={seed} phi_gen={PACKING_FRACTION:.3f} height={height:.6f} "
                       f"(benchmarks/make_start_states.py: radii uniform [3, 4] mm, "
                       f"placed by place_random_nonoverlapping)")
    return path


def make_bed(n: int, seed: int, out: Path, threads: int | None = None, arch: str = "cpu") -> Path:
    from settle_workload import contacts_line, load_positions, make_simulation, run_timed, write_state

    start = start_state_path("settle", n, seed, out=out)
    path = out / file_name("bed", n, seed)
    fallen = path.with_name(f"{path.name}.fall{os.getpid()}")
    fall_steps, calm_steps = fall_steps_for(n), CALM_STEPS
    print(f"make_start_states: settling {start.name} ({fall_steps} + {calm_steps} steps) -> {path.name}",
          file=sys.stderr)
    sim, _ = make_simulation(load_positions(start), dt_s=FALL_DT_S, local_damping=0.0,
                             normal_damping=FALL_NORMAL_DAMPING, arch=arch, threads=threads)
    run_timed(sim, fall_steps)
    write_state(fallen, sim, f"{n} balls after the fall")  # the calm starts at rest from the file's digits
    sim, _ = make_simulation(load_positions(fallen), arch=arch, threads=threads)
    run_timed(sim, calm_steps)
    write_state(path, sim, f"bed-{n} cyl from {start.name}: {fall_steps} steps of {FALL_DT_S:g} s with viscous normal "
                           f"damping {FALL_NORMAL_DAMPING:g} and no local damping, then at rest {calm_steps} steps with "
                           f"the benchmark's settings: {contacts_line(sim)}")
    fallen.unlink()
    return path


def start_state_path(kind: str, n: int, seed: int = DEFAULT_SEED, *, out: Path | str | None = None,
                     threads: int | None = None, arch: str = "cpu", force: bool = False) -> Path:
    """Path of start state ``kind`` ("settle" or "bed") of ``n`` balls, made first if it is missing."""
    out = Path(out) if out is not None else DATA_DIR
    path = out / file_name(kind, n, seed)
    if force or not path.exists():
        if kind == "settle":
            make_settle(n, seed, out)
        else:
            make_bed(n, seed, out, threads, arch)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[2000, 8000], help="ball counts")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", default=str(DATA_DIR), help="folder of the start states")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads of the settling (results do not depend on it)")
    ap.add_argument("--arch", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--force", action="store_true", help="make the files again even if they exist")
    args = ap.parse_args(argv)
    for n in args.n:
        for kind in ("settle", "bed"):
            path = start_state_path(kind, n, args.seed, out=args.out, threads=args.threads, arch=args.arch,
                                    force=args.force)
            print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
