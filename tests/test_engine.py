"""Kernel physics of the DEM engine: each test asserts a number that wrong physics would miss."""

import math

import numpy as np
import pytest

from taichi_cbr.lab import walls
from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.simulation import BufferOverflowError, Simulation, TimestepError

RHO = 2700.0
NO_GRAVITY = (0.0, 0.0, 0.0)


def ball_mass(r):
    return RHO * 4.0 / 3.0 * math.pi * r**3


def steps_in_contact(sim, max_steps=20000):
    """Step until a collision of two balls is over; returns the number of steps in contact."""
    steps = 0
    for _ in range(max_steps):
        sim.run(1)
        c = sim.contact_count()
        steps += c
        if steps and c == 0:
            break
    return steps


def two_ball_collision(kn=1e6, damping_ratio=0.0, speed=0.05, r=5e-3):
    cfg = EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0, normal_damping_ratio=damping_ratio, dt_safety=0.05)
    sim = Simulation(cfg, ball_capacity=2)
    gap = 1e-4
    sim.add_balls([[-r - gap, 0, 0], [r + gap, 0, 0]], r, kn=kn, ks=kn, friction=0.5,
                  velocities_m_s=[[speed, 0, 0], [-speed, 0, 0]])
    dt = sim.dt
    steps = steps_in_contact(sim)
    return sim, steps * dt, sim.velocities(), dt


def test_head_on_collision_duration_and_restitution_without_damping():
    kn, r, speed = 1e6, 5e-3, 0.05
    sim, duration, v, dt = two_ball_collision(kn=kn, speed=speed, r=r)
    m_eff = ball_mass(r) / 2.0
    k_pair = kn * kn / (kn + kn)  # series rule, eq. 8
    expected = math.pi * math.sqrt(m_eff / k_pair)
    assert duration == pytest.approx(expected, abs=2 * dt)
    assert abs(v[0, 0]) / speed == pytest.approx(1.0, abs=2e-3)
    assert v[0, 0] == pytest.approx(-v[1, 0], rel=1e-12)


def reference_restitution(beta, steps=200000):
    """Restitution of a linear spring-dashpot that cannot pull (force clipped at 0), by RK4.

    Dimensionless: m = k = 1, approach speed 1; returns the speed when the force vanishes.
    """
    c = 2.0 * beta
    x, v = 0.0, 1.0  # overlap and its rate
    h = 2.0 * math.pi / steps

    def acc(x_, v_):
        return -max(x_ + c * v_, 0.0)

    for _ in range(steps):
        k1x, k1v = v, acc(x, v)
        k2x, k2v = v + 0.5 * h * k1v, acc(x + 0.5 * h * k1x, v + 0.5 * h * k1v)
        k3x, k3v = v + 0.5 * h * k2v, acc(x + 0.5 * h * k2x, v + 0.5 * h * k2v)
        k4x, k4v = v + h * k3v, acc(x + h * k3x, v + h * k3v)
        x += h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if v < 0 and x + c * v <= 0.0:
            return -v
    raise AssertionError("contact did not end")


def test_head_on_collision_restitution_with_viscous_damping():
    beta = 0.2
    _, _, v, _ = two_ball_collision(damping_ratio=beta)
    restitution = abs(v[0, 0]) / 0.05
    # the force is clipped at zero (no tension), so the contact ends a little before the
    # overlap closes and e is above the textbook exp(-pi b / sqrt(1 - b^2)) = 0.527
    assert restitution == pytest.approx(reference_restitution(beta), rel=5e-3)
    assert restitution < math.exp(-math.pi * beta / math.sqrt(1 - beta * beta)) + 0.06


def test_series_stiffness_sets_contact_duration_of_unlike_balls():
    cfg = EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0)
    sim = Simulation(cfg, ball_capacity=2)
    r = 5e-3
    sim.add_balls([[-r - 1e-4, 0, 0]], r, kn=1e6, ks=1e6, friction=0.3, velocities_m_s=[[0.05, 0, 0]])
    sim.add_balls([[r + 1e-4, 0, 0]], r, kn=3e6, ks=3e6, friction=0.8, velocities_m_s=[[-0.05, 0, 0]])
    steps = steps_in_contact(sim)
    k = 1e6 * 3e6 / 4e6
    assert steps * sim.dt == pytest.approx(math.pi * math.sqrt(ball_mass(r) / 2 / k), abs=2 * sim.dt)


