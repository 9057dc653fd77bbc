"""The stress servo (paper eq. 18-23) on a plate resting on a ball bed."""

import math

import numpy as np
import pytest

from taichi_cbr.lab import walls
from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.simulation import Simulation
from taichi_cbr.lab.placement import place_random_nonoverlapping
from taichi_cbr.engine.servo import ServoConfig, StressServo


def settled_bed(n=150, radius=0.03, seed=2):
    rng = np.random.default_rng(seed)
    r = rng.uniform(2.5e-3, 3.5e-3, n)
    pos = place_random_nonoverlapping(r, cylinder_radius_m=radius, z_min_m=0.0, z_max_m=0.08, rng=rng)
    sim = Simulation(EngineConfig(), ball_capacity=n)
    sim.add_wall_body("base", walls.disc(radius * 1.05, 0.0, 24), kn=1e9, ks=1e9)
    sim.add_wall_body("mould", walls.cylinder_side(radius, -1e-3, 0.12, 24), kn=1e9, ks=1e9)
    sim.add_balls(pos, r, kn=1e6, ks=1e6, friction=0.5, density_kg_m3=2700 * 50)  # mass scaling: quasi-static
    for _ in range(40):
        sim.run(1000)
        if sim.max_speed() < 0.02:
            break
    return sim, radius


def test_servo_plate_converges_to_target_stress_without_oscillating():
    sim, radius = settled_bed()
    top = float(np.max(sim.positions()[:, 2] + sim.radii()))
    sim.add_wall_body("plate", walls.disc(radius - 5e-4, top + 2e-3, 24), kn=1e9, ks=1e9)
    area = math.pi * radius**2
    target = 40e3
    servo = StressServo(sim, "plate", ServoConfig(target_stress_Pa=target, area_m2=area, alpha=0.5,
                                                  tolerance=0.02, max_speed_m_s=0.05, update_interval=5))
    history = []
    for _ in range(4000):
        history.append(servo.run(5).measured_stress_Pa)
    h = np.asarray(history)
    first_contact = int(np.argmax(h > 0))
    assert first_contact > 0  # it approached at max speed first
    tail = h[-200:]
    assert np.all(np.abs(tail - target) <= 0.05 * target)   # converged and stays there
    # the servo stops correcting inside its 2 % tolerance, so the mean may rest anywhere in it (2.1 % off
    # on one trajectory of this bed): a margin of half the tolerance beyond it
    assert abs(tail.mean() - target) <= 0.03 * target
    assert servo.state.held
    assert h.max() < 2.0 * target                          # no blow-up
    assert abs(servo.state.velocity_m_s) < 1e-3             # the plate comes to rest


def test_servo_gain_is_eq_23():
    sim, radius = settled_bed(n=40)
    sim.add_wall_body("plate", walls.disc(radius - 5e-4, 0.1, 12))
    servo = StressServo(sim, "plate", ServoConfig(target_stress_Pa=1e3, area_m2=0.01, alpha=0.4, update_interval=3))
    g = servo.gain(contacts=10, mean_kn=2e6)
    assert g == pytest.approx(0.4 * 0.01 / (2e6 * 10 * sim.dt * 3))
    assert math.isinf(servo.gain(0, 0.0))


