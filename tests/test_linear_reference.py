"""The linear contact model reproduces, bit for bit, a reference run of the engine.

The reference digest below was printed by :func:`packing_digest` on the engine whose geometry
and masses use only CPU-independent arithmetic (taichi_cbr.engine.portable_math), with the
versions of scripts/constraints.txt; the same digest comes out under every CPU level numpy can be
made to take (NPY_DISABLE_CPU_FEATURES, tests/test_cpu_levels.py). The workload uses only
interfaces the first engine had (a single hard-wired linear law, commit 97ee35a), so any change
of the linear model's arithmetic changes the digest. Another digest here means other arithmetic
or other versions of taichi or numpy, not another CPU.
"""

import hashlib
import re
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from taichi_cbr import walls
from taichi_cbr.engine import EngineConfig, Simulation

REFERENCE_DIGEST = "41390ca22dbff58e0e9ae20f7d1718e4d50a9eebc35157b277d409d71c0ed6eb"
CONSTRAINTS = Path(__file__).resolve().parent.parent / "scripts" / "constraints.txt"


def pinned_version(name: str) -> str | None:
    """The version scripts/constraints.txt pins for ``name``."""
    m = re.search(rf"^{re.escape(name)}==([^\s;]+)", CONSTRAINTS.read_text(), flags=re.M | re.I)
    return m.group(1) if m else None


def versions_differ_from_the_pins() -> list[str]:
    return [f"{n} {metadata.version(n)} (pinned {pinned_version(n)})" for n in ("taichi", "numpy")
            if metadata.version(n) != pinned_version(n)]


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


@pytest.mark.skipif(bool(versions_differ_from_the_pins()),
                    reason=f"the reference digest is for the pinned versions: {versions_differ_from_the_pins()}")
def test_linear_model_is_bit_identical_to_the_reference_engine():
    digest, ball_contacts, wall_contacts = packing_digest()
    assert ball_contacts > 15 and wall_contacts > 15  # the laws were exercised
    assert digest == REFERENCE_DIGEST