def test_pair_rule_functions():
    Simulation(EngineConfig(), ball_capacity=1)  # initialises Taichi
    from taichi_cbr.contact.testing import eval_pair_rules

    out = eval_pair_rules(2e7, 0.5e7, 0.5, 0.7)
    assert out[0] == pytest.approx(2e7 * 0.5e7 / 2.5e7)
    assert out[1] == 0.5


def test_linear_slip_contact_law_caps_shear_at_coulomb_limit():
    Simulation(EngineConfig(), ball_capacity=1)
    from taichi_cbr.contact.testing import eval_linear_slip_contact

    n = [0.0, 0.0, 1.0]
    # sticking: the shear spring grows by ks * vt * dt
    out = eval_linear_slip_contact(1e-4, n, [1e-3, 0.0, 0.0], 1e6, 2e6, 0.5, 0.0, [0.0, 0.0, 0.0], 1e-3)
    assert out[0, 2] == pytest.approx(-100.0)  # normal force on i: -kn * overlap * n
    assert out[1, 0] == pytest.approx(2e6 * 1e-3 * 1e-3)
    # sliding: capped at mu * Fn = 50 N
    out = eval_linear_slip_contact(1e-4, n, [1.0, 0.0, 0.0], 1e6, 2e6, 0.5, 0.0, [0.0, 0.0, 0.0], 1e-3)
    assert out[1, 0] == pytest.approx(50.0)
    # history in an old tangent plane is rotated into the new one, keeping its magnitude
    out = eval_linear_slip_contact(1e-4, n, [0.0, 0.0, 0.0], 1e6, 2e6, 0.5, 0.0, [3.0, 0.0, 4.0], 1e-3)
    assert out[1, 0] == pytest.approx(5.0)
    assert out[1, 2] == pytest.approx(0.0, abs=1e-12)


def test_closest_point_regions_of_a_triangle():
    Simulation(EngineConfig(), ball_capacity=1)
    from taichi_cbr.contact.testing import eval_closest_point

    a, b, c = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    assert np.allclose(eval_closest_point([0.2, 0.2, 1.0], a, b, c).to_numpy(), [0.2, 0.2, 0.0])  # face
    assert np.allclose(eval_closest_point([0.5, -1.0, 0.3], a, b, c).to_numpy(), [0.5, 0.0, 0.0])  # edge ab
    assert np.allclose(eval_closest_point([1.0, 1.0, 0.0], a, b, c).to_numpy(), [0.5, 0.5, 0.0])  # edge bc
    assert np.allclose(eval_closest_point([-1.0, -1.0, 2.0], a, b, c).to_numpy(), [0.0, 0.0, 0.0])  # vertex a
    assert np.allclose(eval_closest_point([2.0, -0.5, 0.0], a, b, c).to_numpy(), [1.0, 0.0, 0.0])  # vertex b


def rest_on(facets, x, y, r=5e-3, kn=1e6, steps=30000):
    sim = Simulation(EngineConfig(local_damping=0.7), ball_capacity=1)
    sim.add_wall_body("base", facets, kn=1e12, ks=1e12, friction=0.7)
    sim.add_balls([[x, y, r + 1e-4]], r, kn=kn, ks=kn, friction=0.5)
    sim.run(steps)
    return sim


