"""Contact models (taichi_cbr.contact) against analytic results, each through a kernel."""

import math

import numpy as np
import pytest

from taichi_cbr.contact import HertzParameters, RollingParameters, make_model
from taichi_cbr.contact.testing import eval_model_contact
from taichi_cbr.engine import EngineConfig, Simulation
from taichi_cbr.lab import walls

RHO = 2700.0
NO_GRAVITY = (0.0, 0.0, 0.0)


def ball_mass(r):
    return RHO * 4.0 / 3.0 * math.pi * r**3


# --------------------------------------------------------------------------- Hertz-Mindlin
def test_hertz_static_compression_follows_hertz_law():
    """Fn = 4/3 E* sqrt(R*) delta^1.5 and k_n = 2 E* sqrt(R* delta), ball-ball and ball-wall."""
    Simulation(ball_capacity=1)  # Taichi initialised
    p = HertzParameters(shear_modulus_Pa=1e9, poisson_ratio=0.2, wall_shear_modulus_Pa=8e10, wall_poisson_ratio=0.3)
    model = make_model("hertz", p)
    e = 2 * 1e9 * 1.2
    e_bb = 1.0 / (2 * (1 - 0.2**2) / e)
    e_w = 2 * 8e10 * 1.3
    e_bw = 1.0 / ((1 - 0.2**2) / e + (1 - 0.3**2) / e_w)
    for wall, e_star, r_eff in ((False, e_bb, 2.5e-3), (True, e_bw, 5e-3)):
        for delta in (1e-7, 1e-6, 1e-5):
            f, couple, fn, k, _ = eval_model_contact(model, overlap=delta, normal=(0.0, 0.0, 1.0), r_eff=r_eff,
                                                     wall=wall)
            expected = 4.0 / 3.0 * e_star * math.sqrt(r_eff) * delta**1.5
            assert fn == pytest.approx(expected, rel=1e-12)
            assert f[2] == pytest.approx(-expected, rel=1e-12) and abs(f[0]) == 0.0
            assert k == pytest.approx(2 * e_star * math.sqrt(r_eff * delta), rel=1e-12)
            assert np.all(couple == 0.0)


def test_hertz_tangential_stiffness_and_coulomb_limit():
    Simulation(ball_capacity=1)
    p = HertzParameters()
    model = make_model("hertz", p)
    _, g_bb = p.effective_moduli(False)
    delta, r_eff, dt = 1e-6, 2e-3, 1e-6
    # a slow tangential slide: Fs = k_t v dt with k_t = 8 G* sqrt(R* delta)
    f, _, fn, _, h = eval_model_contact(model, overlap=delta, normal=(0, 0, 1), vrel=(1e-3, 0, 0), r_eff=r_eff,
                                        mu=10.0, dt=dt)
    assert h[0] == pytest.approx(8 * g_bb * math.sqrt(r_eff * delta) * 1e-3 * dt, rel=1e-12)
    # a fast one slips at mu Fn
    f, _, fn, _, h = eval_model_contact(model, overlap=delta, normal=(0, 0, 1), vrel=(10.0, 0, 0), r_eff=r_eff,
                                        mu=0.5, dt=dt)
    assert h[0] == pytest.approx(0.5 * fn, rel=1e-12)


def test_hertz_collision_time_matches_the_analytic_duration():
    """t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5) for a head-on collision without damping (within 2 %)."""
    r, speed = 5e-3, 0.2
    p = HertzParameters(shear_modulus_Pa=1e8, poisson_ratio=0.25)
    cfg = EngineConfig(gravity_m_s2=NO_GRAVITY, local_damping=0.0, contact_model="hertz", contact_parameters=p,
                       dt_safety=0.05)
    sim = Simulation(cfg, ball_capacity=2)
    sim.add_balls([[-r - 1e-5, 0, 0], [r + 1e-5, 0, 0]], r, friction=0.5,
                  velocities_m_s=[[speed / 2, 0, 0], [-speed / 2, 0, 0]])
    dt = sim.dt
    steps = 0
    for _ in range(100000):
        sim.run(1)
        c = sim.contact_count()
        steps += c
        if steps and c == 0:
            break
    e_star, _ = p.effective_moduli(False)
    m_star = ball_mass(r) / 2
    r_star = r / 2
    t_c = 2.87 * (m_star**2 / (r_star * e_star**2 * speed)) ** 0.2
    assert steps > 100  # the step resolves the collision
    assert steps * dt == pytest.approx(t_c, rel=0.02)
    v = sim.velocities()
    assert v[0, 0] == pytest.approx(-speed / 2, rel=2e-3)  # elastic: it bounces back


