"""Particle crushing (taichi_cbr.engine.crushing) and replacing balls during a run."""

import copy
import gc
import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.crushing import (
    FRAGMENT_RADIUS_RATIO,
    Crusher,
    CrushingConfig,
    ball_stress_tensors,
    characteristic_strength,
    draw_strengths,
    octahedral_shear_stress,
    tetrahedral_fragments,
)
from taichi_cbr.engine.simulation import Simulation, TimestepError
from taichi_cbr.lab import walls

NO_GRAVITY = (0.0, 0.0, 0.0)


def momentum(snap):
    return (snap["ball_mass"][:, None] * snap["ball_velocity"]).sum(axis=0)


def kinetic_energy(snap):
    v2 = np.sum(snap["ball_velocity"] ** 2, axis=1)
    w2 = np.sum(snap["ball_angular_velocity"] ** 2, axis=1)
    return 0.5 * float(np.sum(snap["ball_mass"] * v2 + snap["ball_inertia"] * w2))


# --------------------------------------------------------------------------- config and strengths
@pytest.mark.parametrize("field, value, message", [
    ("sigma0_Pa", 0.0, "sigma0_Pa must be a number in (0, 1e+10] Pa"),
    ("sigma0_Pa", math.nan, "sigma0_Pa must be a number in (0, 1e+10] Pa"),
    ("weibull_modulus", 0.2, "weibull_modulus must be a number in [0.5, 50]"),
    ("reference_diameter_m", -0.01, "reference_diameter_m must be a number in (0, 1] m"),
    ("check_interval_steps", 0, "check_interval_steps must be an integer in [1, 1e+07] steps"),
    ("check_interval_steps", 2.5, "check_interval_steps must be an integer in [1, 1e+07] steps"),
    ("min_fragment_radius_m", -1e-3, "min_fragment_radius_m must be a number in [0, 1] m"),
    ("seed", -1, "seed must be an integer in [0, "),
    ("seed", 1.5, "seed must be an integer in [0, "),
    ("fragment_pattern", "cubes", "fragment_pattern must be one of tetrahedral4, got 'cubes'"),
])
def test_crushing_config_names_the_bad_field_and_its_range(field, value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        CrushingConfig(**{field: value})


def test_strengths_follow_the_weibull_law_and_its_size_effect():
    """P(strength > s) = exp(-(d/d0)^3 (s/sigma0)^m) (McDowell & Bolton 1998)."""
    m = 4.0
    cfg = CrushingConfig(sigma0_Pa=1e6, weibull_modulus=m, reference_diameter_m=0.01, min_fragment_radius_m=0.0)
    rng = np.random.default_rng(0)
    big = draw_strengths(np.full(40000, 0.005), cfg, rng)  # d = d0
    small = draw_strengths(np.full(40000, 0.005 / 8), cfg, rng)  # d = d0 / 8
    assert np.mean(big > 1e6) == pytest.approx(math.exp(-1.0), abs=0.01)  # 37 % survive sigma0
    assert np.mean(big > 1.5e6) == pytest.approx(math.exp(-1.5**m), abs=0.01)
    assert np.median(big) == pytest.approx(1e6 * math.log(2.0) ** (1 / m), rel=0.02)
    assert np.median(small) / np.median(big) == pytest.approx(8.0 ** (3 / m), rel=0.03)  # smaller is stronger
    assert characteristic_strength(0.0025, cfg) == pytest.approx(1e6 * 4.0 ** (3 / m))
    # a ball whose fragments would be below min_fragment_radius_m never crushes
    limited = replace(cfg, min_fragment_radius_m=1e-3)
    r_limit = 1e-3 / FRAGMENT_RADIUS_RATIO
    s = draw_strengths([0.99 * r_limit, 1.01 * r_limit], limited, rng)
    assert math.isinf(s[0]) and math.isfinite(s[1])


# --------------------------------------------------------------------------- load measure
def one_ball_snapshot(neighbour_dirs, force_N, R=5e-3, overlap=1e-5):
    """Ball 0 at the origin pressed by equal balls along ``neighbour_dirs`` with ``force_N``."""
    dirs = np.asarray(neighbour_dirs, dtype=float)
    k = len(dirs)
    pos = np.vstack([[0.0, 0.0, 0.0], dirs * (2 * R - overlap)])
    return {
        "ball_position": pos, "ball_radius": np.full(k + 1, R),
        "contact_pairs": np.stack([np.zeros(k, int), np.arange(1, k + 1)], axis=1),
        "contact_normal_force": -force_N * dirs,  # on ball 0: away from the partner
        "contact_shear_force": np.zeros((k, 3)),
        "wall_contact_force": np.zeros((k + 1, 8, 3)), "wall_contact_point": np.zeros((k + 1, 8, 3)),
    }


def test_stress_tensor_isotropic_load_has_no_octahedral_shear_and_diametral_load_gives_0_9_F_over_d2():
    R, F, overlap = 5e-3, 10.0, 1e-5
    volume = 4 / 3 * math.pi * R**3
    lever = R - overlap / 2  # the kernels' contact point at the middle of the overlap
    axes = np.vstack([np.eye(3), -np.eye(3)])
    iso = ball_stress_tensors(one_ball_snapshot(axes, F, R, overlap))[0]
    np.testing.assert_allclose(iso, -2 * F * lever / volume * np.eye(3), rtol=1e-12, atol=1e-9)
    assert octahedral_shear_stress(iso) < 1e-9 * abs(iso[0, 0])
    axial = ball_stress_tensors(one_ball_snapshot([[0, 0, 1], [0, 0, -1]], F, R, overlap))[0]
    assert axial[2, 2] == pytest.approx(-2 * F * lever / volume, rel=1e-12)
    q = octahedral_shear_stress(axial)
    assert q == pytest.approx(2 * math.sqrt(2) * F / (math.pi * (2 * R) ** 2) * lever / R, rel=1e-12)
    assert q == pytest.approx(0.90 * F / (2 * R) ** 2, rel=2e-3)
    # the same load from two walls (forces and contact points as the snapshot gives them)
    walled = one_ball_snapshot(np.zeros((0, 3)), F, R)
    walled["wall_contact_force"][0, 0] = [0, 0, F]
    walled["wall_contact_point"][0, 0] = [0, 0, -(R - overlap)]
    walled["wall_contact_force"][0, 3] = [0, 0, -F]
    walled["wall_contact_point"][0, 3] = [0, 0, R - overlap]
    sigma = ball_stress_tensors(walled)[0]
    assert sigma[2, 2] == pytest.approx(-2 * F * (R - overlap) / volume, rel=1e-12)
    assert octahedral_shear_stress(sigma) == pytest.approx(math.sqrt(2) / 3 * abs(sigma[2, 2]), rel=1e-12)


# --------------------------------------------------------------------------- fragments
def test_fragments_of_a_moving_spinning_ball_conserve_mass_and_momentum_and_lie_inside_it():
    R = 4e-3
    sim = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0), ball_capacity=1)
    centre = np.array([0.01, -0.02, 0.03])
    sim.add_balls([centre], R, density_kg_m3=2700.0, kn=1e5, ks=1e5, velocities_m_s=[[0.3, -0.1, 0.2]],
                  angular_velocities_rad_s=[[50.0, -20.0, 80.0]])
    sim.run(3)
    before = sim.snapshot()
    new, parents = tetrahedral_fragments(before, [0])
    renumbering = sim.replace_balls([0], new, parents=parents)  # capacity 1 grows to 4
    after = sim.snapshot()
    assert sim.n == 4 and np.array_equal(renumbering.added_ids, [0, 1, 2, 3])
    assert np.array_equal(renumbering.parent_of_added, [0, 0, 0, 0]) and np.array_equal(renumbering.removed_ids, [0])
    m = before["ball_mass"][0]
    assert after["ball_mass"].sum() == pytest.approx(m, rel=1e-12)
    p0 = momentum(before)
    np.testing.assert_allclose(momentum(after), p0, rtol=0, atol=1e-12 * np.abs(p0).max())
    x = before["ball_position"][0]
    com = (after["ball_mass"][:, None] * after["ball_position"]).sum(axis=0) / m
    np.testing.assert_allclose(com, x, rtol=0, atol=1e-12 * R)
    r_f = after["ball_radius"]
    assert np.allclose(r_f, FRAGMENT_RADIUS_RATIO * R, rtol=1e-14)
    assert np.all(np.linalg.norm(after["ball_position"] - x, axis=1) + r_f <= R * (1 + 1e-12))  # inside the parent
    d = np.linalg.norm(after["ball_position"][:, None] - after["ball_position"][None], axis=2)
    assert np.min(d[np.triu_indices(4, 1)]) >= 2 * r_f[0] * (1 - 1e-12)  # touching, not overlapping
    density = after["ball_mass"] / (4 / 3 * math.pi * r_f**3)
    assert density == pytest.approx(np.full(4, 2700.0 / (4 * FRAGMENT_RADIUS_RATIO**3)), rel=1e-12)
    assert kinetic_energy(after) <= kinetic_energy(before)  # a rigid-body split creates no energy
    sim.run(200)  # the fragments fly apart; their contacts conserve momentum
    late = sim.snapshot()
    assert np.all(np.isfinite(late["ball_position"]))
    np.testing.assert_allclose(momentum(late), p0, rtol=0, atol=1e-12 * np.abs(p0).max())