@pytest.mark.parametrize("where", ["face", "edge", "vertex"])
def test_ball_resting_on_facet_face_edge_and_vertex(where):
    r, kn = 5e-3, 1e6
    if where == "face":
        facets = walls.flat_base(0.05)
        x, y = 0.01, -0.02
    elif where == "edge":
        facets = walls.flat_base(0.05)  # two triangles sharing the diagonal edge y = x
        x, y = 0.01, 0.01
    else:  # apex of a four-sided pyramid: four facets share the vertex under the ball
        h, s = 0.01, 0.03
        apex = [0.0, 0.0, 0.0]
        base = [[s, s, -h], [-s, s, -h], [-s, -s, -h], [s, -s, -h]]
        facets = np.array([[apex, base[i], base[(i + 1) % 4]] for i in range(4)])
        x, y = 0.0, 0.0
    sim = rest_on(facets, x, y, r, kn)
    m = ball_mass(r)
    k = kn * 1e12 / (kn + 1e12)
    overlap = m * 9.81 / k
    z = sim.positions()[0, 2]
    assert r - z == pytest.approx(overlap, rel=1e-3)  # one contact with the body, not two or four
    load = sim.body_load("base")
    assert load.contacts == 1
    assert load.force_N[2] == pytest.approx(-m * 9.81, rel=1e-4)
    assert abs(sim.positions()[0, 0] - x) < 1e-6


def incline(theta_deg, mu, block_rotation, steps=4000):
    theta = math.radians(theta_deg)
    cfg = EngineConfig(gravity_m_s2=(9.81 * math.sin(theta), 0.0, -9.81 * math.cos(theta)), local_damping=0.0)
    sim = Simulation(cfg, ball_capacity=1)
    # a horizontal plane with gravity tilted by theta is the same as an incline
    sim.add_wall_body("base", walls.flat_base(1.0), kn=1e12, ks=1e12, friction=mu)
    r, kn = 5e-3, 1e6
    m = ball_mass(r)
    z0 = r - m * 9.81 * math.cos(theta) / kn
    inertia = 1e6 if block_rotation else None
    sim.add_balls([[0, 0, z0]], r, kn=kn, ks=kn, friction=mu, inertia_kg_m2=inertia)
    sim.run(steps)
    t0, x0 = sim.time_s, sim.positions()[0, 0]
    sim.run(steps)
    t1, x1 = sim.time_s, sim.positions()[0, 0]
    sim.run(steps)
    t2, x2 = sim.time_s, sim.positions()[0, 0]
    # acceleration from three equally spaced positions
    dt = t1 - t0
    accel = (x2 - 2 * x1 + x0) / dt**2
    return accel, x2


def test_block_on_incline_sticks_below_tan_theta_equal_mu():
    accel, x = incline(20.0, 0.5, block_rotation=True)  # tan 20 = 0.36 < 0.5
    assert abs(x) < 1e-5
    assert abs(accel) < 0.01


def test_block_on_incline_slides_above_with_coulomb_acceleration():
    theta, mu = 35.0, 0.5  # tan 35 = 0.70 > 0.5
    accel, _ = incline(theta, mu, block_rotation=True)
    t = math.radians(theta)
    assert accel == pytest.approx(9.81 * (math.sin(t) - mu * math.cos(t)), rel=0.01)


def test_free_sphere_rolls_without_slip_at_five_sevenths_g_sin_theta():
    theta = 20.0
    accel, _ = incline(theta, 0.5, block_rotation=False)
    assert accel == pytest.approx(5.0 / 7.0 * 9.81 * math.sin(math.radians(theta)), rel=0.01)


def random_cloud(n, seed, box=0.04, r_range=(1e-3, 4e-3), overlap_scale=0.0):
    rng = np.random.default_rng(seed)
    r = rng.uniform(*r_range, n)
    pos = rng.uniform(-box, box, (n, 3))
    return pos, r


def brute_force_pairs(pos, r, extra):
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
    cut = r[:, None] + r[None, :] + extra
    i, j = np.nonzero(np.triu(d < cut, k=1))
    return np.stack([i, j], axis=1)


def test_neighbour_search_equals_brute_force_on_mixed_radii():
    pos, r = random_cloud(400, seed=3)
    sim = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY), ball_capacity=400)
    sim.add_balls(pos, r, kn=1e6, ks=1e6)
    pairs = sim.neighbour_pairs()
    expected = brute_force_pairs(pos, r, sim.skin_m)
    assert len(expected) > 100
    assert np.array_equal(pairs, expected)