def test_hertz_time_step_comes_from_the_reference_overlap():
    p = HertzParameters(reference_overlap_ratio=0.01)
    sim = Simulation(EngineConfig(contact_model="hertz", contact_parameters=p), ball_capacity=1)
    r = 4e-3
    sim.add_balls([[0, 0, 0]], r)
    e_bw, g_bw = p.effective_moduli(True)
    k = 2 * e_bw * math.sqrt(r * 0.01 * r)
    m = ball_mass(r)
    t_rot = math.sqrt(0.4 * m * r * r / (8 * g_bw * math.sqrt(r * 0.01 * r) * r * r))
    assert sim.critical_timestep() == pytest.approx(min(math.sqrt(m / k), t_rot), rel=1e-12)


# --------------------------------------------------------------------------- rolling resistance
def ball_on_floor(model_params, gravity, *, omega=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), r=5e-3, friction=0.9,
                  local_damping=0.0):
    cfg = EngineConfig(gravity_m_s2=gravity, local_damping=local_damping, contact_model="rolling",
                       contact_parameters=model_params, dt_safety=0.2)
    sim = Simulation(cfg, ball_capacity=1)
    sim.add_wall_body("floor", walls.flat_base(0.5, 0.0), kn=1e10, ks=1e10, friction=friction)
    m = ball_mass(r)
    # resting overlap under the normal gravity component (ball kn 1e6 in series with the wall)
    k = 1e6 * 1e10 / (1e6 + 1e10)
    sim.add_balls([[0.0, 0.0, r - m * abs(gravity[2]) / k]], r, kn=1e6, ks=1e6, friction=friction,
                  velocities_m_s=[velocity], angular_velocities_rad_s=[omega])
    return sim


@pytest.mark.parametrize("angle_deg, rolls", [(8.0, False), (14.0, True)])
def test_ball_on_an_incline_rests_below_the_rolling_friction_slope(angle_deg, rolls):
    """On a slope tan(theta) < mu_r the limiting moment mu_r r Fn holds the ball; above it rolls."""
    mu_r = 0.2  # critical slope atan(0.2) = 11.3 degrees
    a = math.radians(angle_deg)
    g = (9.81 * math.sin(a), 0.0, -9.81 * math.cos(a))
    sim = ball_on_floor(RollingParameters(rolling_friction=mu_r), g, local_damping=0.3)
    x0 = sim.positions()[0, 0]
    sim.run(int(0.3 / sim.dt))
    moved = sim.positions()[0, 0] - x0
    if rolls:
        # rolling without slip under the net moment: a = g (sin - mu_r cos) / 1.4 before damping
        assert moved > 5e-3
        spin = sim.snapshot()["ball_angular_velocity"][0, 1]
        assert spin * 5e-3 == pytest.approx(sim.velocities()[0, 0], rel=0.02)  # rolls, does not slide
    else:
        assert abs(moved) < 1e-5  # only the elastic rolling spring gives


def test_linear_spheres_roll_down_any_slope():
    """Without rolling resistance (mu_r = 0) the same ball rolls down the 8 degree slope."""
    a = math.radians(8.0)
    g = (9.81 * math.sin(a), 0.0, -9.81 * math.cos(a))
    sim = ball_on_floor(RollingParameters(rolling_friction=0.0), g, local_damping=0.3)
    x0 = sim.positions()[0, 0]
    sim.run(int(0.3 / sim.dt))
    assert sim.positions()[0, 0] - x0 > 5e-3