def test_replacing_balls_with_a_fixed_step_refuses_fragments_it_cannot_integrate():
    sim = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY), ball_capacity=4)
    sim.add_balls([[0.0, 0.0, 0.0]], 4e-3, kn=1e5, ks=1e5)
    sim.set_timestep(0.9 * sim.critical_timestep())  # fragments (a quarter of the mass) need half the step
    new, parents = tetrahedral_fragments(sim.snapshot(), [0])
    with pytest.raises(TimestepError, match="balls to add"):
        sim.replace_balls([0], new, parents=parents)
    assert sim.n == 1


# --------------------------------------------------------------------------- one ball between platens
def test_ball_between_platens_breaks_at_the_force_its_strength_gives():
    R, kn = 5e-3, 1e6
    sim = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.7), ball_capacity=1)
    sim.add_wall_body("base", walls.flat_base(0.02, 0.0), kn=1e10, ks=1e10, friction=0.5)
    sim.add_wall_body("top", walls.flat_base(0.02, 2 * R + 2e-5), kn=1e10, ks=1e10, friction=0.5)
    sim.add_balls([[0.0, 0.0, R]], R, kn=kn, ks=kn, friction=0.5)
    sim.set_body_velocity("top", (0.0, 0.0, -0.02))
    # fragments (radius 2.25 mm) would break into pieces below 2 mm: they never crush
    crusher = Crusher(CrushingConfig(sigma0_Pa=1e5, weibull_modulus=3.0, reference_diameter_m=0.01,
                                     check_interval_steps=1, min_fragment_radius_m=2e-3, seed=3))
    squeeze = []  # mean platen force after each step [N]
    for _ in range(3000):
        sim.run(1)
        squeeze.append(0.5 * (sim.body_force("top")[2] - sim.body_force("base")[2]))
        before = sim.snapshot()
        event = crusher.check(sim)
        if event.crushed:
            break
    assert event.crushed == 1 and len(squeeze) > 100  # loaded gradually
    strength = event.strength_Pa[0]
    # q = 2 sqrt(2) F / (pi d^2) for a diametral load: the force the strength gives
    expected = strength * math.pi * (2 * R) ** 2 / (2 * math.sqrt(2))
    assert squeeze[-1] == pytest.approx(expected, rel=0.02)
    assert squeeze[-2] < expected * 1.02  # not broken late
    assert strength == pytest.approx(event.stress_Pa[0], rel=0.02)
    after = sim.snapshot()
    assert sim.n == 4
    assert after["ball_mass"].sum() == pytest.approx(before["ball_mass"].sum(), rel=1e-12)
    p0 = momentum(before)
    np.testing.assert_allclose(momentum(after), p0, rtol=0, atol=1e-12 * max(np.abs(p0).max(), 1e-30))
    x = before["ball_position"][0]
    assert np.all(np.linalg.norm(after["ball_position"] - x, axis=1) + after["ball_radius"] <= R * (1 + 1e-12))
    # the platen goes on down by 2.8 mm (the fragments span 1.53 R = 7.7 mm in z): they carry it,
    # none escapes, none crushes
    sim.set_body_velocity("top", (0.0, 0.0, -0.1))
    crusher.config = replace(crusher.config, check_interval_steps=20)
    carried = 0.0
    for _ in range(int(2.8e-3 / (0.1 * sim.dt)) // 20):
        crusher.run(sim, 20)
        carried = max(carried, sim.body_force("top")[2])
    late = sim.snapshot()
    top_z = sim.body_facets("top")[0, 0, 2]
    assert top_z < 2 * R - 2.7e-3
    pos = late["ball_position"]
    assert np.all(np.isfinite(pos)) and np.all(np.isfinite(late["ball_velocity"]))
    assert np.all((pos[:, 2] > 0.0) & (pos[:, 2] < top_z)) and np.all(np.abs(pos[:, :2]) < 0.02)
    assert carried > 1.0 and sim.n == 4 and crusher.crushed_total == 1


# --------------------------------------------------------------------------- removing balls in a packing
def pressed_packing(n_side=3, steps=2500, capacity=None):
    """n_side^3 balls in a box pressed by a plate: many contacts with shear histories."""
    rng = np.random.default_rng(21)
    g = (np.arange(n_side) - (n_side - 1) / 2) * 6.5e-3
    pos = np.array([[x, y, z] for x in g for y in g for z in np.arange(n_side) * 6.5e-3 + 3.5e-3])
    pos += rng.uniform(-4e-4, 4e-4, pos.shape)
    r = rng.uniform(2.9e-3, 3.2e-3, len(pos))
    sim = Simulation(EngineConfig(), ball_capacity=capacity or len(pos))
    sim.add_wall_body("base", walls.flat_base(0.05, 0.0), kn=1e8, ks=1e8, friction=0.7)
    mould_radius = (n_side - 1) / 2 * 6.5e-3 * math.sqrt(2.0) + 5e-3
    sim.add_wall_body("mould", walls.cylinder_side(mould_radius, -0.001, 0.06, 16), kn=1e8, ks=1e8)
    sim.add_wall_body("plate", walls.disc(0.05, n_side * 6.5e-3 + 3.3e-3), kn=1e8, ks=1e8)
    sim.add_balls(pos, r, kn=1e5, ks=1e5, friction=0.5)
    sim.set_body_velocity("plate", (0.0, 0.0, -0.2))
    sim.run(steps)
    return sim


def test_removing_a_ball_keeps_every_other_contact_history(tmp_path):
    ref = pressed_packing()
    snap0 = ref.snapshot()
    sim = Simulation.from_snapshot(snap0, ref.config)
    ref = Simulation.from_snapshot(snap0, ref.config)  # both continue from the same restore
    pairs = snap0["contact_pairs"]
    victim = int(np.bincount(pairs.ravel(), minlength=sim.n).argmax())
    assert np.sum(np.any(pairs == victim, axis=1)) >= 3
    renumbering = sim.remove_balls([victim])
    new_id = renumbering.new_id_of_old
    assert sim.n == ref.n - 1 and new_id[victim] == -1
    assert np.array_equal(new_id[new_id >= 0], np.arange(sim.n))  # the others keep their order
    # right after the removal: the same histories under the new ids, none of the victim's
    edited = sim.snapshot()
    kept = ~np.any(pairs == victim, axis=1)
    assert np.array_equal(edited["contact_pairs"], new_id[pairs[kept]])
    assert np.array_equal(edited["contact_history"], snap0["contact_history"][kept])
    assert np.array_equal(edited["wall_contact_history"], np.delete(snap0["wall_contact_history"], victim, axis=0))
    # one step later every pair and wall contact of the other balls has the history it has
    # without the removal (a pair's update reads only its two balls), bit for bit
    ref.run(1)
    sim.run(1)
    a, b = ref.snapshot(), sim.snapshot()
    a_pairs = a["contact_pairs"]
    a_kept = ~np.any(a_pairs == victim, axis=1)
    assert np.array_equal(b["contact_pairs"], new_id[a_pairs[a_kept]])
    assert np.array_equal(b["contact_history"], a["contact_history"][a_kept])
    assert np.abs(b["contact_history"]).max() > 0 and np.abs(b["wall_contact_history"]).max() > 0
    assert np.array_equal(b["wall_contact_history"], np.delete(a["wall_contact_history"], victim, axis=0))
    # while the victim's partners feel its force gone
    partners = np.unique(pairs[~kept])
    partners = partners[partners != victim]
    moved = np.delete(a["ball_velocity"], victim, axis=0)[new_id[partners]] - b["ball_velocity"][new_id[partners]]
    assert np.all(np.abs(moved).max(axis=1) > 0)
    # reference positions of an exporter follow the renumbering
    from taichi_cbr.io.export import Exporter

    ex = Exporter(tmp_path, vtk=False)
    ex.set_reference(snap0["ball_position"])
    ex.balls_replaced(renumbering)
    assert np.array_equal(ex.reference, np.delete(snap0["ball_position"], victim, axis=0))


def test_snapshot_restore_after_crushing_continues_bit_for_bit_and_capacity_grows():
    """Crushing beyond the Taichi state's capacity (64 balls) moves the model into a larger
    state; a snapshot after the crushing, restored with a copy of the crusher, continues bit for
    bit (further crushing included)."""
    a = pressed_packing(n_side=4, steps=2500)  # 64 balls: every crushing needs a larger state
    assert a.n == 64 and a.s.ball_capacity == 64
    mass = a.snapshot()["ball_mass"].sum()
    crusher = Crusher(CrushingConfig(sigma0_Pa=1e5, weibull_modulus=3.0, reference_diameter_m=0.01,
                                     check_interval_steps=50, min_fragment_radius_m=1e-3, seed=7))
    crusher.run(a, 100)
    crushed_first = crusher.crushed_total
    assert crushed_first >= 1 and a.n == 64 + 3 * crushed_first
    assert a.s.ball_capacity == 128 and a.buffer_growths >= 1
    snap = a.snapshot()
    copy_of_crusher = copy.deepcopy(crusher)
    crusher.run(a, 600)
    end_a = a.snapshot()
    del a
    gc.collect()  # its state goes back to the pool: the restored model borrows it (no compiling)
    b = Simulation.from_snapshot(snap, EngineConfig())
    copy_of_crusher.run(b, 600)
    end_b = b.snapshot()
    assert copy_of_crusher.crushed_total == crusher.crushed_total > crushed_first
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "ball_radius", "contact_history"):
        assert np.array_equal(end_a[key], end_b[key]), key
    assert np.array_equal(end_a["body_force"], end_b["body_force"])
    assert end_b["ball_mass"].sum() == pytest.approx(mass, rel=1e-12)
    assert np.all(np.isfinite(end_b["ball_position"]))