def test_contacts_stay_complete_between_rebuilds():
    pos, r = random_cloud(300, seed=4, box=0.03)
    rng = np.random.default_rng(5)
    sim = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0), ball_capacity=300)
    sim.add_balls(pos, r, kn=1e5, ks=1e5, velocities_m_s=rng.normal(0, 0.3, (300, 3)))
    for _ in range(3):
        sim.run(150)
        sim.run(1)  # contact_count refers to the positions the last step started from
        snap_pos, rad = sim.positions(), sim.radii()
        before = sim.snapshot()
        touching = brute_force_pairs(before["ball_position"] - before["ball_velocity"] * sim.dt, rad, 0.0)
        assert sim.ball_ball_contacts() == len(touching)
        del snap_pos
    assert sim.rebuild_count > 2


def test_momentum_conserved_in_a_wall_free_cloud():
    from taichi_cbr.lab.placement import place_random_nonoverlapping

    n = 200
    rng = np.random.default_rng(8)
    r = rng.uniform(2e-3, 3e-3, n)
    pos = place_random_nonoverlapping(r, cylinder_radius_m=0.03, z_min_m=-0.03, z_max_m=0.03, rng=rng)
    vel = -pos * 25.0 + rng.normal(0, 0.02, (n, 3))  # converging: many collisions
    omega = rng.normal(0, 5.0, (n, 3))
    sim = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0), ball_capacity=n)
    sim.add_balls(pos, r, kn=1e5, ks=1e5, friction=0.5, velocities_m_s=vel, angular_velocities_rad_s=omega)

    def momenta(s):
        m = s["ball_mass"][:, None]
        p = (m * s["ball_velocity"]).sum(axis=0)
        # positions at the half step, to match the mid-step velocities of central differences
        x = s["ball_position"] - 0.5 * sim.dt * s["ball_velocity"]
        L = (np.cross(x, m * s["ball_velocity"]) + s["ball_inertia"][:, None] * s["ball_angular_velocity"]).sum(axis=0)
        return p, L

    p0, L0 = momenta(sim.snapshot())
    contacts = []
    sim.run(4000, callback=lambda s: contacts.append(s.contact_count()), callback_interval=100)
    assert sim.rebuild_count > 1
    assert max(contacts) > 15
    assert sim.max_speed() < 2.0  # no blow-up
    p1, L1 = momenta(sim.snapshot())
    scale_p = np.sum(ball_mass(r)[:, None] * np.abs(vel))
    assert np.max(np.abs(p1 - p0)) / scale_p < 1e-12
    scale_L = np.sum(np.abs(np.cross(pos, ball_mass(r)[:, None] * vel)))
    assert np.max(np.abs(L1 - L0)) / scale_L < 1e-6


def test_timestep_guard_refuses_unstable_step():
    sim = Simulation(EngineConfig(dt_s=1e-3), ball_capacity=1)
    with pytest.raises(TimestepError, match="above the stable limit"):
        sim.add_balls([[0, 0, 0]], 5e-3, kn=1e7, ks=1e7)
    sim2 = Simulation(EngineConfig(), ball_capacity=1)
    sim2.add_balls([[0, 0, 0]], 5e-3, kn=1e7, ks=1e7)
    crit = sim2.critical_timestep()
    m = ball_mass(5e-3)
    assert crit == pytest.approx(math.sqrt(0.4 * m / 1e7))  # rotational spring is the stiffer one
    assert sim2.dt == pytest.approx(0.3 * crit)
    with pytest.raises(TimestepError):
        sim2.set_timestep(1.01 * crit)
    sim2.set_timestep(0.99 * crit)


