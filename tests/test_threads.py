"""The stepping team size: fixed, or chosen from measured throughput (taichi_cbr.engine.threads)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichi_cbr.engine import simulation
from taichi_cbr.engine import threads as th
from taichi_cbr.engine.threads import TeamChooser


def test_a_fixed_team_is_never_changed():
    c = TeamChooser(2, fixed=1)
    assert c.choose() == (1, None) and not c.automatic
    c.record(1, 100, 1.0)
    assert c.choose() == (1, None)


class _Machine:
    """A clock and the cores other processes use, for a TeamChooser under test."""

    def __init__(self, monkeypatch):
        self.t, self.others = 0.0, 0.0
        monkeypatch.setattr(th.time, "perf_counter", lambda: self.t)
        monkeypatch.setattr(th.time, "sleep", lambda s: setattr(self, "t", self.t + s))
        machine = self

        class Load:
            def cores(self):
                return machine.others

        monkeypatch.setattr(th, "OtherLoad", Load)

    def run(self, chooser, cost_of, seconds):
        """Launches as the chooser asks for ``seconds`` of wall time; ``cost_of(team)`` per step."""
        sizes = []
        end = self.t + seconds
        while self.t < end:
            team, steps = chooser.choose()
            self.t += steps * cost_of(team)
            chooser.record(team, steps, steps * cost_of(team))
            sizes.append((team, steps))
        return sizes


def test_the_chooser_follows_the_cores_other_processes_use(monkeypatch):
    m = _Machine(monkeypatch)
    c = TeamChooser(2)
    m.others = 1.0  # a core busy at the start: one thread
    assert c.choose() == (1, th.FIRST_LAUNCH_STEPS) and c.current == 1
    c.record(1, 10, 10 * 1e-3)
    sizes = m.run(c, lambda t: 1e-3, 2.0)
    assert {t for t, _ in sizes} == {1}
    assert [n for _, n in sizes[:4]] == [20, 40, 80, 160]  # launches double, up to a window
    assert max(n for _, n in sizes) <= th.WINDOW_S / 1e-3
    m.others = 0.3  # between quiet and busy: no change
    assert {t for t, _ in m.run(c, lambda t: 1e-3, 2.0)} == {1}
    m.others = 0.05  # quiet: the team within a window
    sizes = m.run(c, lambda t: 1e-3 if t == 1 else 0.55e-3, 2.0)
    assert sizes[-1][0] == 2 and c.switches == 1
    assert sum(n for t, n in sizes if t == 1) * 1e-3 <= th.WINDOW_S + 0.2
    m.others = 0.7  # busy again (a team shares the cores, so the other process gets less than one)
    sizes = m.run(c, lambda t: 1e-3 if t == 1 else 3e-3, 5.0)
    assert sizes[-1][0] == 1 and c.switches == 2
    assert sum(t == 2 for t, _ in sizes) <= 2  # the launch under way, then one thread


def test_a_team_slower_than_one_thread_is_left_although_the_cores_look_free(monkeypatch):
    m = _Machine(monkeypatch)
    c = TeamChooser(2)
    m.others = 1.0
    m.run(c, lambda t: 1e-3, 1.0)  # one thread measured while busy
    m.others = 0.0  # the cores look free, but the team is slower (a CPU quota, say)
    sizes = m.run(c, lambda t: 1e-3 if t == 1 else 2e-3, 3.0)
    assert c.cost_fallbacks == 1 and sizes[-1][0] == 1
    retry = th.RETRY_S
    sizes = m.run(c, lambda t: 1e-3 if t == 1 else 2e-3, 20.0)  # tried again, less and less often
    assert c.cost_fallbacks >= 2
    team_time = sum(n * 2e-3 for t, n in sizes if t == 2)
    assert team_time < 0.35 * 20.0, "the slow team ran most of the time"
    assert c.retry_s > retry


def _settled(chooser, steps=3000, slow_polls=None, step_team=None):
    """A 384-ball packing settling on a floor for ``steps`` steps under ``chooser``; its snapshot.
    ``step_team(real, *args)``: replaces the team kernel (to make its start fail)."""
    from taichi_cbr.engine import EngineConfig, Simulation
    from taichi_cbr.engine.constants import TEAM_SLOW_POLLS
    from taichi_cbr.lab import walls

    rng = np.random.default_rng(2)
    sim = Simulation(EngineConfig(parallel_threshold=100), ball_capacity=400)
    sim.add_wall_body("floor", walls.flat_base(0.2, 0.0))
    grid = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
    sim.add_balls(grid * 0.0102 + [0, 0, 0.0052] + rng.uniform(-1e-4, 1e-4, grid.shape), 5e-3, kn=1e6, ks=1e6)
    sim.set_timestep(2e-6)
    sim.team_chooser = chooser
    if slow_polls is not None:
        sim.s.team_slow_polls[None] = slow_polls
    real = sim.s.step_team
    if step_team is not None:
        sim.s.step_team = lambda *args: step_team(real, *args)
    try:
        sim.run(steps)
    finally:
        sim.s.team_slow_polls[None] = TEAM_SLOW_POLLS  # states are pooled
        if step_team is not None:
            del sim.s.step_team
    return sim.snapshot()


@pytest.fixture(autouse=True)
def fresh_team_limit(monkeypatch):
    """Each test starts with the team allowed (a failed start in another test is not carried)."""
    monkeypatch.setattr(simulation, "_TEAM_LIMIT", [64])
    monkeypatch.setattr(simulation, "_TEAM_START_FAILURES", [0])


CHILD = "TAICHI_CBR_TEAM_TEST_CHILD"


def _ran_in_a_fresh_process(request) -> bool:
    """True when the test was run (and passed) in a fresh process instead: a team of two needs
    a Taichi with two threads or more, and this process's may have been started with one by an
    earlier test (``threads=1``; one Taichi configuration per process). Skips on one usable core."""
    from taichi_cbr.engine.runtime import runtime_info

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if usable < 2:
        pytest.skip(f"{usable} usable core: no team of two threads can run here")
    info = runtime_info()
    if info is None or info.threads is None or info.threads >= 2:
        return False
    assert not os.environ.get(CHILD), "the fresh process started Taichi with one thread"
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                           request.node.nodeid], cwd=root, env={**os.environ, CHILD: "1"},
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    return True


def _skip_if_the_team_never_started():
    if simulation._TEAM_LIMIT[0] == 1:
        pytest.skip(f"Taichi did not start the team's threads together {simulation.TEAM_START_TRIES} launches "
                    "in a row on this machine: the team's path cannot be exercised here")


def test_a_team_start_that_fails_once_steps_that_launch_on_one_thread_and_keeps_the_team(request):
    if _ran_in_a_fresh_process(request):
        return
    calls = []

    def fail_once(real, *args):
        calls.append(1)
        return -1 if len(calls) == 1 else real(*args)

    a = _settled(TeamChooser(2, fixed=2), 3000, step_team=fail_once)  # launches end at list rebuilds
    b = _settled(TeamChooser(2, fixed=1), 3000)
    _skip_if_the_team_never_started()
    assert len(calls) > 2 and simulation._TEAM_LIMIT[0] > 1 and simulation._TEAM_START_FAILURES[0] == 0
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "body_force"):
        np.testing.assert_array_equal(a[key], b[key])


def test_a_team_that_never_starts_together_is_given_up_after_its_tries(request):
    if _ran_in_a_fresh_process(request):
        return
    calls = []

    def never(real, *args):
        calls.append(1)
        return -1

    with pytest.warns(RuntimeWarning, match="did not start together"):
        a = _settled(TeamChooser(2, fixed=2), 3000, step_team=never)
    b = _settled(TeamChooser(2, fixed=1), 3000)
    assert len(calls) == simulation.TEAM_START_TRIES and simulation._TEAM_LIMIT[0] == 1
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "body_force"):
        np.testing.assert_array_equal(a[key], b[key])


def test_a_long_wait_at_a_barrier_ends_the_launch_and_changes_nothing(monkeypatch, request):
    """Every wait counted as long (threshold 0): each team launch ends after its first step, the
    host is told, and the trajectory is that of one thread."""
    if _ran_in_a_fresh_process(request):
        return
    class Quiet:
        def cores(self):
            return 0.0

    monkeypatch.setattr(th, "OtherLoad", Quiet)
    auto = TeamChooser(2)
    a = _settled(auto, 300, slow_polls=0)
    b = _settled(TeamChooser(2, fixed=1), 300)
    _skip_if_the_team_never_started()
    assert auto.current == 2 and auto.long_waits >= 250  # launches of one step, nearly all on the team
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "body_force"):
        np.testing.assert_array_equal(a[key], b[key])


def test_results_do_not_depend_on_the_team_choice(monkeypatch, request):
    """Launches that alternate team sizes (a probe every launch) give the trajectory of one thread."""
    if _ran_in_a_fresh_process(request):
        return
    monkeypatch.setattr(th, "WINDOW_S", 0.0)  # a decision after every launch
    flips = iter([0.0, 1.0] * 10000)  # the other processes' use of the cores flips every launch

    class Flipping:
        def cores(self):
            return next(flips)

    monkeypatch.setattr(th, "OtherLoad", Flipping)
    auto = TeamChooser(2)
    a = _settled(auto)
    b = _settled(TeamChooser(2, fixed=1))
    _skip_if_the_team_never_started()
    assert auto.switches > 3  # both sizes ran
    for key in ("ball_position", "ball_velocity", "ball_angular_velocity", "body_force"):
        np.testing.assert_array_equal(a[key], b[key])


def test_other_load_is_the_busy_time_of_the_cores_less_this_process():
    reads = iter([(0.0, 10.0, 1.0), (1.0, 11.5, 1.5)])  # wall s, busy core-s, own CPU s
    assert th.OtherLoad(read=lambda: next(reads)).cores() == 1.0  # 1.5 core-s busy in 1 s, 0.5 of them this process's


def test_other_load_reads_this_machine():
    load = th.OtherLoad()
    others = load.cores()
    assert others is None or others >= 0.0
