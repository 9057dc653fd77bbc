"""Taichi state of the DEM engine: every field and every kernel, owned by one object.

:class:`DemState` holds the per-ball, per-facet and per-body fields; :class:`ListBuffers`
holds the buffers whose size is only known at a neighbour-list rebuild (neighbour pairs,
ball-facet candidates, grid cells). When a list buffer is too small the host replaces the
:class:`ListBuffers` object by a larger one (kernels take it as a template argument and are
compiled again for the new size); nothing is ever dropped silently.

Only :class:`~taichi_cbr.engine.simulation.Simulation` calls these kernels.

Contact physics: a :class:`DemState` is built for one contact model
(:mod:`taichi_cbr.contact`), whose ``contact`` function every ball-ball and ball-wall contact
calls; its kernels are compiled for that model only. A contact keeps ``history_size`` values
of history (the first three: the shear force on ball i).

Determinism: each pair is evaluated once and writes its force to both of its list entries;
the force on a ball is summed over its neighbour list sorted by the partner's stable id, and
wall-body forces over wall balls in id order, with no floating-point atomics, so a run is
bit-for-bit reproducible whatever the thread count, the memory order of the balls or the
moments at which the neighbour list is rebuilt.

The kernels live in three mixins, by seam: :mod:`~taichi_cbr.engine.stepping` (one time
step: pair forces, the per-ball sum and motion, walls, the kernel servo; the stepping
kernels), :mod:`~taichi_cbr.engine.neighbours` (the neighbour-list rebuild) and
:mod:`~taichi_cbr.engine.facets` (triangle-facet walls); their constants and grid helpers are
in :mod:`~taichi_cbr.engine.constants`.

Stepping: :meth:`DemState.step_team` runs many steps per launch on a team of CPU threads
that meet at spin barriers, :meth:`DemState.step_serial` the same on the calling thread,
:meth:`DemState.step` one step per launch (GPU). All three give identical trajectories.
"""

import taichi as ti

from taichi_cbr.engine.constants import (
    MAX_BODIES,
    PERSISTENT_INT_FIELDS,
    PERSISTENT_SCALAR_FIELDS,
    PERSISTENT_VECTOR_FIELDS,
    SERVO_CFG_SIZE,
    TEAM_SLOW_POLLS,
    vec3,
)
from taichi_cbr.engine.facets import FacetKernels
from taichi_cbr.engine.neighbours import NeighbourKernels
from taichi_cbr.engine.stepping import SteppingKernels

def _interleaved(builder, length: int, *dtypes):
    """Fields of ``length`` entries laid out side by side (array of structs), so that one cache
    line brings every field of an entry; ``dtypes`` are scalar types or vector types."""
    made = [ti.field(d) if d in (ti.i32, ti.f64) else ti.Vector.field(d.n, d.dtype) for d in dtypes]
    builder.dense(ti.i, length).place(*made)
    return made


# every field of ListBuffers, copied over when the buffers are replaced by larger ones
LIST_FIELDS = ("nbr_index", "nbr_mirror", "nbr_kn", "nbr_ks", "nbr_mu", "nbr_history", "pair_fn", "pair_force",
               "pair_moment", "half_entry", "half_owner", "old_index", "old_history", "wcand_facet", "cell_count",
               "cell_start", "cell_facet_start", "cell_facet")


@ti.data_oriented
class ListBuffers:
    """Rebuild-sized buffers: neighbour pairs (current and previous), wall candidates, grid."""

    def __init__(self, pair_capacity: int, wall_capacity: int, cell_capacity: int, history_size: int = 3):
        self.history_size = int(history_size)
        history_t = ti.types.vector(self.history_size, ti.f64)
        self.pair_capacity = int(pair_capacity)
        self.wall_capacity = int(wall_capacity)
        self.cell_capacity = int(cell_capacity)
        fb = ti.FieldsBuilder()
        # per entry of the neighbour list, read together by the pair loop: partner, the partner's
        # entry of the same pair, pair micro-parameters (series kn, ks, pair friction; set at each
        # rebuild) and contact history (kept at the owner entry). Each pair is evaluated once, by
        # the ball with the smaller stable id (its "owner entry").
        (self.nbr_index, self.nbr_mirror, self.nbr_kn, self.nbr_ks, self.nbr_mu,
         self.nbr_history) = _interleaved(fb, self.pair_capacity, ti.i32, ti.i32, ti.f64, ti.f64, ti.f64, history_t)
        # results of the last step per entry, read together by the per-ball sum: normal force
        # [N] (-1: not touching), force [N] and moment [N m] on the entry's ball
        self.pair_fn, self.pair_force, self.pair_moment = _interleaved(fb, self.pair_capacity, ti.f64, vec3, vec3)
        # owner entries as one flat list, and the ball that owns each
        self.half_entry, self.half_owner = _interleaved(fb, self.pair_capacity, ti.i32, ti.i32)
        self._tree = fb.finalize()
        self.old_index = ti.field(ti.i32, self.pair_capacity)
        self.old_history = ti.Vector.field(self.history_size, ti.f64, self.pair_capacity)
        self.wcand_facet = ti.field(ti.i32, self.wall_capacity)
        self.cell_count = ti.field(ti.i32, self.cell_capacity)
        self.cell_start = ti.field(ti.i32, self.cell_capacity + 1)
        # facets by grid cell (CSR, each cell's facets in facet order): the facets that may come
        # within reach of a ball centred in the cell (DemState.bin_facets)
        self.cell_facet_start = ti.field(ti.i32, self.cell_capacity + 1)
        self.cell_facet = ti.field(ti.i32, self.wall_capacity)