def test_overflow_guard_raises_or_grows_without_losing_contacts():
    pos, r = random_cloud(300, seed=11, box=0.012)
    assert len(brute_force_pairs(pos, r, 0.0)) * 2 > 1024  # more than the smallest pair buffer
    small = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, neighbours_per_ball=1, grow_buffers=False),
                       ball_capacity=300)
    small.add_balls(pos, r, kn=1e5, ks=1e5)
    with pytest.raises(BufferOverflowError, match="neighbour pairs"):
        small.run(1)
    grown = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, neighbours_per_ball=1), ball_capacity=300)
    grown.add_balls(pos, r, kn=1e5, ks=1e5)
    grown.run(50)
    roomy = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY, neighbours_per_ball=64), ball_capacity=300)
    roomy.add_balls(pos, r, kn=1e5, ks=1e5)
    roomy.run(50)
    assert grown.buffer_growths >= 1
    assert np.array_equal(grown.positions(), roomy.positions())
    with pytest.raises(BufferOverflowError, match="ball capacity"):
        roomy.add_balls([[1, 1, 1]], 1e-3)


def test_reserve_balls_makes_room_and_keeps_the_run():
    """reserve_balls grows a full simulation into a larger state; the balls and their contacts
    go on as in a simulation created with the room (same trajectory to the last bit)."""
    pos, r = random_cloud(40, seed=3, box=0.01)
    full = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY), ball_capacity=40)
    roomy = Simulation(EngineConfig(gravity_m_s2=NO_GRAVITY), ball_capacity=200)
    for sim in (full, roomy):
        sim.add_balls(pos, r, kn=1e5, ks=1e5)
        sim.run(20)
    full.reserve_balls(150)
    assert full.s.ball_capacity >= 150 and full.buffer_growths == 1
    full.reserve_balls(100)  # room already: nothing changes
    assert full.buffer_growths == 1
    more = pos[:5] + np.array([0.0, 0.0, 0.05])
    for sim in (full, roomy):
        sim.add_balls(more, r[:5], kn=1e5, ks=1e5)
        sim.run(20)
    assert full.n == 45 and np.array_equal(full.positions(), roomy.positions())


def test_wall_lists_grow_during_a_rebuild_without_changing_the_run():
    """A mould of many facets in a model with small buffers: the facet-by-cell and candidate
    lists outgrow them at the first rebuild, after the neighbour list is made; the run must be
    the same as with roomy buffers (nothing written earlier in the rebuild is lost)."""
    rng = np.random.default_rng(5)
    angle = np.arange(8) * np.pi / 4
    ring = np.column_stack([0.0119 * np.cos(angle), 0.0119 * np.sin(angle)])  # 0.3 mm from the mould
    r = np.full(17, 3.2e-3) - rng.uniform(0.0, 2e-4, 17)
    # a ring on the base, a ball in the middle, a second ring resting on the first (touching
    # from the first step, so a pair list lost in the rebuild would change the forces at once)
    z_top = 3.3e-3 + r[:8] + r[9:] - 2e-5
    pos = np.vstack([np.column_stack([ring, np.full(8, 3.3e-3)]), [[0.0, 0.0, 3.3e-3]], np.column_stack([ring, z_top])])

    def run(capacity):
        sim = Simulation(EngineConfig(), ball_capacity=capacity)
        sim.add_wall_body("base", walls.disc(0.02, 0.0, 128), kn=1e10, ks=1e10, friction=0.7)
        sim.add_wall_body("mould", walls.cylinder_side(0.0155, -0.001, 0.03, 128), kn=1e10, ks=1e10, friction=0.7)
        sim.add_balls(pos, r, kn=1e6, ks=1e6, friction=0.5)
        sim.run(8000)
        return sim

    small, roomy = run(len(pos)), run(4096)
    assert small.buffer_growths >= 1 and roomy.buffer_growths == 0
    assert small.body_load("base").contacts > 0
    assert np.array_equal(small.positions(), roomy.positions())