def test_ball_launched_rolling_stops_where_the_limiting_moment_predicts():
    """Pure rolling at v0 on a flat floor: the plastic moment mu_r r m g does the work
    0.7 m v0^2 over s = 0.7 v0^2 / (mu_r g) (no sliding, no damping)."""
    mu_r, v0, r = 0.1, 0.1, 5e-3
    sim = ball_on_floor(RollingParameters(rolling_friction=mu_r), (0.0, 0.0, -9.81), velocity=(v0, 0, 0),
                        omega=(0.0, v0 / r, 0.0), r=r)
    x0 = sim.positions()[0, 0]
    expected = 0.7 * v0**2 / (mu_r * 9.81)
    t_stop = 1.4 * v0 / (mu_r * 9.81)
    sim.run(int(1.2 * t_stop / sim.dt))
    assert abs(sim.velocities()[0, 0]) < 0.02 * v0
    assert sim.positions()[0, 0] - x0 == pytest.approx(expected, rel=0.03)


def test_twisting_resistance_stops_a_spin_about_the_normal():
    """A ball spinning about the vertical: I dw/dt = -mu_t r m g, so w falls linearly to zero
    at t = 0.4 r w0 / (mu_t g); without twisting friction the spin stays."""
    r, w0, mu_t = 5e-3, 20.0, 0.2
    t_stop = 0.4 * r * w0 / (mu_t * 9.81)
    for twist, expected_half in ((mu_t, 0.5 * w0), (0.0, w0)):
        sim = ball_on_floor(RollingParameters(rolling_friction=0.1, twisting_friction=twist), (0.0, 0.0, -9.81),
                            omega=(0.0, 0.0, w0), r=r)
        sim.run(int(0.5 * t_stop / sim.dt))
        assert sim.snapshot()["ball_angular_velocity"][0, 2] == pytest.approx(expected_half, rel=0.02)
        if twist:
            sim.run(int(0.6 * t_stop / sim.dt))
            assert abs(sim.snapshot()["ball_angular_velocity"][0, 2]) < 0.02 * w0


def test_rolling_moment_is_an_elastic_plastic_spring():
    """Through the kernel: k_r = f ks R^2 on the rolling rotation, capped at mu_r R Fn; the
    couple on ball i opposes its relative rotation; the forces are the linear model's."""
    Simulation(ball_capacity=1)
    model = make_model("rolling", RollingParameters(rolling_friction=0.3, rolling_stiffness_factor=2.0))
    linear = make_model("linear")
    kw = dict(overlap=1e-5, normal=(0, 0, 1), vrel=(1e-3, 0, -1e-3), r_eff=2e-3, kn=1e6, ks=5e5, mu=0.5, dt=1e-6)
    f, couple, fn, _, h = eval_model_contact(model, wrel=(0.0, 1.0, 0.0), **kw)
    f_lin, _, fn_lin, _, h_lin = eval_model_contact(linear, **kw)
    np.testing.assert_array_equal(f, f_lin)
    assert fn == fn_lin and np.array_equal(h[:3], h_lin)
    k_r = 2.0 * 5e5 * 2e-3**2
    assert couple[1] == pytest.approx(-k_r * 1.0 * 1e-6, rel=1e-12) and couple[0] == 0.0
    np.testing.assert_array_equal(h[3:6], couple)
    # a large stored moment is capped at the plastic limit
    _, couple, fn, _, _ = eval_model_contact(model, wrel=(0.0, 1.0, 0.0), history=[*h[:3], 0.0, -1.0, 0.0, 0.0],
                                             **kw)
    assert couple[1] == pytest.approx(-0.3 * 2e-3 * fn, rel=1e-12)


# --------------------------------------------------------------------------- selection and bookkeeping
def test_parameters_are_validated_with_their_range():
    with pytest.raises(ValueError, match=r"rolling_friction must be a number in \[0, 1\]"):
        RollingParameters(rolling_friction=2.0)
    with pytest.raises(ValueError, match=r"poisson_ratio must be a number in \[0, 0.5\)"):
        HertzParameters(poisson_ratio=0.5)
    with pytest.raises(ValueError, match="contact_parameters of contact_model 'rolling' must be a RollingParameters"):
        EngineConfig(contact_model="rolling", contact_parameters=HertzParameters())
    with pytest.raises(ValueError, match="contact_model must be one of"):
        EngineConfig(contact_model="jkr")


