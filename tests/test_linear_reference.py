"""The linear contact model reproduces, bit for bit, a reference run of the engine.

The reference digest below was printed by :func:`packing_digest` on the engine whose contact
law was a single hard-wired linear law (commit 97ee35a), the engine every published figure of
the paper's protocol was made with. The workload uses only interfaces that engine had, so the
same function runs on both; any change of the linear model's arithmetic changes the digest.
"""

import hashlib

import numpy as np

from taichi_cbr import walls
from taichi_cbr.engine import EngineConfig, Simulation

REFERENCE_DIGEST = "d6b36a5f67c858d046be852b9565203ffbd3fc076b07f45a54f63175f0614928"


def packing_digest(steps: int = 8000) -> tuple[str, int, int]:
    """sha256 of positions, velocities, spins, wall forces and contact force sums after ``steps``
    steps of 300 frictional balls (radii 3.96-4 mm) stacked in columns in an 80 mm cylinder,
    collapsing onto its base; with the numbers of ball-ball and ball-wall contacts at the end."""
    rng = np.random.default_rng(11)
    grid = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(9), indexing="ij"), -1).reshape(-1, 3)[:300]
    pos = (grid - [2.5, 2.5, 0]) * [0.0082, 0.0082, 0.00801] + [0.0, 0.0, 0.00401] + rng.uniform(-2e-4, 2e-4, (300, 3)) * [1, 1, 0]
    radii = rng.uniform(3.96e-3, 4.0e-3, 300)
    sim = Simulation(EngineConfig(), ball_capacity=300)
    sim.add_wall_body("mould", walls.cylinder_side(0.04, 0.0, 0.12, 24), kn=1e10, ks=1e10, friction=0.7)
    sim.add_wall_body("base", walls.disc(0.042, 0.0, 24), kn=1e10, ks=1e10, friction=0.7)
    sim.add_balls(pos, radii, kn=1e7, ks=1e7, friction=0.5, velocities_m_s=rng.normal(0, 0.05, (300, 3)))
    sim.set_timestep(2e-6)
    sim.run(steps)
    snap = sim.snapshot()
    h = hashlib.sha256()
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "body_force", "ball_contact_force_magnitude"):
        h.update(np.ascontiguousarray(snap[key], dtype=np.float64).tobytes())
    return h.hexdigest(), sim.ball_ball_contacts(), sim.ball_wall_contacts()


def test_linear_model_is_bit_identical_to_the_reference_engine():
    digest, ball_contacts, wall_contacts = packing_digest()
    assert ball_contacts > 15 and wall_contacts > 15  # the laws were exercised
    assert digest == REFERENCE_DIGEST