def test_snapshot_restore_gives_identical_continuation():
    rng = np.random.default_rng(21)
    g = np.arange(6) * 6.5e-3 - 16e-3
    pos = np.array([[x, y, z] for x in g for y in g for z in np.arange(7) * 6.5e-3 + 3.5e-3])
    pos += rng.uniform(-4e-4, 4e-4, pos.shape)
    n = len(pos)
    r = rng.uniform(2.6e-3, 3.2e-3, n)
    cfg = EngineConfig()
    a = Simulation(cfg, ball_capacity=n)
    a.add_wall_body("base", walls.flat_base(0.05, 0.0), kn=1e8, ks=1e8, friction=0.7)
    a.add_wall_body("plate", walls.disc(0.05, 0.052), kn=1e8, ks=1e8)
    a.add_balls(pos, r, kn=1e5, ks=1e5, friction=0.5)
    a.set_body_velocity("plate", (0.0, 0.0, -0.3))
    a.run(6000)
    snap = a.snapshot()
    assert len(snap["contact_pairs"]) > 50  # the history being carried is not trivial
    assert np.abs(snap["contact_shear_force"]).max() > 0
    a.run(1500)
    b = Simulation.from_snapshot(snap, cfg)
    b.run(1500)
    assert a.rebuild_count > 1 and b.time_s == a.time_s
    assert np.array_equal(a.positions(), b.positions())
    assert np.array_equal(a.snapshot()["ball_angular_velocity"], b.snapshot()["ball_angular_velocity"])
    assert np.array_equal(a.body_force("plate"), b.body_force("plate"))
    assert a.body_force("plate")[2] > 0


def test_adaptive_skin_shrinks_on_a_resting_packing_without_changing_the_run():
    """Lists that live twice list_life_steps halve the skin; the trajectory stays the same bit for bit."""
    rng = np.random.default_rng(5)
    g = np.arange(5) * 6.5e-3 - 13e-3
    pos = np.array([[x, y, z] for x in g for y in g for z in np.arange(5) * 6.5e-3 + 3.5e-3])
    pos += rng.uniform(-4e-4, 4e-4, pos.shape)
    r = rng.uniform(2.6e-3, 3.2e-3, len(pos))
    runs = {}
    for adaptive in (True, False):
        sim = Simulation(EngineConfig(adaptive_skin=adaptive, list_life_steps=50), ball_capacity=len(pos))
        sim.add_wall_body("base", walls.flat_base(0.05, 0.0), kn=1e8, ks=1e8, friction=0.7)
        sim.add_wall_body("mould", walls.cylinder_side(0.03, -0.001, 0.05, 32), kn=1e8, ks=1e8, friction=0.7)
        sim.add_balls(pos, r, kn=1e5, ks=1e5, friction=0.5)
        sim.run(6000)  # falling, then settling: the lists live longer and longer
        runs[adaptive] = sim
    a, b = runs[True], runs[False]
    assert np.array_equal(a.positions(), b.positions())
    assert np.array_equal(a.snapshot()["ball_angular_velocity"], b.snapshot()["ball_angular_velocity"])
    assert np.array_equal(a.body_force("base"), b.body_force("base"))
    assert np.array_equal(a.body_force("mould"), b.body_force("mould"))
    assert math.isclose(b.skin_m, 0.3 * r.min())
    assert a.skin_m < 0.5 * b.skin_m and a.rebuild_count > b.rebuild_count
    assert len(a.neighbour_pairs()) < len(b.neighbour_pairs())


def test_adaptive_skin_grows_back_for_short_lived_lists_up_to_skin_fraction():
    from taichi_cbr.engine.simulation import adapted_skin_fraction

    def adapt(fraction, lived):  # skin_fraction 0.3, a wanted life of 400 steps
        return adapted_skin_fraction(fraction, lived, 400, 0.3)

    f = adapt(0.05, 100)  # stale after a quarter of the wanted life: 2x larger (the most per rebuild)
    assert math.isclose(f, 0.1)
    f = adapt(f, 150)  # 400 / 150 = 2.67, limited to 2x
    assert math.isclose(f, 0.2)
    f = adapt(f, 100)
    assert math.isclose(f, 0.3)  # never above skin_fraction
    f = adapt(f, 300)  # within half to twice the wanted life: unchanged
    assert math.isclose(f, 0.3)
    f = adapt(f, 800)
    assert math.isclose(f, 0.15)
    with pytest.raises(ValueError, match="list_life_steps"):
        EngineConfig(list_life_steps=5)