def test_each_model_gets_its_own_kernels_and_its_parameters():
    lin = Simulation(EngineConfig(), ball_capacity=10)
    rol = Simulation(EngineConfig(contact_model="rolling", contact_parameters=RollingParameters(0.3)), ball_capacity=10)
    assert lin.s is not rol.s and lin.contact_model.name == "linear" and rol.contact_model.name == "rolling"
    assert rol.s.history_size == 7 and lin.s.history_size == 3
    assert rol.contact_model.values.to_numpy()[0] == 0.3
    del rol
    again = Simulation(EngineConfig(contact_model="rolling", contact_parameters=RollingParameters(0.05)),
                       ball_capacity=10)
    assert again.contact_model.values.to_numpy()[0] == 0.05  # a state from the pool gets the new values
    assert again.config.to_dict()["contact_parameters"]["rolling_friction"] == 0.05


def test_rolling_snapshot_restores_bit_for_bit():
    """The whole history (shear, rolling and twisting moments) goes through snapshot and restore."""
    g = (0.0, 0.0, -9.81)
    cfg = EngineConfig(gravity_m_s2=g, contact_model="rolling",
                       contact_parameters=RollingParameters(0.2, twisting_friction=0.1))
    rng = np.random.default_rng(4)
    sim = Simulation(cfg, ball_capacity=60)
    sim.add_wall_body("floor", walls.flat_base(0.1, 0.0))
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    sim.add_balls(grid * [0.0101, 0.0101, 0.01 - 1e-8] + [0, 0, 0.005], 5e-3, kn=1e6, ks=1e6,
                  angular_velocities_rad_s=rng.normal(0, 5, (len(grid), 3)))
    sim.set_timestep(2e-6)
    sim.run(4000)
    snap = sim.snapshot()
    assert snap["contact_history"].shape[1] == 7 and np.any(snap["contact_history"][:, 3:] != 0)
    from taichi_cbr.io.export import contacts_mesh

    mesh = contacts_mesh(snap)  # the rolling moments are exported with the force chains
    pairs = len(snap["contact_pairs"])
    np.testing.assert_array_equal(mesh.cell_data["rolling_moment_y"][:pairs], snap["contact_history"][:, 4])
    twin = Simulation.from_snapshot(snap, cfg)
    sim.run(3000)
    twin.run(3000)
    a, b = sim.snapshot(), twin.snapshot()
    for key in ("ball_position", "ball_angular_velocity", "wall_contact_history", "contact_history"):
        np.testing.assert_array_equal(a[key], b[key])


# --------------------------------------------------------------------------- a new law: one file + one catalogue line
@pytest.fixture
def toy_law():
    """The toy normal law of tests/toy_contact_law.py in the catalogue while the test runs."""
    from taichi_cbr.core import catalogue
    import toy_contact_law

    catalogue.register(toy_contact_law.LAW)
    yield toy_contact_law
    catalogue.unregister("toy")


def test_a_law_defined_in_the_tests_alone_is_a_contact_model_everywhere(toy_law):
    from taichi_cbr.core import catalogue
    from taichi_cbr.lab import registry
    from taichi_cbr.lab.estimate import model_step_cost
    from taichi_cbr.lab.params import MicroParameters

    assert "toy" in catalogue.contact_models() and "toy+rolling" in catalogue.contact_models()
    assert registry.entry("toy_softening").group == "contact:toy"
    params = registry.micro_parameters(registry.parse_settings(["contact_model=toy+rolling", "toy_softening=0.25",
                                                                "rolling_friction=0.3"]))
    assert params.contact == {"toy_softening": 0.25, "rolling_friction": 0.3, "rolling_stiffness_factor": 1.0,
                              "twisting_friction": 0.0}
    assert model_step_cost("toy+rolling") == pytest.approx(1.3)
    from taichi_cbr.cli import build_parser

    assert build_parser().parse_args(["run", "--contact-model", "toy+rolling"]).contact_model == "toy+rolling"
    assert build_parser().parse_args(["sweep", "--contact-model", "toy", "rolling"]).contact_model == ["toy", "rolling"]
    with pytest.raises(ValueError, match=r"toy_softening must be a number in \(0, 1\]"):
        MicroParameters(contact_model="toy", contact={"toy_softening": 2.0})
    with pytest.raises(ValueError, match="toy_softening is a parameter of contact model 'toy'"):
        registry.micro_parameters(registry.parse_settings(["contact_model=hertz", "toy_softening=0.25"]))