@pytest.mark.parametrize("kwargs, message", [
    (dict(alpha=1.0), "alpha"), (dict(area_m2=0.0), "area_m2"), (dict(target_stress_Pa=-1.0), "target_stress_Pa"),
    (dict(tolerance=0.0), "tolerance"), (dict(axis=(0.0, 0.0, 2.0)), "axis"),
])
def test_servo_config_errors(kwargs, message):
    args = dict(target_stress_Pa=1e3, area_m2=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        ServoConfig(**args)


def _plate_on_bed(n=150, gap_m=2e-3):
    """A stress servo on a plate ``gap_m`` above the highest ball of a settled bed."""
    sim, radius = settled_bed(n=n)
    top = float(np.max(sim.positions()[:, 2] + sim.radii()))
    sim.add_wall_body("plate", walls.disc(radius - 5e-4, top + gap_m, 24), kn=1e9, ks=1e9)
    config = ServoConfig(target_stress_Pa=40e3, area_m2=math.pi * radius**2, alpha=0.5, tolerance=0.02,
                         max_speed_m_s=0.05, update_interval=5)
    return sim, StressServo(sim, "plate", config)


def test_kernel_servo_follows_the_host_servo_law():
    """The servo run inside the stepping kernels (contact.servo_law.servo_wall_speed) and the host loop
    (StressServo.update, then the steps) apply the same law: same stress history, from the approach
    until 30 updates after the plate loads the bed beyond a quarter of the target (however many
    steps the approach takes on this machine's packing)."""
    kernel_sim, kernel_servo = _plate_on_bed(gap_m=5e-4)
    host_sim, host_servo = _plate_on_bed(gap_m=5e-4)
    kernel_servo.engage()
    kernel_stress, host_stress = [], []
    loaded_at = None
    while len(kernel_stress) < 400 and (loaded_at is None or len(kernel_stress) < loaded_at + 30):
        kernel_stress.append(kernel_servo.run(100).measured_stress_Pa)
        for _ in range(20):
            host_servo.update()
            host_sim.run(5)
        host_stress.append(host_servo.evaluate().measured_stress_Pa)
        if loaded_at is None and kernel_stress[-1] > 10e3:
            loaded_at = len(kernel_stress)
    assert loaded_at is not None, f"the plate never loaded the bed beyond 10 kPa: {max(kernel_stress):.0f} Pa"
    np.testing.assert_allclose(kernel_stress, host_stress, rtol=1e-6, atol=1.0)


def test_kernel_servo_stops_at_its_travel_limit():
    sim, servo = _plate_on_bed(n=80)
    servo.engage(travel_limit_m=2e-3)  # the plate starts 2 mm above the bed: it must stop at it
    for _ in range(30):
        servo.run(200)
        assert servo.travel() <= 2e-3 + 1e-12
    assert servo.travel() == pytest.approx(2e-3, abs=1e-9)
    assert servo.read().velocity_m_s == 0.0
    servo.release()
    with pytest.raises(RuntimeError, match="no servo"):
        sim.servo_state()


def test_servo_wall_speed_law_is_eq_23_and_clipped():
    from taichi_cbr.contact.testing import eval_servo_wall_speed

    sim, radius = settled_bed(n=20)  # Taichi initialised
    area, alpha, dtu, vmax = 0.01, 0.5, 1e-5, 0.05
    # 10 contacts of 2e6 N/m, 1 kPa below the target: u = alpha A / (sum kn dt) * error
    u = eval_servo_wall_speed(9e3, 10e3, 10.0, 2e7, area, alpha, dtu, vmax)
    assert u == pytest.approx(alpha * area / (2e7 * dtu) * 1e3)
    assert eval_servo_wall_speed(0.0, 10e3, 0.0, 0.0, area, alpha, dtu, vmax) == vmax  # approach
    assert eval_servo_wall_speed(1e9, 10e3, 10.0, 2e7, area, alpha, dtu, vmax) == -vmax  # clipped


def test_kernel_servo_is_the_same_in_the_one_launch_per_step_kernel():
    """The GPU's one-launch-per-step kernel runs the same servo step as the multi-step kernels."""
    runs = []
    for per_step in (False, True):
        sim, servo = _plate_on_bed(n=80)
        sim.one_launch_per_step = per_step
        servo.engage(travel_limit_m=5e-3)
        runs.append([servo.run(1000).measured_stress_Pa for _ in range(10)] + [servo.travel()])
        runs[-1].append(sim.positions())
    assert max(runs[0][:10]) > 0.0  # the plate reached the balls
    assert runs[0][:11] == runs[1][:11]
    assert np.array_equal(runs[0][11], runs[1][11])


def test_kernel_servo_is_kept_through_a_restore_and_a_ball_replacement_unless_its_body_is_gone():
    """A snapshot holds no servo: Simulation.restore keeps the one set, with its state since set
    (particle crushing replaces balls under a servo-driven wall through it), and clears it when the
    snapshot lacks its wall body or with keep_servo=False."""
    sim, servo = _plate_on_bed(n=80)
    servo.engage(travel_limit_m=5e-3)
    servo.run(200)
    before = sim.servo_state()
    sim.restore(sim.snapshot())
    assert sim.servo_state() == before
    sim.replace_balls([0], snapshot=sim.snapshot())  # as Crusher.check replaces the crushed balls
    assert sim.servo_state() == before
    sim.reserve_balls(4 * sim.ball_capacity)  # into a new Taichi state
    assert sim.servo_state() == before
    servo.run(100)
    assert sim.servo_state()["steps"] == before["steps"] + 100  # the kernels still run it

    sim.restore(sim.snapshot(), keep_servo=False)
    with pytest.raises(RuntimeError, match="no servo"):
        sim.servo_state()

    servo.engage(travel_limit_m=5e-3)
    snap = sim.snapshot()
    plate = sim.body_index("plate")
    keep = np.asarray(snap["facet_body"]) != plate
    snap["facet_vertices"], snap["facet_body"] = snap["facet_vertices"][keep], snap["facet_body"][keep]
    snap["body_roles"] = ["" if b == plate else role for b, role in enumerate(snap["body_roles"])]
    sim.restore(snap)
    assert "plate" not in sim.body_roles()
    with pytest.raises(RuntimeError, match="no servo"):
        sim.servo_state()