def test_wanted_list_life_makes_rebuilds_three_percent_of_the_time():
    from taichi_cbr.engine.simulation import wanted_list_life

    assert wanted_list_life([], []) == 400  # nothing measured yet
    rebuilds = [2.0, 0.003, 0.003]  # the first rebuild compiled the kernels
    steps = [0.5, 1e-4, 1e-4]
    assert wanted_list_life(rebuilds, steps) == 1000  # 0.003 s / (0.03 x 1e-4 s)
    assert wanted_list_life(rebuilds, [1e-4, 1e-4, 1e-9, 1e-9, 1e-9]) == 20000  # bounded
    assert wanted_list_life(rebuilds, steps, fixed=50) == 50


@pytest.mark.parametrize("kwargs, message", [
    (dict(radii_m=-1e-3), "radius_m must be > 0"),
    (dict(kn=0.0), "kn"),
    (dict(ks=0.0), "ks"),
    (dict(friction=-0.1), "friction must be >= 0"),
    (dict(density_kg_m3=0.0), "density_kg_m3 must be > 0"),
])
def test_bad_ball_input_names_the_value(kwargs, message):
    sim = Simulation(EngineConfig(), ball_capacity=2)
    args = dict(positions_m=[[0, 0, 0.1]], radii_m=2e-3)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        sim.add_balls(**args)


def test_bad_wall_input_and_ball_overlapping_a_wall():
    sim = Simulation(EngineConfig(), ball_capacity=2)
    with pytest.raises(ValueError, match="zero area"):
        sim.add_wall_body("base", np.array([[[0, 0, 0], [1, 0, 0], [2, 0, 0]]], dtype=float))
    with pytest.raises(ValueError, match="kn of wall body"):
        sim.add_wall_body("base", walls.flat_base(0.1), kn=0.0)
    sim.add_wall_body("base", walls.flat_base(0.1))
    with pytest.raises(ValueError, match="overlapping a wall facet"):
        sim.add_balls([[0.0, 0.0, 1e-3]], 2e-3)
    with pytest.raises(ValueError, match="must be in"):
        EngineConfig(local_damping=1.5)


def test_set_ball_parameters_changes_the_contact_stiffness():
    cfg = EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0, dt_safety=0.05)
    sim = Simulation(cfg, ball_capacity=2)
    r = 5e-3
    sim.add_balls([[-r - 1e-4, 0, 0], [r + 1e-4, 0, 0]], r, kn=1e6, ks=1e6,
                  velocities_m_s=[[0.05, 0, 0], [-0.05, 0, 0]])
    sim.set_ball_parameters(kn=4e6, ks=4e6)
    sim.set_timestep(0.05 * sim.critical_timestep())
    steps = steps_in_contact(sim)
    assert steps * sim.dt == pytest.approx(math.pi * math.sqrt(ball_mass(r) / 2 / 2e6), abs=2 * sim.dt)
    with pytest.raises(ValueError, match="kn"):
        sim.set_ball_parameters(kn=0.0)


def test_serial_team_and_per_step_kernels_give_identical_trajectories():
    """One thread (many steps per launch), a team of all threads (many steps per launch) and
    the GPU's one-launch-per-step kernel run the same laws in the same summation order: their
    trajectories agree bit for bit."""
    rng = np.random.default_rng(31)
    g = np.arange(5) * 6.5e-3 - 13e-3
    pos = np.array([[x, y, z] for x in g for y in g for z in np.arange(5) * 6.5e-3 + 3.5e-3])
    pos += rng.uniform(-4e-4, 4e-4, pos.shape)
    r = rng.uniform(2.4e-3, 2.8e-3, len(pos))  # no overlap at the start
    sims = []
    for threshold, per_step in ((10**9, False), (0, False), (0, True)):
        sim = Simulation(EngineConfig(parallel_threshold=threshold), ball_capacity=len(pos))
        sim.one_launch_per_step = per_step
        sim.add_wall_body("base", walls.flat_base(0.05, 0.0), kn=1e8, ks=1e8)
        sim.add_wall_body("plate", walls.disc(0.04, 0.034), kn=1e8, ks=1e8, velocity_m_s=(0.0, 0.0, -0.3))
        sim.add_balls(pos, r, kn=1e5, ks=1e5, friction=0.5)
        sim.run(4000, callback=lambda s: None, callback_interval=333)  # launches end at odd steps too
        sims.append(sim)
    serial, parallel, per_step = sims
    assert serial.rebuild_count > 1 and serial.contact_count() > 50
    assert np.array_equal(serial.positions(), parallel.positions())
    assert np.array_equal(serial.positions(), per_step.positions())
    assert np.array_equal(serial.body_force("plate"), per_step.body_force("plate"))
    assert np.array_equal(serial.body_force("plate"), parallel.body_force("plate"))