# --------------------------------------------------------------------------- end to end
def test_cli_run_tiny_with_crushing_counts_the_crushed_balls(tmp_path):
    """``taichi-cbr run --preset tiny --threads 1`` with crushing, in its own process (Taichi's
    thread count is fixed once per process)."""
    import csv
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
           "TI_SKIP_VERSION_CHECK": "ON"}

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "taichi_cbr", "run", *args], env=env, capture_output=True,
                              text=True, timeout=1500)

    out = tmp_path / "run"
    done = cli("--specimen", "single-9.5", "--preset", "tiny", "--seed", "1", "--porosity", "0.55", "--speed", "50",
               "--out", str(out), "--quiet", "--no-snapshots", "--threads", "1", "--export", "tables",
               "--crushing-sigma0", "1e6", "--crushing-weibull-m", "3")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "balls crushed" in done.stdout
    result = json.loads((out / "result.json").read_text())
    crushing = result["penetration"]["crushing"]
    assert result["parameters"]["crushing"]["sigma0_Pa"] == 1e6
    assert crushing["crushed_balls"] >= 1 and crushing["checks"] > crushing["crushing_events"] >= 1
    assert crushing["balls_after"] == crushing["balls_before"] + 3 * crushing["crushed_balls"]
    with open(out / "steps.csv") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert sum(int(row["crushed_balls"]) for row in rows) == crushing["crushed_balls"]
    with open(out / "balls_final.csv") as f:
        assert sum(1 for line in f if line.strip() and not line.startswith("#")) - 1 == crushing["balls_after"]
    assert 0 < crushing["first_crushing_depth_mm"] <= 8.0
    assert float(rows[-1]["depth_mm"]) == pytest.approx(8.0, abs=0.05)  # the last depth, at the new time step
    bad = cli("--crushing-sigma0", "-5", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "sigma0_Pa must be a number in (0, 1e+10] Pa" in bad.stderr
