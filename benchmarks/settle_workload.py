"""The settle workload shared by benchmarks/settle.py (which measures it) and
benchmarks/make_start_states.py (which settles its beds with it), docs/performance.md.

N spheres of a start-state file (lines ``x y z r`` [m]) in a vertical cylinder of diameter 150 mm
on a flat floor; linear contacts kn = ks = 1e7 N/m, friction 0.5 ball-ball and 0.7 ball-wall;
the engine settings (time step, local and viscous normal damping) and the contact model are
arguments, the benchmark's own ones the defaults.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

DT_S = 2e-6
LOCAL_DAMPING = 0.7
NORMAL_DAMPING = 0.0


def load_positions(path) -> np.ndarray:
    data = np.loadtxt(path, comments="#", ndmin=2)
    if data.shape[1] != 4:
        raise SystemExit(f"{path}: expected lines 'x y z r' (4 columns), got {data.shape[1]}")
    return data


def write_state(path, sim, header: str) -> None:
    """Write the balls of ``sim`` as lines ``x y z r`` [m] (%.9e, stable-id order) after ``# header``."""
    snap = sim.snapshot()
    data = np.column_stack([snap["ball_position"], snap["ball_radius"]])
    tmp = f"{path}.tmp{os.getpid()}"
    np.savetxt(tmp, data, fmt="%.9e", header=header, comments="# ")
    os.replace(tmp, path)


def make_simulation(data: np.ndarray, *, dt_s: float = DT_S, local_damping: float = LOCAL_DAMPING,
                    normal_damping: float = NORMAL_DAMPING, arch: str = "cpu", threads: int | None = None,
                    contact_model: str = "linear", settings=()):
    """``(simulation, micro-parameters)`` of the workload on the balls ``data`` ((n, 4): x y z r [m]);
    ``settings``: ``NAME=VALUE`` contact-model parameters of the registry."""
    from taichi_cbr.engine.config import EngineConfig
    from taichi_cbr.engine.simulation import Simulation
    from taichi_cbr.lab import registry, walls

    n = len(data)
    top = float(np.max(data[:, 2] + data[:, 3]))
    params = registry.micro_parameters({"contact_model": contact_model, **registry.parse_settings(list(settings))})
    sim = Simulation(EngineConfig(dt_s=dt_s, local_damping=local_damping, normal_damping_ratio=normal_damping,
                                  gravity_m_s2=(0.0, 0.0, -9.81), contact_model=params.contact_model,
                                  contact_parameters=params.contact_parameters()),
                     ball_capacity=n, arch=arch, threads=threads)
    sim.add_wall_body("base", walls.disc(0.0751 / np.cos(np.pi / 64), 0.0, 64), kn=1e7, ks=1e7, friction=0.7)
    sim.add_wall_body("mould", walls.cylinder_side(0.075, -0.001, top + 0.01, 64), kn=1e7, ks=1e7, friction=0.7)
    # wall stiffness 1e7 with the series rule would halve it; the workload asks for a 1e7 contact,
    # so wall and ball both get 2e7 (series 1e7)
    sim.remove_wall_body("base")
    sim.remove_wall_body("mould")
    sim.add_wall_body("base", walls.disc(0.0751 / np.cos(np.pi / 64), 0.0, 64), kn=1e15, ks=1e15, friction=0.7)
    sim.add_wall_body("mould", walls.cylinder_side(0.075, -0.001, top + 0.01, 64), kn=1e15, ks=1e15, friction=0.7)
    sim.add_balls(data[:, :3], data[:, 3], density_kg_m3=2700.0, kn=2e7, ks=2e7, friction=0.5)
    return sim, params


def run_timed(sim, steps: int) -> tuple[float, float, float]:
    """Run ``steps`` steps: the first alone (it compiles the kernels), then the rest; returns
    (first step [s], wall time of the rest [s], CPU time of the rest [s], all this process's threads)."""
    t0 = time.perf_counter()
    sim.run(1)
    first_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    sim.run(steps - 1)
    return first_s, time.perf_counter() - t0, time.process_time() - c0


def contacts_line(sim) -> str:
    """``(ke=... J, contacts bb=... wall=...)`` of ``sim`` after its last step (the state files' headers)."""
    return (f"(ke={sim.kinetic_energy():.6g} J, contacts bb={sim.ball_ball_contacts()} "
            f"wall={sim.ball_wall_contacts()})")