def test_team_that_cannot_start_together_changes_nothing():
    """A stepping team larger than Taichi's thread pool cannot run all at once: the kernel
    notices it before touching the state and reports -1 (the engine then steps on one thread)."""
    import os

    from taichi_cbr.engine.constants import RECORD_SLOTS
    from taichi_cbr.engine.runtime import runtime_info

    rng = np.random.default_rng(5)
    pos = np.column_stack([rng.uniform(-0.02, 0.02, 40), rng.uniform(-0.02, 0.02, 40), np.arange(40) * 6e-3 + 3e-3])
    sim = Simulation(EngineConfig(), ball_capacity=len(pos))
    sim.add_wall_body("base", walls.flat_base(0.05, 0.0), kn=1e8, ks=1e8)
    sim.add_balls(pos, 2.5e-3, kn=1e5, ks=1e5)
    sim.run(5)
    before = sim.snapshot()
    threads = runtime_info().threads or os.cpu_count()
    s = sim.s
    done = s.step_team(sim.lb, sim.n, sim._nf, 0, threads + 1, 100, sim.skin_m, 0.0, 0.0, sim._n_wall,
                       [-1] * RECORD_SLOTS, np.zeros((1, RECORD_SLOTS, 5)), 0)
    assert done == -1
    assert np.array_equal(sim.positions(), before["ball_position"])
    assert np.array_equal(sim.velocities(), before["ball_velocity"])


def test_recorded_wall_loads_equal_the_loads_read_after_each_step():
    """run_recording returns, for every step, exactly the load body_load gives after that step."""
    rng = np.random.default_rng(8)
    pos = np.column_stack([rng.uniform(-0.02, 0.02, 300), rng.uniform(-0.02, 0.02, 300), rng.uniform(0.004, 0.016, 300)])
    keep = [0]
    for k in range(1, len(pos)):  # drop overlapping balls
        if np.min(np.linalg.norm(pos[keep] - pos[k], axis=1)) > 5.2e-3:
            keep.append(k)
    pos = pos[keep]
    runs = []
    for recorded in (True, False):
        sim = Simulation(EngineConfig(parallel_threshold=50), ball_capacity=len(pos))
        sim.add_wall_body("base", walls.flat_base(0.05, 0.0), kn=1e8, ks=1e8)
        sim.add_wall_body("plate", walls.disc(0.03, 0.02), kn=1e8, ks=1e8, velocity_m_s=(0.0, 0.0, -0.1))
        sim.add_balls(pos, 2.5e-3, kn=1e5, ks=1e5)
        sim.run(9000)
        if recorded:
            loads = sim.run_recording(200, "plate", "base")
        else:
            loads = np.zeros((200, 2, 5))
            for k in range(200):
                sim.run(1)
                for slot, role in enumerate(("plate", "base")):
                    load = sim.body_load(role)
                    loads[k, slot] = [*load.force_N, load.contacts, load.mean_kn_N_per_m * load.contacts]
        runs.append(loads)
    assert runs[0][:, 0, 3].max() > 0 and runs[0][:, 1, 3].max() > 0  # both bodies touch balls
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-12, atol=0)