@ti.data_oriented
class DemState(SteppingKernels, NeighbourKernels, FacetKernels):
    """All Taichi fields of one simulation (capacities fixed at creation) and its contact ``model``."""

    def __init__(self, ball_capacity: int, facet_capacity: int, model):
        self.model = model
        self.history_size = model.history_size
        self.history_t = ti.types.vector(model.history_size, ti.f64)
        nb = self.ball_capacity = int(ball_capacity)
        nf = self.facet_capacity = int(facet_capacity)
        B = MAX_BODIES
        V = lambda shape: ti.Vector.field(3, ti.f64, shape)  # noqa: E731
        fb = ti.FieldsBuilder()
        # per-ball fields read together, interleaved: what the pair loop reads of both balls,
        # and what the per-ball update reads and writes
        self.pos, self.vel, self.omega, self.radius = _interleaved(fb, nb, vec3, vec3, vec3, ti.f64)
        (self.mass, self.inertia, self.kn, self.ks, self.mu, self.force, self.torque, self.pos_at_build,
         self.ball_force_sum, self.ball_contacts, self.wall_slot) = _interleaved(
            fb, nb, ti.f64, ti.f64, ti.f64, ti.f64, ti.f64, vec3, vec3, vec3, ti.f64, ti.i32, ti.i32)
        self._tree = fb.finalize()
        # persistent per-ball state (and its twin for re-ordering)
        for name in PERSISTENT_VECTOR_FIELDS:
            setattr(self, "_tmp_" + name, V(nb))
        for name in PERSISTENT_SCALAR_FIELDS:
            setattr(self, "_tmp_" + name, ti.field(ti.f64, nb))
        for name in PERSISTENT_INT_FIELDS:
            if not hasattr(self, name):
                setattr(self, name, ti.field(ti.i32, nb))
            setattr(self, "_tmp_" + name, ti.field(ti.i32, nb))
        # history of each ball's contact with each wall body
        self.wall_history = ti.Vector.field(self.history_size, ti.f64, (nb, B))
        self._tmp_wall_history = ti.Vector.field(self.history_size, ti.f64, (nb, B))
        self._persistent_pairs = [
            (getattr(self, name), getattr(self, "_tmp_" + name))
            for name in PERSISTENT_VECTOR_FIELDS + PERSISTENT_SCALAR_FIELDS + PERSISTENT_INT_FIELDS
        ]
        # per-ball work arrays
        self.index_of_id = ti.field(ti.i32, nb)
        self.counts = ti.field(ti.i32, nb)
        self.cell_of = ti.field(ti.i32, nb)
        self.perm = ti.field(ti.i32, nb)
        self.nbr_start = ti.field(ti.i32, nb + 1)
        # flat pair list offsets per owner ball: pairs touching at the rebuild, and the others
        self.touch_start = ti.field(ti.i32, nb + 1)
        self.apart_start = ti.field(ti.i32, nb + 1)
        self.touch_count = ti.field(ti.i32, nb)
        self.n_half = ti.field(ti.i32, shape=())  # number of pairs in the neighbour list
        self.n_touch = ti.field(ti.i32, shape=())  # of which touching at the last rebuild (listed first)
        # team stepping (step_team): arrival counter, failure flag, steps done, first barrier a member
        # waited long at (TEAM_NOT_SLOW: none); per-member maxima
        self.team_sync = ti.field(ti.i32, 4)
        self.team_slow_polls = ti.field(ti.i64, shape=())  # a wait this long at a step barrier ends the launch
        self.team_disp2 = ti.field(ti.f64, 64)
        self.team_speed2 = ti.field(ti.f64, 64)
        self.old_start = ti.field(ti.i32, nb + 1)
        self.wall_ball = ti.field(ti.i32, nb)
        self.wcand_start = ti.field(ti.i32, nb + 1)
        # per wall ball and body, from the last step: force on the body [N], contact normal
        # stiffness [N/m] (0: no contact), contact point on the wall [m]
        self.wb_force = V((nb, B))
        self.wb_kn = ti.field(ti.f64, (nb, B))
        self.wb_point = V((nb, B))
        # facets and wall bodies
        self.fv0 = V(nf)
        self.fv1 = V(nf)
        self.fv2 = V(nf)
        self.facet_body = ti.field(ti.i32, nf)
        # set at each neighbour-list rebuild (DemState.bin_facets): per facet its bounding box,
        # unit normal and plane offset [m]
        self.facet_lo = V(nf)
        self.facet_hi = V(nf)
        self.facet_normal = V(nf)
        self.facet_offset = ti.field(ti.f64, nf)
        self.body_vel = V(B)
        self.body_kn = ti.field(ti.f64, B)
        self.body_ks = ti.field(ti.f64, B)
        self.body_mu = ti.field(ti.f64, B)
        self.body_out = ti.field(ti.f64, (B, 5))
        # scalars (0-D fields, so Taichi reduces them thread-locally)
        self.max_disp2 = ti.field(ti.f64, shape=())   # largest squared displacement since build [m^2]
        self.max_speed2 = ti.field(ti.f64, shape=())  # largest squared speed in the last step [m^2/s^2]
        # stress servo of one wall body run inside the stepping kernels (Simulation.set_servo):
        # body (-1: none); settings (SERVO_AXIS..SERVO_TRAVEL_LIMIT); state after the last update:
        # stress [Pa], speed [m/s], contacts, held (0/1), travel along the axis [m], steps since
        # set, peak stress [Pa]
        self.servo_body = ti.field(ti.i32, shape=())
        self.servo_cfg = ti.field(ti.f64, SERVO_CFG_SIZE)
        self.servo_out = ti.field(ti.f64, 7)
        # step parameters: dt [s], normal damping ratio, local damping, gravity x, y, z [m/s^2]
        self.params = ti.field(ti.f64, 8)
        self.box = ti.field(ti.f64, 6)


