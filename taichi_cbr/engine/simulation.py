"""The DEM simulation: one owner of the Taichi state, with a small host-side API.

>>> sim = Simulation(EngineConfig(), ball_capacity=1000)          # doctest: +SKIP
>>> sim.add_wall_body("base", walls.disc((0, 0, 0), 0.075))        # doctest: +SKIP
>>> sim.add_balls(positions, radii, density_kg_m3=2700, kn=1e7, ks=1e7, friction=0.5)
>>> sim.run(10000)                                                 # doctest: +SKIP
>>> snap = sim.snapshot()                                          # plain numpy

Balls keep the stable id they got when added (their order in :meth:`snapshot`); in memory
they are re-ordered by grid cell at every neighbour-list rebuild for cache locality.
Wall bodies are addressed by role name ("mould", "base", "plate", "surcharge", "indenter").
"""

from __future__ import annotations

import collections
import math
import os
import time
import warnings
import weakref
from dataclasses import dataclass

import numpy as np

from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.runtime import ensure_taichi
from taichi_cbr.engine.servo import ServoConfig
from taichi_cbr.engine.threads import TeamChooser

from taichi_cbr.engine.snapshot import SNAPSHOT_FORMAT, check_format, history_values, neighbour_lists, replace_in_snapshot


class BufferOverflowError(RuntimeError):
    """A fixed-size buffer is full and growing it is switched off (or impossible)."""


class TimestepError(ValueError):
    """The requested time step is above the stable limit."""


@dataclass(frozen=True)
class BodyInfo:
    role: str
    index: int
    kn_N_per_m: float
    ks_N_per_m: float
    friction: float


@dataclass(frozen=True)
class BodyLoad:
    """Force the balls exert on a wall body and its contact statistics."""

    force_N: np.ndarray
    contacts: int
    mean_kn_N_per_m: float


def _release(handles) -> None:
    """Give a dead simulation's Taichi objects back to the pools (see state.acquire_state)."""
    from taichi_cbr.engine import state as _state

    _state.release_state(handles["state"])
    _state.release_lists(handles["lists"])


def _as_points(array, name: str, n: int | None = None) -> np.ndarray:
    a = np.asarray(array, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == 3:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} rows, expected {n}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def _per_ball(value, name: str, n: int, *, positive: bool = False, non_negative: bool = False) -> np.ndarray:
    a = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    if positive and np.any(a <= 0.0):
        k = int(np.argmax(a <= 0.0))
        raise ValueError(f"{name} must be > 0, got {a[k]!r} for ball {k} of the batch")
    if non_negative and np.any(a < 0.0):
        k = int(np.argmax(a < 0.0))
        raise ValueError(f"{name} must be >= 0, got {a[k]!r} for ball {k} of the batch")
    return a


# largest stepping team this process may use: lowered to 1 once the members of a team failed
# to start together TEAM_START_TRIES launches in a row (Taichi ran them one after another, not
# at once); a single failure (a member descheduled for the whole start limit on a busy machine)
# steps that launch on one thread and tries the team again
_TEAM_LIMIT = [64]
TEAM_START_TRIES = 3
_TEAM_START_FAILURES = [0]  # consecutive team launches whose members did not start together
# adaptive Verlet skin (EngineConfig.adaptive_skin): smallest skin [smallest radii]; share of
# the wall time a rebuild should take; list lives [steps] before the costs are measured, and
# the bounds of the measured one
MIN_SKIN_FRACTION = 0.01
REBUILD_TIME_SHARE = 0.03
DEFAULT_LIST_LIFE_STEPS = 400
MIN_LIST_LIFE_STEPS, MAX_LIST_LIFE_STEPS = 20, 20000


def wanted_list_life(rebuild_times_s, step_times_s, fixed: int | None = None) -> int:
    """Steps a neighbour list should last (``adaptive_skin``): ``fixed`` (``list_life_steps``) if
    set, else the life at which rebuilding takes REBUILD_TIME_SHARE of the time, from the medians of
    the last rebuild times and of the last lists' times per step [s] (DEFAULT_LIST_LIFE_STEPS until
    three of each are known: the first ones include compiling the kernels), within
    [MIN_LIST_LIFE_STEPS, MAX_LIST_LIFE_STEPS]."""
    if fixed is not None:
        return int(fixed)
    if len(rebuild_times_s) < 3 or len(step_times_s) < 3:
        return DEFAULT_LIST_LIFE_STEPS
    rebuild_s = float(np.median(rebuild_times_s))
    step_s = float(np.median(step_times_s))
    life = rebuild_s / (REBUILD_TIME_SHARE * max(step_s, 1e-9))
    return int(round(min(max(life, MIN_LIST_LIFE_STEPS), MAX_LIST_LIFE_STEPS)))


def adapted_skin_fraction(fraction: float, lived_steps: int, wanted_steps: int, max_fraction: float) -> float:
    """The skin [smallest radii] of the next list after one that lived ``lived_steps`` of its wanted
    ``wanted_steps``: a list that lived twice its wanted life (ended then by the driver) spent its
    steps testing pairs that stayed apart: the skin halves. One that went stale before half that
    life rebuilds too often: the skin grows by wanted / lived (at most 2x). Kept inside
    [MIN_SKIN_FRACTION, max_fraction]; otherwise unchanged."""
    if lived_steps >= 2 * wanted_steps:
        factor = 0.5
    elif 0 < lived_steps < wanted_steps // 2:
        factor = min(wanted_steps / lived_steps, 2.0)
    else:
        return fraction
    return min(max(fraction * factor, MIN_SKIN_FRACTION), max_fraction)