def test_a_law_defined_in_the_tests_alone_runs_a_simulation(toy_law):
    """Its force through the kernel, then a ball dropped on the floor for a few steps: the toy's
    springs are half as stiff, so the ball sinks deeper than on the linear law's."""
    Simulation(ball_capacity=1)  # Taichi initialised
    model = make_model("toy", toy_law.ToyParameters(0.5))
    f, couple, fn, k, h = eval_model_contact(model, overlap=1e-5, normal=[0, 0, 1], r_eff=5e-3, kn=1e7, ks=1e7)
    assert fn == pytest.approx(0.5 * 1e7 * 1e-5, rel=1e-12) and f[2] == pytest.approx(-fn) and k == 0.5e7
    depths = {}
    for name in ("linear", "toy"):
        cfg = EngineConfig(gravity_m_s2=(0.0, 0.0, -9.81), local_damping=0.7, contact_model=name)
        sim = Simulation(cfg, ball_capacity=1)
        sim.add_wall_body("floor", walls.flat_base(0.05, 0.0), kn=1e10, ks=1e10, friction=0.5)
        sim.add_balls([[0.0, 0.0, 5e-3]], 5e-3, kn=1e5, ks=1e5, friction=0.5)
        sim.run(2000)
        depths[name] = 5e-3 - sim.positions()[0, 2]
    assert depths["toy"] > depths["linear"] > 0.0


def test_hertz_with_rolling_resistance_is_hertz_plus_the_rolling_law():
    """hertz+rolling: the Hertz-Mindlin force and shear bit for bit, plus the type C rolling moment
    on the Mindlin tangential stiffness, k_r = f k_t R^2 (k_t = 8 G* sqrt(R* delta))."""
    from taichi_cbr.contact import critical_timestep, parameters_class

    Simulation(ball_capacity=1)  # Taichi initialised
    both_params = parameters_class("hertz+rolling")(shear_modulus_Pa=1e9, rolling_friction=0.3)
    both = make_model("hertz+rolling", both_params)
    hertz = make_model("hertz", HertzParameters(shear_modulus_Pa=1e9))
    args = dict(overlap=1e-5, normal=[0.0, 0.0, 1.0], vrel=[1e-3, 0.0, 0.0], wrel=[0.0, 2.0, 0.0], r_eff=5e-3,
                mu=0.5, dt=1e-6)
    f2, c2, fn2, k2, h2 = eval_model_contact(both, **args)
    f1, c1, fn1, k1, h1 = eval_model_contact(hertz, **args)
    assert both.history_size == 7 and both.has_couple and not hertz.has_couple
    assert np.array_equal(f1, f2) and fn1 == fn2 and k1 == k2 and np.array_equal(h1, h2[:3])
    _, g_bb = HertzParameters(shear_modulus_Pa=1e9).effective_moduli(False)
    k_t = 8.0 * g_bb * math.sqrt(5e-3 * 1e-5)
    assert c2[1] == pytest.approx(-k_t * 5e-3**2 * 2.0 * 1e-6, rel=1e-12) and h2[4] == c2[1]
    # the rolling springs stiffen the rotation: a shorter stable step than Hertz alone
    arrays = ([1e-3], [1e-8], [1e7], [1e7], [5e-3])
    assert critical_timestep("hertz+rolling", both_params, *arrays, 0.0) < \
        critical_timestep("hertz", HertzParameters(shear_modulus_Pa=1e9), *arrays, 0.0)
    # and it steps: a ball resting on the floor
    cfg = EngineConfig(gravity_m_s2=(0.0, 0.0, -9.81), contact_model="hertz+rolling", contact_parameters=both_params)
    sim = Simulation(cfg, ball_capacity=1)
    sim.add_wall_body("floor", walls.flat_base(0.05, 0.0), kn=1e10, ks=1e10, friction=0.5)
    sim.add_balls([[0.0, 0.0, 5e-3]], 5e-3, friction=0.5, angular_velocities_rad_s=[[0.0, 5.0, 0.0]])
    sim.run(300)
    assert sim.contact_model.name == "hertz+rolling" and np.isfinite(sim.positions()).all()
    assert sim.config.to_dict()["contact_parameters"]["rolling_friction"] == 0.3