# --------------------------------------------------------------------------- pools
# Taichi compiles the kernels of a data-oriented object once per object. Simulations created
# one after another in a process (tests, calibration sweeps) therefore borrow their state and
# list buffers from these pools instead of compiling everything again. Capacities are rounded
# up to powers of two so objects are reusable. A state is built for one contact model: the
# pool key names the model, and the model's parameter values are written when it is lent.
_STATE_POOL: dict = {}
_LIST_POOL: dict = {}


def round_capacity(value: int, minimum: int) -> int:
    return 1 << max(int(minimum), int(value) - 1).bit_length() if value > minimum else int(minimum)


def acquire_state(ball_capacity: int, facet_capacity: int, contact_model: str = "linear",
                  contact_parameters=None) -> DemState:
    from taichi_cbr.contact import make_model

    key = (round_capacity(ball_capacity, 64), round_capacity(facet_capacity, 512), contact_model)
    free = _STATE_POOL.setdefault(key, [])
    if free:
        state = free.pop()
        state.model.set_parameters(contact_parameters if contact_parameters is not None
                                   else state.model.Parameters())
        return state
    state = DemState(key[0], key[1], make_model(contact_model, contact_parameters))
    state.team_slow_polls[None] = TEAM_SLOW_POLLS
    return state


def release_state(state: DemState) -> None:
    _STATE_POOL.setdefault((state.ball_capacity, state.facet_capacity, state.model.name), []).append(state)


def acquire_lists(pair_capacity: int, wall_capacity: int, cell_capacity: int, history_size: int = 3) -> ListBuffers:
    key = (round_capacity(pair_capacity, 1024), round_capacity(wall_capacity, 256), round_capacity(cell_capacity, 4096),
           int(history_size))
    free = _LIST_POOL.setdefault(key, [])
    return free.pop() if free else ListBuffers(*key)


def release_lists(lists: ListBuffers) -> None:
    key = (lists.pair_capacity, lists.wall_capacity, lists.cell_capacity, lists.history_size)
    _LIST_POOL.setdefault(key, []).append(lists)
