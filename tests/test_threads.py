"""The stepping team size: fixed, or chosen from measured throughput (taichi_cbr.engine.threads)."""

import numpy as np

from taichi_cbr.engine import threads as th
from taichi_cbr.engine.threads import TeamChooser


def test_a_fixed_team_is_never_changed():
    c = TeamChooser(2, fixed=1)
    assert c.choose() == (1, None) and not c.automatic
    c.record(1, 100, 1.0)
    assert c.choose() == (1, None)


def test_the_chooser_falls_back_to_one_thread_and_returns_to_the_team(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(th.time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(th, "free_cores", lambda usable: usable)
    c = TeamChooser(2)
    assert c.choose() == (2, th.PROBE_STEPS)  # a quiet machine: start with the team, briefly
    c.record(2, 10, 10 * 4e-3)  # busy: the team takes 4 ms a step
    assert c.choose() == (1, th.PROBE_STEPS)  # the other size is probed at once
    c.record(1, 10, 10 * 1e-3)
    assert c.current == 2  # one probe that wins is not enough
    assert c.choose() == (1, th.PROBE_STEPS)  # a second one, at once
    c.record(1, 10, 10 * 1e-3)
    assert c.current == 1 and c.switches == 1
    lengths = []
    for _ in range(7):  # until the next probe, one thread, in launches growing after the switch
        team, steps = c.choose()
        assert team == 1
        lengths.append(steps)
        c.record(1, steps, steps * 1e-3)
    assert lengths == [10, 20, 40, 80, 160, 320, th.LAUNCH_STEPS]
    clock[0] += th.PROBE_INTERVAL_S
    assert c.choose() == (2, th.PROBE_STEPS)  # still busy: the probe loses
    c.record(2, 10, 10 * 4e-3)
    assert c.current == 1
    clock[0] += th.PROBE_INTERVAL_S
    assert c.choose() == (1, th.LAUNCH_STEPS)  # the next probe waits twice as long
    clock[0] += th.PROBE_INTERVAL_S
    assert c.choose() == (2, th.PROBE_STEPS)  # quieter
    c.record(2, 10, 10 * 0.95e-3)  # 5 % cheaper is within the margin: no switch
    assert c.current == 1
    clock[0] += 4 * th.PROBE_INTERVAL_S
    assert c.choose() == (2, th.PROBE_STEPS)
    c.record(2, 10, 10 * 0.55e-3)  # clearly cheaper, twice: the team again, from a short launch
    assert c.choose() == (2, th.PROBE_STEPS)
    c.record(2, 10, 10 * 0.55e-3)
    assert c.current == 2 and c.switches == 2 and c.probes == 6
    assert c.choose() == (2, th.PROBE_STEPS)
    c.record(2, 10, 10 * 3e-3)  # it was luck: right after the switch, back at once
    assert c.current == 1 and c.switches == 3


def test_results_do_not_depend_on_the_team_choice(monkeypatch):
    """Launches that alternate team sizes (a probe every launch) give the trajectory of one thread."""
    from taichi_cbr.engine import EngineConfig, Simulation
    from taichi_cbr.lab import walls

    def settle(chooser):
        rng = np.random.default_rng(2)
        sim = Simulation(EngineConfig(parallel_threshold=100), ball_capacity=400)
        sim.add_wall_body("floor", walls.flat_base(0.2, 0.0))
        grid = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
        sim.add_balls(grid * 0.0102 + [0, 0, 0.0052] + rng.uniform(-1e-4, 1e-4, grid.shape), 5e-3, kn=1e6, ks=1e6)
        sim.set_timestep(2e-6)
        sim._teams = chooser
        sim.run(3000)
        return sim.snapshot()

    monkeypatch.setattr(th, "PROBE_INTERVAL_S", 0.0)
    auto = TeamChooser(2)
    a = settle(auto)
    b = settle(TeamChooser(2, fixed=1))
    assert auto.probes > 3  # both sizes ran
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "body_force"):
        np.testing.assert_array_equal(a[key], b[key])