class Simulation:
    """Owner of the Taichi fields of one DEM model (balls + facet wall bodies).

    ``ball_capacity``: most balls this simulation will hold. ``facet_capacity``: most wall
    facets. ``arch``: ``"cpu"`` (default) or ``"cuda"``; ``threads``: CPU threads.

    ``team_chooser``: the :class:`~taichi_cbr.engine.threads.TeamChooser` that picks the size of
    each CPU stepping team (another may be put in its place before a run).
    ``one_launch_per_step``: True steps on the CPU with the GPU's kernel, one launch per step
    (the same trajectories, much slower: for checking that kernel).
    """

    def __init__(self, config: EngineConfig | None = None, *, ball_capacity: int, facet_capacity: int = 2048,
                 arch: str = "cpu", threads: int | None = None):
        if int(ball_capacity) < 1:
            raise ValueError(f"ball_capacity must be >= 1, got {ball_capacity}")
        if int(facet_capacity) < 1:
            raise ValueError(f"facet_capacity must be >= 1, got {facet_capacity}")
        self.config = config or EngineConfig()
        info = ensure_taichi(arch, threads)
        self._arch = info.arch
        # CPU threads that step a large model together (step_team); never more than Taichi's
        # thread count (the team would wait for a member that never starts) nor the usable cores
        usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        self._team_size = max(1, min(info.threads or (os.cpu_count() or 1), usable, 64))
        # threads left automatic (None): the team size of each launch follows measured throughput
        self.team_chooser = TeamChooser(self._team_size, fixed=info.threads)
        self.one_launch_per_step = False  # True: the GPU's one-launch-per-step kernel on the CPU too
        from taichi_cbr.engine import constants, state as _state  # Taichi only once a simulation is made

        self._constants = constants  # the kernels' constants (servo settings, record slots, bodies)
        self._servo = None  # (body, ServoConfig) while the kernels run a servo (set_servo)
        self._no_record_bodies = [-1] * self._constants.RECORD_SLOTS
        self._no_record = np.zeros((1, self._constants.RECORD_SLOTS, 5))

        self._st = _state
        self.MAX_BODIES = self._constants.MAX_BODIES
        self.s = _state.acquire_state(int(ball_capacity), int(facet_capacity), self.config.contact_model,
                                      self.config.contact_parameters)
        self.contact_model = self.s.model  # the contact model every contact of this simulation uses
        self._capacity = int(ball_capacity)
        self.n = 0
        self.time_s = 0.0
        self._time_origin = None  # (time [s], steps since, dt [s], time_s last written) of the step in use
        self.step_count = 0
        self.rebuild_count = 0
        self.buffer_growths = 0
        self._dt: float | None = self.config.dt_s
        self._bodies: list[dict | None] = [None] * self.MAX_BODIES
        self._facets = np.zeros((0, 3, 3))      # host copy, valid when _facets_on_device is False
        self._facet_body = np.zeros(0, dtype=np.int32)
        self._nf = 0
        self._body_velocity = np.zeros((self.MAX_BODIES, 3))
        self._body_disp_since_build = 0.0
        self._needs_rebuild = True
        self._list_ended = False  # the current list went stale or outlived its life (not a forced rebuild)
        self._skin_fraction = self.config.skin_fraction  # skin [smallest radii], adapted at rebuilds
        self._list_steps = 0  # steps run with the current list
        self._list_stepping_s = 0.0  # wall time of those steps [s]
        self._rebuild_times_s = collections.deque(maxlen=5)  # last rebuilds' wall times [s]
        self._step_times_s = collections.deque(maxlen=5)  # last lists' wall time per step [s]
        self._list_life = self._wanted_list_life()  # steps the current list should last
        self._n_wall = 0
        self._loads_valid = False
        self._r_min = math.inf
        self._r_max = 0.0
        self._gravity = np.asarray(self.config.gravity_m_s2, dtype=np.float64)
        cap = self._capacity
        self.lb = _state.acquire_lists(cap * self.config.neighbours_per_ball, max(cap * 4, 64), 4096,
                                       self.s.history_size)
        self._pool_handles = {"lists": self.lb, "state": self.s}
        weakref.finalize(self, _release, self._pool_handles)
        self._clear_state()

    def _clear_state(self) -> None:
        """Empty lists, no servo, no wall slots, histories and forces zero (a borrowed state may
        hold another simulation's values)."""
        s = self.s
        s.nbr_start.fill(0)
        s.n_half[None] = 0
        s.servo_body[None] = -1
        s.wall_slot.fill(-1)
        s.wall_history.fill(0.0)
        s.body_vel.fill(0.0)
        s.body_out.fill(0.0)
        s.ball_contacts.fill(0)
        s.ball_force_sum.fill(0.0)
        s.force.fill(0.0)
        s.torque.fill(0.0)

    def thread_choice(self) -> dict:
        """How the stepping team size is chosen and what was measured (:class:`TeamChooser.summary`)."""
        return self.team_chooser.summary()

    # ------------------------------------------------------------------ properties
    @property
    def skin_m(self) -> float:
        """Verlet skin of the current neighbour list [m] (of the next one before the first build)."""
        if self.config.verlet_skin_m is not None:
            return self.config.verlet_skin_m
        r = self._r_min if math.isfinite(self._r_min) else 1e-3
        return self._skin_fraction * r

    def _wanted_list_life(self) -> int:
        """Steps a neighbour list should last (:func:`wanted_list_life` of this simulation's times)."""
        return wanted_list_life(self._rebuild_times_s, self._step_times_s, self.config.list_life_steps)

    def _adapt_skin(self) -> None:
        """Resize the skin for the next list from the life of the last one (``adaptive_skin``,
        :func:`adapted_skin_fraction`)."""
        cfg = self.config
        if not cfg.adaptive_skin or cfg.verlet_skin_m is not None:
            return
        self._skin_fraction = adapted_skin_fraction(self._skin_fraction, self._list_steps, self._list_life,
                                                    cfg.skin_fraction)

    def _list_life_left(self) -> int | None:
        """Steps the current list may still run before an adaptive skin shrinks (None: no limit)."""
        cfg = self.config
        if not cfg.adaptive_skin or cfg.verlet_skin_m is not None or self._skin_fraction <= MIN_SKIN_FRACTION:
            return None
        return max(2 * self._list_life - self._list_steps, 1)

    @property
    def dt(self) -> float:
        """Time step in use [s]: the configured one, or dt_safety x the critical estimate."""
        if self._dt is not None:
            return self._dt
        crit = self.critical_timestep()
        if not math.isfinite(crit):
            raise TimestepError("no balls yet: the time step cannot be estimated; set EngineConfig.dt_s")
        return self.config.dt_safety * crit

    def critical_timestep(self) -> float:
        """Critical time-step estimate [s] over all balls (inf if there are none): the contact
        model's rule (:meth:`taichi_cbr.contact.base.ContactModel.critical_timestep`; for the
        linear model min_i min(sqrt(m_i / kn_i), sqrt(I_i / (ks_i r_i^2))) reduced for a viscous
        damping ratio). Central differences are stable up to about 2 x this for one contact; we
        refuse steps above it to keep a margin for balls with several contacts.
        """
        if self.n == 0:
            return math.inf
        cached = getattr(self, "_critical_cache", None)
        if cached is not None and cached[0] == self.n:
            return cached[1]
        m = self.s.mass.to_numpy()[: self.n]
        inertia = self.s.inertia.to_numpy()[: self.n]
        kn = self.s.kn.to_numpy()[: self.n]
        ks = self.s.ks.to_numpy()[: self.n]
        r = self.s.radius.to_numpy()[: self.n]
        crit = self.contact_model.critical_timestep(m, inertia, kn, ks, r, self.config.normal_damping_ratio)
        self._critical_cache = (self.n, crit)
        return crit

    def set_timestep(self, dt_s: float | None) -> None:
        """Use ``dt_s`` [s] (None = automatic); refused above the critical estimate."""
        if dt_s is not None:
            if not (math.isfinite(dt_s) and dt_s > 0):
                raise TimestepError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
            self._check_dt(dt_s)
        self._dt = dt_s

    def _check_dt(self, dt_s: float) -> None:
        crit = self.critical_timestep()
        if dt_s > crit:
            raise TimestepError(
                f"time step {dt_s:.3e} s is above the stable limit {crit:.3e} s for these balls "
                f"(smallest sqrt(m/k)); use dt_s <= {crit:.3e} s or leave dt_s=None for {self.config.dt_safety} x limit"
            )

    # ------------------------------------------------------------------ balls
    def add_balls(self, positions_m, radii_m, *, density_kg_m3=2700.0, kn=1e7, ks=1e7, friction=0.5,
                  size_class=0, velocities_m_s=None, angular_velocities_rad_s=None, inertia_kg_m2=None,
                  check_walls: bool = True) -> np.ndarray:
        """Add balls; returns their stable ids. Every argument may be a scalar or per ball.

        Units: positions [m], radii [m], density [kg/m^3], kn and ks [N/m], friction [-],
        velocities [m/s], angular velocities [rad/s]. ``inertia_kg_m2`` overrides the solid-sphere
        moment of inertia 2/5 m r^2 (a very large value blocks rotation).
        Raises ValueError for a non-positive radius, density or stiffness, a negative
        friction, or a ball created overlapping a wall facet.
        """
        pos = _as_points(positions_m, "positions_m")
        k = pos.shape[0]
        if k == 0:
            return np.zeros(0, dtype=np.int32)
        r = _per_ball(radii_m, "radius_m", k, positive=True)
        rho = _per_ball(density_kg_m3, "density_kg_m3", k, positive=True)
        kn_a = _per_ball(kn, "kn (normal stiffness, N/m)", k, positive=True)
        ks_a = _per_ball(ks, "ks (shear stiffness, N/m)", k, positive=True)
        mu_a = _per_ball(friction, "friction", k, non_negative=True)
        cls = np.broadcast_to(np.asarray(size_class, dtype=np.int32), (k,)).copy()
        vel = np.zeros((k, 3)) if velocities_m_s is None else _as_points(velocities_m_s, "velocities_m_s", k)
        if self.n + k > self._capacity:
            raise BufferOverflowError(
                f"ball capacity {self._capacity} exceeded: {self.n} balls present, {k} more asked; "
                f"create the Simulation with ball_capacity >= {self.n + k}"
            )
        omega = (np.zeros((k, 3)) if angular_velocities_rad_s is None
                 else _as_points(angular_velocities_rad_s, "angular_velocities_rad_s", k))
        mass = rho * (4.0 / 3.0) * math.pi * (r * r * r)  # r*r*r: numpy's r**3 is CPU-dependent
        inertia = 0.4 * mass * r * r if inertia_kg_m2 is None else _per_ball(inertia_kg_m2, "inertia_kg_m2", k,
                                                                                 positive=True)
        first, last = self.n, self.n + k
        ids = np.arange(first, last, dtype=np.int32)
        self._write_rows(first, {
            "pos": pos, "vel": vel, "omega": omega, "radius": r, "mass": mass, "inertia": inertia,
            "kn": kn_a, "ks": ks_a, "mu": mu_a, "cls": cls, "ball_id": ids,
        })
        self.n = last
        self.s.add_empty_lists(first, last)
        if check_walls and self._nf > 0:
            out = np.zeros(k)
            self.s.wall_clearance(first, last, self._nf, out)
            bad = np.nonzero(out < -1e-3 * r)[0]  # touching (rounding-level overlap) is allowed
            if bad.size:
                b = int(bad[0])
                self.n = first
                raise ValueError(
                    f"ball {b} of the batch (centre {pos[b].round(6).tolist()} m, radius {r[b]:.4g} m) is created "
                    f"overlapping a wall facet by {-out[b]:.3g} m ({bad.size} balls overlap); move it or shrink it"
                )
        self._r_min = min(self._r_min, float(r.min()))
        self._r_max = max(self._r_max, float(r.max()))
        if self._dt is not None:
            try:
                self._check_dt(self._dt)
            except TimestepError:
                self.n = first
                raise
        self._needs_rebuild = True
        return ids

    def set_ball_parameters(self, *, kn=None, ks=None, friction=None) -> None:
        """Change ball micro-parameters of every ball (scalar or per ball in stable-id order).

        kn, ks [N/m] > 0, friction >= 0. Pair parameters are recomputed at the next step (the
        contact histories are kept) and the time step is checked again.
        """
        if self.n == 0:
            return
        idx = self.s.index_of_id.to_numpy()[: self.n]
        for name, field, value, rule in (("kn (normal stiffness, N/m)", "kn", kn, "positive"),
                                         ("ks (shear stiffness, N/m)", "ks", ks, "positive"),
                                         ("friction", "mu", friction, "non_negative")):
            if value is None:
                continue
            per_id = _per_ball(value, name, self.n, **{rule: True})
            data = getattr(self.s, field).to_numpy()
            data[idx] = per_id
            getattr(self.s, field).from_numpy(data)
        self._critical_cache = None
        if self._dt is not None:
            self._check_dt(self._dt)
        self._needs_rebuild = True

    def replace_balls(self, ids, new_balls: dict | None = None, *, parents=None, snapshot: dict | None = None):
        """Remove the balls ``ids`` (stable ids) and add ``new_balls``, between two steps of a run;
        returns the :class:`~taichi_cbr.engine.snapshot.BallRenumbering`.

        ``new_balls``: dict of per-ball arrays named as the snapshot's
        (:data:`~taichi_cbr.engine.snapshot.NEW_BALL_KEYS`: position [m], velocity [m/s], angular
        velocity [rad/s], radius [m], mass [kg], inertia [kg m^2], kn, ks [N/m], friction [-], size
        class); ``parents``: per added ball the id of the removed ball it comes from (or -1), kept
        in the renumbering. Added balls are not checked against the walls (a fragment lies inside
        its parent, which may touch a wall).

        Ids change: the balls that stay keep their order and are numbered 0..n_kept-1, the added
        ones follow in the given order. Every contact of a removed ball is dropped; every other
        ball keeps its contact histories (ball-ball and ball-wall), so the run goes on as a
        restore of the edited snapshot would. The forces of the last step (:meth:`body_load`,
        the snapshot's contact forces) are those of the next step from here on.

        Implemented through the snapshot: one :meth:`snapshot`, the rows and contacts edited in
        numpy (:func:`~taichi_cbr.engine.snapshot.replace_in_snapshot`), one :meth:`restore` and a
        neighbour-list rebuild at the next step, so it costs O(balls + contacts) host copies
        whatever the number of balls replaced. Above the ball capacity the capacity grows (with
        ``EngineConfig.grow_buffers``; else BufferOverflowError): first to that of the Taichi
        state (a power of two), then into a new state of twice its capacity, whose kernels
        compile at their first launch (seconds).
        With a fixed time step, new balls whose critical step is below it raise TimestepError
        (nothing is changed); with the automatic one, the step follows the new balls.
        ``snapshot``: a :meth:`snapshot` of this simulation taken since its last step, to edit
        instead of taking another (a caller that read it to choose the balls).
        A kernel servo (:meth:`set_servo`) stays set, its state since set carried on
        (:meth:`restore`).
        """
        return self._replace_balls(self.snapshot() if snapshot is None else snapshot, ids, new_balls, parents)

    def remove_balls(self, ids):
        """Remove the balls ``ids`` during a run (see :meth:`replace_balls`); returns the renumbering."""
        return self._replace_balls(self.snapshot(), ids, None, None)

    def _replace_balls(self, snap: dict, ids, new_balls, parents):
        """:meth:`replace_balls` on ``snap``, a snapshot of this simulation taken since the last step."""
        edited, renumbering = replace_in_snapshot(snap, ids, new_balls, parents)
        added = len(renumbering.added_ids)
        if added and self._dt is not None:
            crit = self.contact_model.critical_timestep(
                *(np.asarray(new_balls[key], dtype=np.float64) for key in ("ball_mass", "ball_inertia", "ball_kn",
                                                                           "ball_ks", "ball_radius")),
                self.config.normal_damping_ratio)
            if self._dt > crit:
                raise TimestepError(f"time step {self._dt:.3e} s is above the stable limit {crit:.3e} s of the balls "
                                    f"to add; use a smaller fixed step or the automatic one (dt_s=None)")
        n_new = len(edited["ball_radius"])
        if n_new > self._capacity:
            if not self.config.grow_buffers:
                raise BufferOverflowError(f"ball capacity {self._capacity} exceeded: {n_new} balls after the "
                                          f"replacement; enable EngineConfig.grow_buffers or create the Simulation "
                                          f"with ball_capacity >= {n_new}")
            self._grow_ball_capacity(n_new)
        self.restore(edited)
        return renumbering

    @property
    def ball_capacity(self) -> int:
        """Most balls this simulation holds before :meth:`reserve_balls` must grow it."""
        return self._capacity

    def reserve_balls(self, needed: int) -> None:
        """Room for ``needed`` balls in all (see :meth:`_grow_ball_capacity`); the state is carried
        over through a snapshot. Nothing changes when there is room already."""
        if needed <= self._capacity:
            return
        snap = self.snapshot()
        self._grow_ball_capacity(int(needed))
        self.restore(snap)

    def _grow_ball_capacity(self, needed: int) -> None:
        """Room for ``needed`` balls: the whole of the present Taichi state (its capacity is a
        power of two), else a new state of twice that capacity or more (servo settings carried
        over). The caller restores a snapshot into it."""
        if needed <= self.s.ball_capacity:
            self._capacity = self.s.ball_capacity
            return
        old = self.s
        new = self._st.acquire_state(max(int(needed), 2 * old.ball_capacity), old.facet_capacity,
                                     self.config.contact_model, self.config.contact_parameters)
        self._capacity = new.ball_capacity
        self.s = new
        self._pool_handles["state"] = new
        self._clear_state()
        new.servo_body[None] = old.servo_body[None]
        new.servo_cfg.from_numpy(old.servo_cfg.to_numpy())
        new.servo_out.from_numpy(old.servo_out.to_numpy())
        self._st.release_state(old)
        self.contact_model = new.model
        self._params_on_device = None
        self._last_pushed_velocity = None
        self.buffer_growths += 1

    def _write_rows(self, first: int, values: dict) -> None:
        """Write host arrays into rows first.. of per-ball fields (read-modify-write)."""
        for name, val in values.items():
            field = getattr(self.s, name)
            data = field.to_numpy()
            data[first:first + len(val)] = val
            field.from_numpy(data)

    # ------------------------------------------------------------------ walls
    def add_wall_body(self, role: str, facets_m, *, kn=1e10, ks=1e10, friction=0.7,
                      velocity_m_s=(0.0, 0.0, 0.0)) -> int:
        """Add a wall body made of triangle facets (array (F, 3, 3) [m]); returns its index.

        Wall micro-parameters: kn, ks [N/m] (paper: 1e10) and friction [-] (paper: 0.7).
        """
        if not isinstance(role, str) or not role:
            raise ValueError(f"role must be a non-empty string, got {role!r}")
        if role in self.body_roles():
            raise ValueError(f"a wall body with role {role!r} exists already; remove it first")
        tri = np.asarray(facets_m, dtype=np.float64)
        if tri.ndim != 3 or tri.shape[1:] != (3, 3) or tri.shape[0] == 0:
            raise ValueError(f"facets_m of {role!r} must have shape (F, 3, 3) with F >= 1, got {tri.shape}")
        if not np.all(np.isfinite(tri)):
            raise ValueError(f"facets_m of {role!r} contains non-finite values")
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        scale = max(float(np.ptp(tri.reshape(-1, 3), axis=0).max()), 1e-12)
        if np.any(area <= 1e-12 * scale * scale):
            f = int(np.argmin(area))
            raise ValueError(f"facet {f} of wall body {role!r} has zero area ({area[f]:.3g} m^2): its corners are collinear")
        for name, v in (("kn", kn), ("ks", ks)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} of wall body {role!r} must be > 0 N/m, got {v!r}")
        if not (math.isfinite(friction) and friction >= 0):
            raise ValueError(f"friction of wall body {role!r} must be >= 0, got {friction!r}")
        try:
            b = self._bodies.index(None)
        except ValueError:
            raise BufferOverflowError(f"at most {self.MAX_BODIES} wall bodies at once; remove one first") from None
        self._pull_facets()
        if self._nf + tri.shape[0] > self.s.facet_capacity:
            raise BufferOverflowError(
                f"facet capacity {self.s.facet_capacity} exceeded by wall body {role!r} ({tri.shape[0]} facets, "
                f"{self._nf} present); create the Simulation with a larger facet_capacity"
            )
        self._bodies[b] = {"role": role, "kn": float(kn), "ks": float(ks), "friction": float(friction)}
        self._facets = np.concatenate([self._facets, tri])
        self._facet_body = np.concatenate([self._facet_body, np.full(tri.shape[0], b, dtype=np.int32)])
        self.s.body_kn[b] = float(kn)
        self.s.body_ks[b] = float(ks)
        self.s.body_mu[b] = float(friction)
        self.s.clear_body_history(self.n, b)
        self._body_velocity[b] = np.asarray(velocity_m_s, dtype=np.float64)
        self._push_facets()
        self._needs_rebuild = True
        return b

    def remove_wall_body(self, role: str) -> None:
        b = self.body_index(role)
        self._pull_facets()
        keep = self._facet_body != b
        self._facets = self._facets[keep]
        self._facet_body = self._facet_body[keep]
        self._bodies[b] = None
        self._body_velocity[b] = 0.0
        if self._servo is not None and self._servo[0] == b:
            self.clear_servo()
        self.s.clear_body_history(self.n, b)
        self._push_facets()
        self._needs_rebuild = True

    def body_roles(self) -> list[str]:
        return [b["role"] for b in self._bodies if b is not None]

    def body_index(self, role: str) -> int:
        for i, b in enumerate(self._bodies):
            if b is not None and b["role"] == role:
                return i
        raise KeyError(f"no wall body with role {role!r}; present: {self.body_roles()}")

    def body_info(self, role: str) -> BodyInfo:
        b = self.body_index(role)
        d = self._bodies[b]
        return BodyInfo(role, b, d["kn"], d["ks"], d["friction"])

    def set_body_velocity(self, role: str, velocity_m_s) -> None:
        """Prescribe the translational velocity [m/s] of a wall body from the next step on."""
        v = np.asarray(velocity_m_s, dtype=np.float64)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"velocity_m_s of {role!r} must be 3 finite numbers, got {velocity_m_s!r}")
        self._body_velocity[self.body_index(role)] = v

    def body_velocity(self, role: str) -> np.ndarray:
        return self._body_velocity[self.body_index(role)].copy()

    def set_servo(self, role: str, config, travel_limit_m: float = math.inf) -> None:
        """Let the stepping kernels drive wall body ``role`` by the stress servo ``config``
        (a :class:`~taichi_cbr.engine.servo.ServoConfig`): every ``config.update_interval`` steps the
        body's velocity is set from its load (paper eq. 18-23), without a launch per update; with
        ``config.mass_kg`` the body is a dead weight of that mass instead, loaded with
        ``target_stress_Pa x area_m2`` and moved by it and the balls every step.
        ``travel_limit_m``: the body never moves further than this along the axis [m].
        The body's current velocity is kept until the first update."""
        if not isinstance(config, ServoConfig):
            raise TypeError(f"config must be a ServoConfig, got {type(config).__name__}")
        if not travel_limit_m >= 0:
            raise ValueError(f"travel_limit_m must be >= 0 m, got {travel_limit_m!r}")
        b = self.body_index(role)
        st = self._constants
        cfg = np.zeros(st.SERVO_CFG_SIZE)
        cfg[st.SERVO_AXIS: st.SERVO_AXIS + 3] = config.axis
        cfg[st.SERVO_TARGET] = config.target_stress_Pa
        cfg[st.SERVO_AREA] = config.area_m2
        cfg[st.SERVO_ALPHA] = config.alpha
        cfg[st.SERVO_MAX_SPEED] = config.max_speed_m_s
        cfg[st.SERVO_TOLERANCE] = config.tolerance
        cfg[st.SERVO_INTERVAL] = int(config.update_interval)
        cfg[st.SERVO_TRAVEL_LIMIT] = min(float(travel_limit_m), 1e300)
        cfg[st.SERVO_MASS] = 0.0 if config.mass_kg is None else float(config.mass_kg)  # > 0: a dead weight
        self.s.servo_cfg.from_numpy(cfg)
        self.s.servo_out.from_numpy(np.zeros(7))
        self.s.servo_body[None] = b
        self._servo = (b, config)

    def clear_servo(self) -> None:
        """Stop the kernel servo; the body keeps its last velocity."""
        if self._servo is not None:
            self.s.servo_body[None] = -1
            self._servo = None

    def servo_state(self) -> dict:
        """The kernel servo after its last update: stress [Pa], speed along the axis [m/s],
        contacts, held, travel along the axis since set [m], steps since set, peak stress [Pa]."""
        if self._servo is None:
            raise RuntimeError("no servo is set (Simulation.set_servo)")
        out = self.s.servo_out.to_numpy()
        st = self._constants
        return {"stress_Pa": float(out[st.SERVO_STRESS]), "speed_m_s": float(out[st.SERVO_SPEED]),
                "contacts": int(out[st.SERVO_CONTACTS]), "held": bool(out[st.SERVO_HELD]),
                "travel_m": float(out[st.SERVO_TRAVEL]), "steps": int(out[st.SERVO_STEPS]),
                "peak_stress_Pa": float(out[st.SERVO_PEAK])}

    def translate_body(self, role: str, displacement_m) -> None:
        """Move a wall body at once by ``displacement_m`` [m] (no velocity is implied)."""
        b = self.body_index(role)
        self._pull_facets()
        self._facets[self._facet_body == b] += np.asarray(displacement_m, dtype=np.float64)
        self._push_facets()
        self._needs_rebuild = True

    def body_facets(self, role: str) -> np.ndarray:
        """Current facet corners of a body, (F, 3, 3) [m]."""
        b = self.body_index(role)
        self._pull_facets()
        return self._facets[self._facet_body == b].copy()

    def body_load(self, role: str) -> BodyLoad:
        """Force the balls exerted on a body in the last step [N], its contact count and mean kn."""
        b = self.body_index(role)
        out = self._body_out()
        nc = int(round(out[b, 3]))
        return BodyLoad(out[b, :3].copy(), nc, float(out[b, 4] / nc) if nc else 0.0)

    def body_force(self, role: str) -> np.ndarray:
        return self.body_load(role).force_N

    def _body_out(self) -> np.ndarray:
        if not self._loads_valid:
            self.s.reduce_body_forces(self._n_wall)
            self._loads_cache = self.s.body_out.to_numpy()
            self._loads_valid = True
        return self._loads_cache

    def _pull_facets(self) -> None:
        """Refresh the host copy of facet corners from the device (walls may have moved)."""
        if self._nf:
            v0 = self.s.fv0.to_numpy()[: self._nf]
            v1 = self.s.fv1.to_numpy()[: self._nf]
            v2 = self.s.fv2.to_numpy()[: self._nf]
            self._facets = np.stack([v0, v1, v2], axis=1)

    def _push_facets(self) -> None:
        order = np.argsort(self._facet_body, kind="stable")  # facets grouped by body
        self._facets = self._facets[order]
        self._facet_body = self._facet_body[order]
        self._nf = len(self._facet_body)
        cap = self.s.facet_capacity
        for c, field in enumerate((self.s.fv0, self.s.fv1, self.s.fv2)):
            data = np.zeros((cap, 3))
            data[: self._nf] = self._facets[:, c]
            field.from_numpy(data)
        fb = np.zeros(cap, dtype=np.int32)
        fb[: self._nf] = self._facet_body
        self.s.facet_body.from_numpy(fb)

    # ------------------------------------------------------------------ stepping
    def rebuild(self) -> None:
        """Rebuild the neighbour list and the wall-candidate lists now."""
        s = self.s
        n = self.n
        started = time.perf_counter()
        if self._list_steps > 0:
            self._step_times_s.append(self._list_stepping_s / self._list_steps)
        if self._list_ended:
            self._adapt_skin()
        self._list_ended = False
        self._list_steps = 0
        self._list_stepping_s = 0.0
        self._needs_rebuild = False
        self._body_disp_since_build = 0.0
        self.rebuild_count += 1
        if n == 0:
            self.s.n_half[None] = 0
            return
        skin = self.skin_m
        s.bounding_box(n)
        box = s.box.to_numpy()
        lo = box[:3] - 1e-9
        extent = np.maximum(box[3:] - lo, 1e-9)
        h = 2.0 * self._r_max + skin
        while True:
            dims = np.maximum(np.floor(extent / h).astype(np.int64) + 1, 1)
            if int(np.prod(dims)) <= self.config.max_grid_cells:
                break
            h *= 1.25
        ncell = int(np.prod(dims))
        if ncell > self.lb.cell_capacity:
            self._grow_lists(cell_capacity=max(ncell, 2 * self.lb.cell_capacity))
        origin = lo.tolist()
        inv_h = 1.0 / h
        dims_t = [int(d) for d in dims]
        s.save_old_list(self.lb, n)
        s.sort_by_cell(self.lb, n, ncell, origin, inv_h, dims_t)
        s.permute_balls(n)
        total = s.count_neighbours(self.lb, n, skin, self._r_max, origin, inv_h, dims_t)
        if total > self.lb.pair_capacity:
            self._grow_lists(pair_capacity=2 * total, what="neighbour pairs", needed=total)
        s.fill_neighbours(self.lb, n, skin, self._r_max, origin, inv_h, dims_t)
        grid = (origin, inv_h, dims_t)
        if self._nf:
            listed = s.bin_facets(self.lb, self._nf, ncell, self._r_max + skin, self.lb.wall_capacity, *grid)
            if listed > self.lb.wall_capacity:
                self._grow_lists(wall_capacity=2 * listed, what="facets by grid cell", needed=listed)
                s.bin_facets(self.lb, self._nf, ncell, self._r_max + skin, self.lb.wall_capacity, *grid)
            self._n_wall = s.count_wall_candidates(self.lb, n, skin, *grid)
            total_w = s.wcand_start[self._n_wall] if self._n_wall else 0
            if total_w > self.lb.wall_capacity:
                self._grow_lists(wall_capacity=2 * total_w, what="ball-facet candidates", needed=total_w)
        else:
            self._n_wall = 0
            s.wall_slot.fill(-1)
            s.wcand_start.fill(0)
        s.fill_wall_candidates(self.lb, n, self._n_wall, skin, *grid)
        if s.index_pairs(self.lb, n):
            raise RuntimeError("neighbour list is not symmetric (internal error)")
        self._rebuild_times_s.append(time.perf_counter() - started)
        self._list_life = self._wanted_list_life()

    def _grow_lists(self, pair_capacity=None, wall_capacity=None, cell_capacity=None, what="grid cells",
                    needed=None) -> None:
        old = self.lb
        if not self.config.grow_buffers and (pair_capacity or wall_capacity):
            raise BufferOverflowError(
                f"{what} buffer overflow: {needed} entries needed, capacity "
                f"{old.pair_capacity if pair_capacity else old.wall_capacity}; enable EngineConfig.grow_buffers "
                f"or raise neighbours_per_ball"
            )
        new = self._st.acquire_lists(pair_capacity or old.pair_capacity, wall_capacity or old.wall_capacity,
                                     cell_capacity or old.cell_capacity, old.history_size)
        # everything already written (this rebuild's lists so far, the saved previous list, the grid)
        for name in self._st.LIST_FIELDS:
            src = getattr(old, name).to_numpy()
            dst = getattr(new, name).to_numpy()
            k = min(len(src), len(dst))
            dst[:k] = src[:k]
            getattr(new, name).from_numpy(dst)
        self.lb = new
        self._pool_handles["lists"] = new
        self._st.release_lists(old)
        self.buffer_growths += 1

    def run(self, n_steps: int, callback=None, callback_interval: int = 1) -> None:
        """Advance ``n_steps`` time steps; ``callback(sim)`` every ``callback_interval`` steps.

        On a CPU many steps run per kernel launch (until the neighbour list goes stale or the
        next callback is due): on one thread for models below ``EngineConfig.parallel_threshold``
        balls, otherwise by a team of the Taichi threads: the thread count given at start-up, or,
        left automatic, the team size whose measured throughput is best at the moment (one
        thread on a busy machine; :mod:`taichi_cbr.engine.threads`). On a GPU one launch per step.
        """
        self._advance(int(n_steps), callback, callback_interval, None)

    def run_recording(self, n_steps: int, *roles: str) -> np.ndarray:
        """Advance ``n_steps`` steps; the load on each wall body of ``roles`` (at most RECORD_SLOTS, 3) after
        every step, shape (n_steps, len(roles), 5).

        Columns: Fx, Fy, Fz [N], contacts, sum of contact kn [N/m] (as :meth:`body_load`).
        Recorded inside the stepping kernel: a per-step record costs no launch per step.
        """
        if not 1 <= len(roles) <= self._constants.RECORD_SLOTS:
            raise ValueError(f"record 1 to {self._constants.RECORD_SLOTS} wall bodies, got {roles!r}")
        bodies = [self.body_index(role) for role in roles] + [-1] * (self._constants.RECORD_SLOTS - len(roles))
        records = np.zeros((max(int(n_steps), 0), self._constants.RECORD_SLOTS, 5))
        self._advance(int(n_steps), None, 1, (bodies, records))
        return records[:, : len(roles)]

    def _advance(self, n_steps: int, callback, callback_interval: int, record) -> None:
        if n_steps <= 0:
            return
        dt = self.dt
        if self._dt is not None:
            self._check_dt(dt)
        s = self.s
        cfg = self.config
        params = (dt, cfg.normal_damping_ratio, cfg.local_damping, *self._gravity.tolist())
        if params != getattr(self, "_params_on_device", None):
            data = np.zeros(8)
            data[: len(params)] = params
            s.params.from_numpy(data)
            self._params_on_device = params
        moving = bool(np.any(self._body_velocity != 0.0)) or self._servo is not None
        if self._velocity_dirty():
            s.body_vel.from_numpy(self._body_velocity)
        body_speed = float(np.max(np.linalg.norm(self._body_velocity, axis=1))) if moving else 0.0
        if self._servo is not None:  # the kernel servo may speed its body up to its limit
            body_speed = max(body_speed, self._servo[1].max_speed_m_s)
        per_step = self._arch != "cpu" or self.one_launch_per_step
        interval = int(callback_interval) if callback is not None else n_steps
        done = 0
        while done < n_steps:
            if self._needs_rebuild:
                self.rebuild()
            skin = self.skin_m  # the current list's (an adaptive skin changes at rebuilds)
            next_stop = min(n_steps, (done // interval + 1) * interval)
            life_left = self._list_life_left()
            if life_left is not None:
                next_stop = min(next_stop, done + life_left)
            launched = time.perf_counter()
            if per_step:
                k = 1
                max_disp = math.sqrt(s.step(self.lb, self.n, self._nf, int(moving), self._n_wall))
                self._body_disp_since_build += body_speed * dt
                if record is not None:
                    for slot, b in enumerate(record[0]):
                        if b >= 0:
                            record[1][done, slot] = s.body_load_of(self._n_wall, b).to_numpy()
            else:
                team, most = 1, None
                if self.n >= cfg.parallel_threshold and _TEAM_LIMIT[0] > 1:
                    team, most = self.team_chooser.choose()
                    team = min(team, _TEAM_LIMIT[0], self._team_size)  # never more than Taichi runs
                stop = next_stop if most is None else min(next_stop, done + most)
                args = (self.lb, self.n, self._nf, int(moving))
                bodies, records = record if record is not None else (self._no_record_bodies, self._no_record)
                tail = (stop - done, skin, self._body_disp_since_build, body_speed * dt, self._n_wall, bodies,
                        records, done if record is not None else 0)
                k = s.step_team(*args, team, *tail) if team > 1 else s.step_serial(*args, *tail)
                start_failed = k < 0
                if start_failed:  # the threads did not start together; nothing was changed
                    _TEAM_START_FAILURES[0] += 1
                    if _TEAM_START_FAILURES[0] >= TEAM_START_TRIES:
                        _TEAM_LIMIT[0] = 1
                        warnings.warn(f"the {team} CPU threads of a stepping team did not start together "
                                      f"{TEAM_START_TRIES} launches in a row; stepping on one thread from now on",
                                      RuntimeWarning, stacklevel=2)
                    k = s.step_serial(*args, *tail)  # this launch on one thread
                elif team > 1:
                    _TEAM_START_FAILURES[0] = 0
                self._body_disp_since_build += body_speed * dt * k
                max_disp = math.sqrt(s.max_disp2[None])
                if most is not None:  # a team launch that ended after a long wait says the machine is busy
                    waited = start_failed or (team > 1 and int(s.team_sync[3]) != self._constants.TEAM_NOT_SLOW)
                    self.team_chooser.record(team, k, time.perf_counter() - launched, waited=waited)
            self._list_stepping_s += time.perf_counter() - launched
            done += k
            self._list_steps += k
            self.step_count += k
            # time = the time at the last change of step + dt x the steps since: the same to the
            # last bit however the steps were split into launches
            if self._time_origin is None or self._time_origin[2] != dt or self._time_origin[3] != self.time_s:
                self._time_origin = [self.time_s, 0, dt, self.time_s]
            self._time_origin[1] += k
            self.time_s = self._time_origin[0] + dt * self._time_origin[1]
            self._time_origin[3] = self.time_s
            self._loads_valid = False
            if 2.0 * max_disp >= skin or max_disp + self._body_disp_since_build >= skin:
                self._needs_rebuild = True
                self._list_ended = True
            elif life_left is not None and self._list_steps >= 2 * self._list_life:
                self._needs_rebuild = True  # outlived its life: rebuild with a smaller skin
                self._list_ended = True
            if callback is not None and done % interval == 0:
                callback(self)
        if self._servo is not None:  # the kernel changed the servo body's velocity
            self._body_velocity[:] = s.body_vel.to_numpy()
            self._last_pushed_velocity = self._body_velocity.copy()

    def _velocity_dirty(self) -> bool:
        last = getattr(self, "_last_pushed_velocity", None)
        if last is None or not np.array_equal(last, self._body_velocity):
            self._last_pushed_velocity = self._body_velocity.copy()
            return True
        return False

    # ------------------------------------------------------------------ reductions
    def _field(self, name: str) -> np.ndarray:
        """Per-ball field in stable-id order (host copy)."""
        data = getattr(self.s, name).to_numpy()
        idx = self.s.index_of_id.to_numpy()[: self.n]
        return data[idx]

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy of all balls [J]."""
        from taichi_cbr.engine.quantities import kinetic_energy

        return kinetic_energy(self._field("mass"), self._field("vel"), self._field("inertia"), self._field("omega"))

    def contact_count(self) -> int:
        """Number of touching pairs: ball-ball + ball-wall (from the last step)."""
        c = self._field("ball_contacts")
        return int((c.sum() + self._wall_contact_total()) // 2) if self.n else 0

    def _wall_contact_total(self) -> int:
        out = self._body_out()
        return int(round(out[:, 3].sum()))

    def ball_ball_contacts(self) -> int:
        return (int(self._field("ball_contacts").sum()) - self._wall_contact_total()) // 2 if self.n else 0

    def ball_wall_contacts(self) -> int:
        return self._wall_contact_total()

    def coordination_number(self) -> float:
        """Mean contacts per ball, ball-ball and ball-wall contacts both counted [-]."""
        return float(self._field("ball_contacts").mean()) if self.n else 0.0

    def unbalanced_force_ratio(self) -> float:
        """Mean unbalanced force / mean contact force (PFC's ratio) [-]."""
        from taichi_cbr.engine.quantities import unbalanced_force_ratio

        return unbalanced_force_ratio(self._field("force"), self._field("mass"), self._gravity,
                                      self._field("ball_force_sum"), self._field("ball_contacts"))

    def max_speed(self) -> float:
        return float(np.sqrt(self.s.max_speed2[None])) if self.n else 0.0

    def porosity_in_cylinder(self, radius_m: float, z_min_m: float, z_max_m: float,
                             centre_xy_m=(0.0, 0.0)) -> float:
        """Porosity of the vertical cylinder (radius, z range) [-]; see :func:`quantities.porosity_in_cylinder`."""
        from taichi_cbr.engine.quantities import porosity_in_cylinder

        return porosity_in_cylinder(self._field("pos"), self._field("radius"), radius_m, z_min_m, z_max_m, centre_xy_m)

    def positions(self) -> np.ndarray:
        return self._field("pos")

    def radii(self) -> np.ndarray:
        return self._field("radius")

    def velocities(self) -> np.ndarray:
        return self._field("vel")

    def neighbour_pairs(self) -> np.ndarray:
        """Pairs (id_i < id_j) currently in the Verlet neighbour list, sorted, shape (P, 2)."""
        if self._needs_rebuild:
            self.rebuild()
        n = self.n
        start = self.s.nbr_start.to_numpy()[: n + 1]
        total = int(start[n])
        ids = self.s.ball_id.to_numpy()[:n]
        nbr = self.lb.nbr_index.to_numpy()[:total]
        owner = np.repeat(np.arange(n), np.diff(start))
        a, b = ids[owner], ids[nbr]
        keep = a < b
        pairs = np.stack([a[keep], b[keep]], axis=1)
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]

    # ------------------------------------------------------------------ snapshot
    def snapshot(self) -> dict:
        """Full state as plain numpy (docs/snapshot-format.md, :mod:`taichi_cbr.engine.snapshot`);
        balls in stable-id order."""
        n = self.n
        st = self.s
        idx = st.index_of_id.to_numpy()[:n]
        get = lambda name: getattr(st, name).to_numpy()[idx]  # noqa: E731
        wall_history = st.wall_history.to_numpy()[idx].reshape(n, self.MAX_BODIES, -1)
        snap = {
            "format": SNAPSHOT_FORMAT,
            "time": self.time_s,
            "step": self.step_count,
            "contact_model": self.contact_model.name,
            "contact_parameters": self.config.contact_parameter_values(),
            "contact_history_names": list(self.contact_model.report_history()),
            "ball_position": get("pos"), "ball_velocity": get("vel"), "ball_angular_velocity": get("omega"),
            "ball_radius": get("radius"), "ball_mass": get("mass"), "ball_inertia": get("inertia"),
            "ball_kn": get("kn"), "ball_ks": get("ks"), "ball_friction": get("mu"), "ball_class": get("cls"),
            "ball_contact_force_magnitude": get("ball_force_sum"),
            "wall_contact_shear": wall_history[:, :, :3].copy(),
            "wall_contact_history": wall_history,
        }
        snap.update(self._pair_contacts(idx))
        snap.update(self._wall_contacts(idx))
        self._pull_facets()
        snap["facet_vertices"] = self._facets.copy()
        snap["facet_body"] = self._facet_body.copy()
        snap["body_roles"] = [b["role"] if b is not None else "" for b in self._bodies]
        snap["body_kn"] = np.array([b["kn"] if b else 0.0 for b in self._bodies])
        snap["body_ks"] = np.array([b["ks"] if b else 0.0 for b in self._bodies])
        snap["body_friction"] = np.array([b["friction"] if b else 0.0 for b in self._bodies])
        snap["body_velocity"] = self._body_velocity.copy()
        snap["body_force"] = self._body_out()[:, :3].copy() if self.step_count else np.zeros((self.MAX_BODIES, 3))
        snap["gravity"] = self._gravity.copy()
        snap["dt"] = self._dt
        return snap

    def contact_forces(self) -> dict:
        """The part of :meth:`snapshot` a load measure needs, at about half its cost: the keys
        ``ball_position``, ``ball_radius``, ``contact_pairs``, ``contact_shear_force``,
        ``contact_normal_force``, ``contact_history``, ``wall_contact_force`` and
        ``wall_contact_point``, with the same values."""
        n = self.n
        idx = self.s.index_of_id.to_numpy()[:n]
        out = {"ball_position": self.s.pos.to_numpy()[idx], "ball_radius": self.s.radius.to_numpy()[idx]}
        out.update(self._pair_contacts(idx))
        out.update(self._wall_contacts(idx))
        return out

    def _pair_contacts(self, idx: np.ndarray) -> dict:
        """Ball pairs that touched in the last step or keep a history, from the kernels' results.

        Normal force on i = the pair's force on i (``pair_force``) minus its shear force (the
        first three history values); zero for a pair not evaluated since the last restore.
        """
        n = self.n
        h = self.s.history_size
        empty = {"contact_pairs": np.zeros((0, 2), np.int32), "contact_shear_force": np.zeros((0, 3)),
                 "contact_normal_force": np.zeros((0, 3)), "contact_history": np.zeros((0, h))}
        if n == 0:
            return empty
        start = self.s.nbr_start.to_numpy()[: n + 1]
        total = int(start[n])
        if total == 0:
            return empty
        lb = self.lb
        nbr = lb.nbr_index.to_numpy()[:total]
        history = lb.nbr_history.to_numpy()[:total].reshape(total, h)
        fn = lb.pair_fn.to_numpy()[:total]
        force = lb.pair_force.to_numpy()[:total]
        owner = np.repeat(np.arange(n), np.diff(start))
        ids = self.s.ball_id.to_numpy()[:n]
        evaluated = fn >= 0.0
        keep = (ids[owner] < ids[nbr]) & (evaluated | np.any(history != 0.0, axis=1))
        o, j = owner[keep], nbr[keep]
        shear = history[keep, :3]
        normal = np.where(evaluated[keep, None], force[keep] - shear, 0.0)
        order = np.lexsort((ids[j], ids[o]))
        return {
            "contact_pairs": np.stack([ids[o], ids[j]], axis=1)[order].astype(np.int32),
            "contact_shear_force": shear[order],
            "contact_normal_force": normal[order],
            "contact_history": history[keep][order],
        }

    def _wall_contacts(self, idx: np.ndarray) -> dict:
        """Per ball and wall body: the force of the last step on the ball and the touching point."""
        n, nb = self.n, self.MAX_BODIES
        force = np.zeros((n, nb, 3))
        point = np.zeros((n, nb, 3))
        n_wall = self._n_wall if self.step_count else 0
        if n and n_wall:
            balls = self.s.wall_ball.to_numpy()[:n_wall]
            on_wall = self.s.wb_force.to_numpy()[:n_wall]
            touching = self.s.wb_kn.to_numpy()[:n_wall] > 0.0
            where = self.s.wb_point.to_numpy()[:n_wall]
            ids = self.s.ball_id.to_numpy()[balls]
            force[ids] = np.where(touching[..., None], -on_wall, 0.0)
            point[ids] = np.where(touching[..., None], where, 0.0)
        return {"wall_contact_force": force, "wall_contact_point": point}

    def restore(self, snap: dict, *, keep_servo: bool = True) -> None:
        """Replace the whole state by a snapshot (continuation is bit-for-bit identical).

        A snapshot of another contact model is accepted: the histories it has are kept (the
        shear force always), values the model keeps and the snapshot lacks start at zero (a
        warning says which are dropped when the snapshot has more).

        The kernel servo (:meth:`set_servo`) is no part of a snapshot. With ``keep_servo`` (the
        default) a servo set on this simulation stays set when the snapshot has its wall body
        (the same index and role): its configuration, its travel limit, and its state since it
        was set (travel, steps, peak stress, last update; :meth:`servo_state`), so that balls
        replaced under a servo-driven wall (:meth:`replace_balls`, particle crushing,
        :meth:`reserve_balls`) go on under the same control. Without its body in the snapshot,
        or with ``keep_servo=False``, the servo is cleared.
        """
        check_format(snap)
        n = len(snap["ball_radius"])
        if n > self._capacity:
            raise BufferOverflowError(f"snapshot has {n} balls, capacity is {self._capacity}")
        s = self.s
        hsize = s.history_size
        model_in_snap = str(snap.get("contact_model", "linear"))
        if model_in_snap != self.contact_model.name:
            names = snap.get("contact_history_names")
            kept = len(names) if names is not None else 3
            if kept > hsize:
                warnings.warn(f"snapshot of contact model {model_in_snap!r} restored into a "
                              f"{self.contact_model.name!r} simulation: {kept - hsize} history values per contact "
                              f"are dropped", RuntimeWarning, stacklevel=2)
        roles = list(snap["body_roles"])
        if self._servo is not None:
            b = self._servo[0]
            if not keep_servo or b >= len(roles) or roles[b] != self._bodies[b]["role"]:
                self.clear_servo()
        cap = s.ball_capacity

        def pad(a, shape_tail=()):
            out = np.zeros((cap,) + shape_tail, dtype=a.dtype)
            out[:n] = a
            return out

        for field, key in (("pos", "ball_position"), ("vel", "ball_velocity"), ("omega", "ball_angular_velocity")):
            getattr(s, field).from_numpy(pad(np.asarray(snap[key], dtype=np.float64), (3,)))
        for field, key in (("radius", "ball_radius"), ("mass", "ball_mass"), ("inertia", "ball_inertia"),
                           ("kn", "ball_kn"), ("ks", "ball_ks"), ("mu", "ball_friction")):
            getattr(s, field).from_numpy(pad(np.asarray(snap[key], dtype=np.float64)))
        s.cls.from_numpy(pad(np.asarray(snap["ball_class"], dtype=np.int32)))
        s.ball_id.from_numpy(pad(np.arange(n, dtype=np.int32)))
        s.index_of_id.from_numpy(pad(np.arange(n, dtype=np.int32)))
        wall_history = history_values(snap, "wall_contact_history", "wall_contact_shear", hsize, (n, self.MAX_BODIES))
        s.wall_history.from_numpy(pad(wall_history, wall_history.shape[1:]))
        s.ball_force_sum.fill(0.0)
        s.ball_contacts.fill(0)
        s.force.fill(0.0)
        s.torque.fill(0.0)
        self.n = n
        self._critical_cache = None
        self.time_s = float(snap["time"])
        self.step_count = int(snap["step"])
        self._dt = snap.get("dt")
        self._gravity = np.asarray(snap["gravity"], dtype=np.float64)
        r = np.asarray(snap["ball_radius"])
        self._r_min = float(r.min()) if n else math.inf
        self._r_max = float(r.max()) if n else 0.0
        start, partner, sh = neighbour_lists(snap, hsize, cap)
        if len(partner) > self.lb.pair_capacity:
            self._grow_lists(pair_capacity=int(len(partner) * 1.3) + 16, what="neighbour pairs", needed=len(partner))
        s.nbr_start.from_numpy(start)
        nbr = np.zeros(self.lb.pair_capacity, dtype=np.int32)
        nbr[: len(partner)] = partner
        self.lb.nbr_index.from_numpy(nbr)
        shr = np.zeros((self.lb.pair_capacity, hsize))
        shr[: len(partner)] = sh
        self.lb.nbr_history.from_numpy(shr)
        # walls
        self._bodies = [None] * self.MAX_BODIES
        for b, role in enumerate(roles):
            if role:
                self._bodies[b] = {"role": role, "kn": float(snap["body_kn"][b]), "ks": float(snap["body_ks"][b]),
                                   "friction": float(snap["body_friction"][b])}
                s.body_kn[b] = float(snap["body_kn"][b])
                s.body_ks[b] = float(snap["body_ks"][b])
                s.body_mu[b] = float(snap["body_friction"][b])
        self._facets = np.asarray(snap["facet_vertices"], dtype=np.float64).reshape(-1, 3, 3)
        self._facet_body = np.asarray(snap["facet_body"], dtype=np.int32)
        self._nf = len(self._facet_body)
        self._push_facets()
        self._body_velocity = np.asarray(snap["body_velocity"], dtype=np.float64).copy()
        self._last_pushed_velocity = None
        self.s.wall_slot.fill(-1)
        self._n_wall = 0
        self._loads_valid = False
        self._needs_rebuild = True

    @classmethod
    def from_snapshot(cls, snap: dict, config: EngineConfig | None = None, *, ball_capacity: int | None = None,
                      facet_capacity: int | None = None, **kwargs) -> "Simulation":
        """A new simulation holding the state of ``snap`` (:meth:`restore`); ``config`` and the other
        arguments as :class:`Simulation`'s, the capacities by default those the snapshot needs."""
        n = len(snap["ball_radius"])
        sim = cls(config, ball_capacity=ball_capacity or max(n, 1),
                  facet_capacity=facet_capacity or max(2048, len(snap["facet_body"]) + 512), **kwargs)
        sim.restore(snap)
        return sim
