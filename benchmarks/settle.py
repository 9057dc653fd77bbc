"""Common DEM benchmark workload ("settle" / dense "bed"), docs/performance.md.

    python benchmarks/settle.py --n 8000 --start settle|bed [--positions FILE] --steps 20000 --threads 2

N spheres, radii uniform in [3.0, 4.0] mm, density 2700 kg/m^3, in a vertical cylinder of
diameter 150 mm on a flat floor; linear contacts kn = ks = 1e7 N/m, friction 0.5 ball-ball
and 0.7 ball-wall, local damping 0.7, dt = 2e-6 s. ``--start settle`` (alias ``random``) starts
from balls placed at random without overlap (seeded) and lets them fall; ``--start bed`` from the
same balls settled into a bed. Both start states are files with lines ``x y z r`` in metres and
``#`` comments, benchmarks/data/settle_<n>_cyl.txt and bed_<n>_cyl.txt, made by
benchmarks/make_start_states.py from the seed on first use; ``--positions FILE`` reads any other.
``--write-state FILE`` writes the final state in the same format, and ``--dt``, ``--local-damping``,
``--normal-damping`` change the engine settings. The workload itself is benchmarks/settle_workload.py
(make_start_states.py settles the beds with it, at other settings).
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from settle_workload import contacts_line, load_positions, make_simulation, run_timed, write_state  # noqa: E402


def start_state(args, threads=None) -> str:
    """The start-state file of ``--positions``, or of ``--start``/``--n``/``--seed`` (made if missing)."""
    if args.positions:
        return args.positions
    from make_start_states import start_state_path  # benchmarks/, beside this file

    kind = "bed" if args.start == "bed" else "settle"
    return str(start_state_path(kind, args.n, args.seed, threads=threads, arch=args.arch))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000, help="number of balls (ignored with --positions)")
    ap.add_argument("--start", choices=("settle", "random", "bed"), default="settle",
                    help="settle (= random): balls placed at random, falling; bed: the same balls settled")
    ap.add_argument("--positions", help="start state file: lines 'x y z r' [m]")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--threads", default="auto",
                    help="'auto' (the engine picks the team size from measured throughput) or a number")
    ap.add_argument("--load", type=int, default=0, metavar="N",
                    help="run N CPU-bound background processes (this machine only) while measuring")
    ap.add_argument("--load-period", type=float, default=0.0, metavar="S",
                    help="with --load: the background processes run S seconds, pause S seconds, and so on "
                         "(a load that comes and goes); 0 (default): they run throughout")
    ap.add_argument("--compare", action="store_true",
                    help="run threads auto, 1 and 2, each without and with --load, in separate processes, "
                         "and print the table")
    ap.add_argument("--rounds", type=int, default=1,
                    help="with --compare: repeat the whole comparison this many times (the spread of a shared machine)")
    ap.add_argument("--lammps-python", metavar="PYTHON",
                    help="with --compare: also run benchmarks/lammps_settle.py with this interpreter (one that "
                         "has the lammps package) on the same start state, in the same run")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the start state (make_start_states.py)")
    ap.add_argument("--write-state", metavar="FILE", help="write the final state to FILE (lines 'x y z r' [m])")
    # the workload's engine settings; make_start_states.py settles its beds with other ones
    ap.add_argument("--dt", type=float, default=2e-6, help="time step [s]")
    ap.add_argument("--local-damping", type=float, default=0.7)
    ap.add_argument("--normal-damping", type=float, default=0.0, help="viscous normal damping ratio")
    ap.add_argument("--arch", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--contact-model", default="linear", choices=("linear", "rolling", "hertz"),
                    help="contact model (rolling and hertz with their default parameters unless --set)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="settings",
                    help="a contact-model parameter of the registry, e.g. rolling_friction=0.3")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(args, argv if argv is not None else sys.argv[1:])
    threads = None if args.threads == "auto" else int(args.threads)
    with BackgroundLoad(args.load, args.load_period):
        return measure(args, threads)


class BackgroundLoad:
    """N busy-looping Python processes while the ``with`` block runs; with ``period_s`` > 0 a
    thread pauses and resumes them (SIGSTOP / SIGCONT) every ``period_s`` seconds."""

    def __init__(self, n: int, period_s: float = 0.0):
        self.n, self.period_s = max(0, int(n)), float(period_s)

    def __enter__(self):
        import subprocess
        import threading

        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(self.n)]
        self.stop = threading.Event()
        if self.procs and self.period_s > 0:
            threading.Thread(target=self._toggle, daemon=True).start()
        return self

    def _toggle(self):
        import signal

        running = True
        while not self.stop.wait(self.period_s):
            running = not running
            for p in self.procs:
                p.send_signal(signal.SIGCONT if running else signal.SIGSTOP)

    def __exit__(self, *exc):
        self.stop.set()
        for p in self.procs:
            p.kill()  # SIGKILL ends a stopped process too
        for p in self.procs:
            p.wait()
        return False


def compare(args, argv: list) -> int:
    """Threads auto / 1 / 2, without and with the load, each in its own process (Taichi's thread
    count is fixed per process); prints one JSON line per run, then a table."""
    import subprocess

    base = [a for a in argv if a != "--compare"]
    drop = {"--threads", "--load", "--lammps-python", "--rounds"}  # --load-period is passed on
    cleaned, skip = [], False
    for a in base:
        if skip:
            skip = False
            continue
        if a in drop:
            skip = True
            continue
        if not any(a.startswith(d + "=") for d in drop):
            cleaned.append(a)
    start_state(args)  # made here if missing, so that the runs below only read it
    rows = []
    for round_ in range(1, max(1, args.rounds) + 1):
        for load in (0, args.load) if args.load else (0,):
            for threads in ("auto", "1", "2"):
                out = subprocess.run([sys.executable, os.path.abspath(__file__), *cleaned, "--threads", threads,
                                      "--load", str(load)], capture_output=True, text=True)
                line = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else "{}"
                print(line, flush=True)
                rows.append({**json.loads(line), "round": round_})
            if args.lammps_python:
                positions = start_state(args)
                out = subprocess.run([args.lammps_python, os.path.join(HERE, "lammps_settle.py"), "--positions",
                                      positions, "--steps", str(args.steps), "--load", str(load)],
                                     capture_output=True, text=True)
                line = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else "{}"
                print(line, flush=True)
                rows.append({**json.loads(line), "threads": "lammps", "round": round_})
    print(f"{'round':>5} {'load':>4} {'threads':>7} {'particle-steps/s':>17} {'cpu_s':>7} {'team at end':>11}")
    for r in rows:
        print(f"{r['round']:>5} {r.get('load', '?'):>4} {str(r.get('threads')):>7} "
              f"{r.get('particle_steps_per_s', 0):>17.4g} {r.get('cpu_s', 0):>7.2f} "
              f"{str(r.get('thread_choice', {}).get('current_team')):>11}")
    print("auto against the fixed thread counts of the same round and load (the issue's targets: "
          ">= 0.9 x the best fixed with one core busy, >= 0.8 x one thread when oversubscribed):")
    for (round_, load) in sorted({(r["round"], r.get("load")) for r in rows}):
        speed = {str(r.get("threads")): r.get("particle_steps_per_s", 0) for r in rows
                 if r["round"] == round_ and r.get("load") == load}
        best = max(speed.get("1", 0), speed.get("2", 0))
        if best and speed.get("1"):
            lammps = f", LAMMPS / auto {speed['lammps'] / speed['auto']:.2f}" if speed.get("lammps") else ""
            print(f"  round {round_} load {load}: auto / best fixed {speed.get('auto', 0) / best:.2f}, "
                  f"auto / 1 thread {speed.get('auto', 0) / speed['1']:.2f}{lammps}")
    return 0


def measure(args, threads) -> int:
    t_start = time.perf_counter()
    data = load_positions(start_state(args, threads))
    n = len(data)
    sim, params = make_simulation(data, dt_s=args.dt, local_damping=args.local_damping,
                                  normal_damping=args.normal_damping, arch=args.arch, threads=threads,
                                  contact_model=args.contact_model, settings=args.settings)
    set_up_s = time.perf_counter() - t_start
    first_s, wall_s, cpu_s = run_timed(sim, args.steps)
    compile_s = set_up_s + first_s
    steps = args.steps - 1
    result = {
        "n": n, "start": "file" if args.positions else args.start, "steps": steps, "threads": args.threads,
        "load": args.load, "load_period_s": args.load_period, "thread_choice": sim.thread_choice(),
        "contact_model": params.contact_model, "contact_parameters": params.to_dict()["contact_parameters"],
        "wall_s": round(wall_s, 3), "steps_per_s": round(steps / wall_s, 1),
        "particle_steps_per_s": float(f"{n * steps / wall_s:.4g}"), "compile_s": round(compile_s, 2),
        "cpu_s": round(cpu_s, 3), "particle_steps_per_cpu_s": float(f"{n * steps / cpu_s:.4g}"),
        "contacts": sim.contact_count(), "ball_ball_contacts": sim.ball_ball_contacts(),
        "ball_wall_contacts": sim.ball_wall_contacts(), "rebuilds": sim.rebuild_count,
        "skin_m_at_end": sim.skin_m,
        "kinetic_energy_J": sim.kinetic_energy(),
    }
    if args.write_state:
        write_state(args.write_state, sim, f"{n} balls after {args.steps} steps of benchmarks/settle.py "
                    f"{contacts_line(sim)}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
