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

Stepping: :meth:`DemState.step_team` runs many steps per launch on a team of CPU threads
that meet at spin barriers, :meth:`DemState.step_serial` the same on the calling thread,
:meth:`DemState.step` one step per launch (GPU). All three give identical trajectories.
"""

import taichi as ti

from taichi_cbr.contact.common import pair_friction, series_stiffness
from taichi_cbr.contact.geometry import closest_point_on_triangle
from taichi_cbr.contact.servo_law import servo_wall_speed

vec3 = ti.types.vector(3, ti.f64)
ivec3 = ti.types.vector(3, ti.i32)

MAX_BODIES = 8
HUGE = 1.0e300
# team stepping (DemState.step_team): loop items per member, barrier poll limits
TEAM_BLOCK = 512
TEAM_START_POLLS = 200_000_000  # about a second: a member that has not started by then never will
TEAM_RUN_POLLS = 1 << 62  # no limit once all members run
RECORD_SLOTS = 2  # wall bodies whose load a stepping kernel can record after every step
# stress servo run by the stepping kernels (DemState.servo_cfg / servo_out entries)
SERVO_AXIS, SERVO_TARGET, SERVO_AREA, SERVO_ALPHA, SERVO_MAX_SPEED, SERVO_TOLERANCE, SERVO_INTERVAL, \
    SERVO_TRAVEL_LIMIT, SERVO_MASS = 0, 3, 4, 5, 6, 7, 8, 9, 10
SERVO_CFG_SIZE = 11
SERVO_STRESS, SERVO_SPEED, SERVO_CONTACTS, SERVO_HELD, SERVO_TRAVEL, SERVO_STEPS, SERVO_PEAK = range(7)

# per-ball fields that follow a ball when the balls are re-ordered in memory
PERSISTENT_VECTOR_FIELDS = ("pos", "vel", "omega")
PERSISTENT_SCALAR_FIELDS = ("radius", "mass", "inertia", "kn", "ks", "mu")
PERSISTENT_INT_FIELDS = ("cls", "ball_id")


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


@ti.func
def _cell_coords(x, origin, inv_h, dims):
    c = ti.cast(ti.floor((x - origin) * inv_h), ti.i32)
    for k in ti.static(range(3)):
        c[k] = ti.max(0, ti.min(dims[k] - 1, c[k]))
    return c


@ti.func
def _inside_box(x, lo, hi, margin):
    """True if point x lies in the box [lo - margin, hi + margin] [m]."""
    inside = True
    for k in ti.static(range(3)):
        if x[k] < lo[k] - margin or x[k] > hi[k] + margin:
            inside = False
    return inside


@ti.data_oriented
class DemState:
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
        # team stepping (step_team): arrival counter, failure flag, steps done; per-member maxima
        self.team_sync = ti.field(ti.i32, 3)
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

    # ------------------------------------------------------------------ one time step
    @ti.func
    def _ball_wall_contact(self, i, w, b, best_d2, best_point, xi, vi, wi, ri, mi, kni, ksi, damping_ratio, dt):
        """Force and moment on ball i from its nearest facet of wall body b (one contact per body)."""
        f = vec3(0.0)
        m = vec3(0.0)
        touching = 0
        fn_out = 0.0
        if best_d2 < ri * ri and best_d2 > 1e-24:
            dist = ti.sqrt(best_d2)
            arm = best_point - xi
            nrm = arm * (1.0 / dist)
            overlap = ri - dist
            vrel = self.body_vel[b] - (vi + wi.cross(arm))
            kn_c = series_stiffness(kni, self.body_kn[b])
            ks_c = series_stiffness(ksi, self.body_ks[b])
            fc, couple, fn, h_new, k_contact = self.model.contact(overlap, nrm, vrel, wi, ri, mi, kn_c, ks_c,
                                                                  self.body_mu[b], damping_ratio,
                                                                  self.wall_history[i, b], dt, True)
            self.wall_history[i, b] = h_new
            self.wb_force[w, b] = -fc
            self.wb_kn[w, b] = k_contact
            self.wb_point[w, b] = best_point
            f = fc
            m = arm.cross(fc)
            if ti.static(self.model.has_couple):
                m += couple
            fn_out = fn
            touching = 1
        else:
            self.wall_history[i, b] = self.history_t(0.0)
            self.wb_force[w, b] = vec3(0.0)
            self.wb_kn[w, b] = 0.0
        return f, m, touching, fn_out

    @ti.func
    def _pair(self, lb: ti.template(), h, dt, damping_ratio):
        """Force and moments of ball-ball pair h of the flat pair list, paper eq. 1-10.

        The pair is evaluated once, from its owner's side (the ball with the smaller stable id);
        the force, moment and normal force go to both its entries (the partner's negated), to be
        summed by :meth:`_ball`. A pair that stops touching clears its results and its history.
        """
        k = lb.half_entry[h]
        i = lb.half_owner[h]
        j = lb.nbr_index[k]
        xi = self.pos[i]
        ri = self.radius[i]
        d = self.pos[j] - xi
        dist2 = d.dot(d)
        rj = self.radius[j]
        rsum = ri + rj
        if dist2 < rsum * rsum:
            dist = ti.sqrt(dist2)
            nrm = d * (1.0 / dist)
            overlap = rsum - dist
            # contact point at the middle of the overlap: lever arms l_i n from ball i, -l_j n from j
            lever_i = ri - 0.5 * overlap
            lever_j = rj - 0.5 * overlap
            # v_j + w_j x (-l_j n) - v_i - w_i x (l_i n), with one cross product
            vrel = (self.vel[j] - self.vel[i]) - (lever_j * self.omega[j] + lever_i * self.omega[i]).cross(nrm)
            m_eff = 0.0
            if damping_ratio > 0.0:
                mi = self.mass[i]
                mj = self.mass[j]
                m_eff = mi * mj / (mi + mj)
            fc, couple, fn, h_new, k_contact = self.model.contact(
                overlap, nrm, vrel, self.omega[i] - self.omega[j], ri * rj / rsum, m_eff, lb.nbr_kn[k],
                lb.nbr_ks[k], lb.nbr_mu[k], damping_ratio, lb.nbr_history[k], dt, False)
            lb.nbr_history[k] = h_new
            mk = lb.nbr_mirror[k]
            # moments (l_i n) x fc on i and (-l_j n) x (-fc) on j share n x fc
            n_cross_f = nrm.cross(fc)
            lb.pair_force[k] = fc
            lb.pair_fn[k] = fn
            lb.pair_force[mk] = -fc
            lb.pair_fn[mk] = fn
            if ti.static(self.model.has_couple):  # a couple acts on i, its opposite on j
                lb.pair_moment[k] = lever_i * n_cross_f + couple
                lb.pair_moment[mk] = lever_j * n_cross_f - couple
            else:
                lb.pair_moment[k] = lever_i * n_cross_f
                lb.pair_moment[mk] = lever_j * n_cross_f
        elif lb.pair_fn[k] >= 0.0:  # contact just ended: clear its results and history
            mk = lb.nbr_mirror[k]
            lb.pair_fn[k] = -1.0
            lb.pair_fn[mk] = -1.0
            lb.pair_force[k] = vec3(0.0)
            lb.pair_force[mk] = vec3(0.0)
            lb.pair_moment[k] = vec3(0.0)
            lb.pair_moment[mk] = vec3(0.0)
            lb.nbr_history[k] = self.history_t(0.0)

    @ti.func
    def _ball(self, lb: ti.template(), i, dt, damping_ratio, local_damping, gravity):
        """Ball i: sum its pair forces, add its wall contacts, then the law of motion.

        Pair forces are summed over the ball's neighbour list in partner-id order, so the sum is
        the same whatever the thread count. The law of motion is PFC's central-difference update
        with Cundall local damping: F_total = F_contact + m g; each component is damped by
        -alpha |F| sign(v); v(t+dt/2) = v(t-dt/2) + F/m dt; x(t+dt) = x(t) + v(t+dt/2) dt; the
        same for rotation with the moment and I = 2/5 m r^2. Only ball i's own state is read
        and written. Returns (squared displacement since the last neighbour-list build [m^2],
        squared speed [m^2/s^2]).
        """
        f = vec3(0.0)
        m = vec3(0.0)
        contacts = 0
        fsum = 0.0
        for q in range(self.nbr_start[i], self.nbr_start[i + 1]):
            # entries not touching hold fn = -1 and zero force and moment
            fn = lb.pair_fn[q]
            f += lb.pair_force[q]
            m += lb.pair_moment[q]
            contacts += ti.select(fn >= 0.0, 1, 0)
            fsum += ti.max(fn, 0.0)
        xi = self.pos[i]
        vi = self.vel[i]
        wi = self.omega[i]
        mi = self.mass[i]
        w = self.wall_slot[i]
        if w >= 0:
            ri = self.radius[i]
            kni = self.kn[i]
            ksi = self.ks[i]
            # bodies not among the candidates keep the zero load written at the rebuild
            current = -1
            best_d2 = HUGE
            best_point = vec3(0.0)
            for k in range(self.wcand_start[w], self.wcand_start[w + 1]):
                fid = lb.wcand_facet[k]
                b = self.facet_body[fid]
                if b != current:
                    if current >= 0:
                        fw, mw, t, fnw = self._ball_wall_contact(i, w, current, best_d2, best_point, xi, vi,
                                                                 wi, ri, mi, kni, ksi, damping_ratio, dt)
                        f += fw
                        m += mw
                        contacts += t
                        fsum += fnw
                    current = b
                    best_d2 = HUGE
                p = closest_point_on_triangle(xi, self.fv0[fid], self.fv1[fid], self.fv2[fid])
                dp = p - xi
                d2 = dp.dot(dp)
                if d2 < best_d2:
                    best_d2 = d2
                    best_point = p
            if current >= 0:
                fw, mw, t, fnw = self._ball_wall_contact(i, w, current, best_d2, best_point, xi, vi, wi, ri,
                                                         mi, kni, ksi, damping_ratio, dt)
                f += fw
                m += mw
                contacts += t
                fsum += fnw
        self.force[i] = f
        self.torque[i] = m
        self.ball_contacts[i] = contacts
        self.ball_force_sum[i] = fsum
        # law of motion
        ftot = f + mi * gravity
        mtot = m
        for c in ti.static(range(3)):
            ftot[c] -= local_damping * ti.abs(ftot[c]) * ti.math.sign(vi[c])
            mtot[c] -= local_damping * ti.abs(mtot[c]) * ti.math.sign(wi[c])
        vi += ftot * (dt / mi)
        wi += mtot * (dt / self.inertia[i])
        x = xi + vi * dt
        self.vel[i] = vi
        self.omega[i] = wi
        self.pos[i] = x
        dd = x - self.pos_at_build[i]
        return dd.dot(dd), vi.dot(vi)

    @ti.func
    def _move_facet(self, f, dt):
        dv = self.body_vel[self.facet_body[f]] * dt
        self.fv0[f] += dv
        self.fv1[f] += dv
        self.fv2[f] += dv

    @ti.func
    def _servo_step(self, n_wall, dt):
        """After a step: the servo wall's travel, and every SERVO_INTERVAL steps its new velocity
        from the load of this step (paper eq. 18-23, :func:`laws.servo_wall_speed`), never
        beyond SERVO_TRAVEL_LIMIT along its axis (a plate lands on its target height).

        With SERVO_MASS > 0 the wall is a dead weight instead: every step its velocity along the
        axis changes by dt x (weight - the balls' push) / mass, the weight being SERVO_TARGET x
        SERVO_AREA, undamped, the speed clipped at SERVO_MAX_SPEED; the updates every
        SERVO_INTERVAL steps then only report."""
        b = self.servo_body[None]
        if b >= 0:
            cfg = ti.static(self.servo_cfg)
            out = ti.static(self.servo_out)
            axis = vec3(cfg[SERVO_AXIS], cfg[SERVO_AXIS + 1], cfg[SERVO_AXIS + 2])
            # plain loads and stores (one thread runs this): an atomic += could be turned into a
            # per-thread sum that Taichi writes back only when the launch ends
            out[SERVO_TRAVEL] = out[SERVO_TRAVEL] + self.body_vel[b].dot(axis) * dt
            out[SERVO_STEPS] = out[SERVO_STEPS] + 1.0
            mass = cfg[SERVO_MASS]
            area = cfg[SERVO_AREA]
            target = cfg[SERVO_TARGET]
            max_speed = cfg[SERVO_MAX_SPEED]
            if mass > 0.0:
                now = self._body_load(n_wall, b)
                push = -(now[0] * axis[0] + now[1] * axis[1] + now[2] * axis[2])
                net = target * area - push
                v = self.body_vel[b].dot(axis)
                v = ti.min(ti.max(v + net / mass * dt, -max_speed), max_speed)
                left = cfg[SERVO_TRAVEL_LIMIT] - out[SERVO_TRAVEL]
                if v * dt >= left:
                    v = ti.max(left / dt, 0.0)
                self.body_vel[b] = v * axis
            interval = cfg[SERVO_INTERVAL]
            if out[SERVO_STEPS] - ti.floor(out[SERVO_STEPS] / interval) * interval == 0.0:
                load = self._body_load(n_wall, b)
                stress = -(load[0] * axis[0] + load[1] * axis[1] + load[2] * axis[2]) / area
                dt_update = dt * interval
                speed = self.body_vel[b].dot(axis)
                if mass <= 0.0:
                    speed = servo_wall_speed(stress, target, load[3], load[4], area, cfg[SERVO_ALPHA], dt_update,
                                             max_speed)
                    remaining = cfg[SERVO_TRAVEL_LIMIT] - out[SERVO_TRAVEL]
                    if speed * dt_update >= remaining:
                        speed = ti.max(remaining / dt_update, 0.0)
                    self.body_vel[b] = speed * axis
                out[SERVO_STRESS] = stress
                out[SERVO_SPEED] = speed
                out[SERVO_CONTACTS] = load[3]
                out[SERVO_HELD] = ti.select(load[3] > 0.0 and ti.abs(target - stress)
                                            <= cfg[SERVO_TOLERANCE] * ti.max(target, 1e-12), 1.0, 0.0)
                out[SERVO_PEAK] = ti.max(out[SERVO_PEAK], stress)

    @ti.kernel
    def step(self, lb: ti.template(), n: ti.i32, nf: ti.i32, move_walls: ti.i32, n_wall: ti.i32) -> ti.f64:
        """One time step, each stage a parallel loop: pair forces, balls, wall motion.

        Time step, damping and gravity come from ``params`` (set by the host when they
        change). Returns the largest squared displacement of a ball since the last
        neighbour-list build [m^2]. Used on a GPU; on a CPU :meth:`step_team` is faster.
        """
        dt = self.params[0]
        gravity = vec3(self.params[3], self.params[4], self.params[5])
        self.max_speed2[None] = 0.0
        for h in range(self.n_half[None]):
            self._pair(lb, h, dt, self.params[1])
        for i in range(n):
            disp2, speed2 = self._ball(lb, i, dt, self.params[1], self.params[2], gravity)
            ti.atomic_max(self.max_disp2[None], disp2)
            ti.atomic_max(self.max_speed2[None], speed2)
        if move_walls != 0:
            for f in range(nf):
                self._move_facet(f, dt)
        self._servo_step(n_wall, dt)
        return self.max_disp2[None]

    @ti.func
    def _team_barrier(self, target, max_polls):
        """Wait until the team's arrival counter reaches ``target``; False after ``max_polls`` polls.

        Spins on atomics (whose results are used, so Taichi keeps them atomic); they order the
        members' memory: what a member wrote before arriving is seen by the others after it.
        """
        arrived = ti.atomic_add(self.team_sync[0], 1) + 1
        polls = ti.i64(0)
        while arrived < target and polls < max_polls:
            arrived = ti.atomic_add(self.team_sync[0], 0)
            polls += 1
        return arrived >= target

    @ti.kernel
    def step_team(self, lb: ti.template(), n: ti.i32, nf: ti.i32, move_walls: ti.i32, team: ti.i32,
                  max_steps: ti.i32, disp_limit: ti.f64, body_disp0: ti.f64, body_disp_per_step: ti.f64,
                  n_wall: ti.i32, record_bodies: ti.types.vector(RECORD_SLOTS, ti.i32), record: ti.types.ndarray(dtype=ti.f64, ndim=3),
                  record_offset: ti.i32) -> ti.i32:
        """Up to ``max_steps`` time steps in one launch, by a team of ``team`` CPU threads.

        Each member owns a fixed share of the pairs and of the balls and runs every step of the
        launch; the members meet at a spin barrier after the pair forces and after the ball
        update. This replaces two thread-pool hand-offs per step (tens of microseconds each on a
        virtual machine) by two barriers (well under a microsecond). With ``team`` = 1 it is a
        plain serial loop. Results do not depend on ``team``.

        Stops early after the step that made the neighbour list stale (2 d_ball >= skin or
        d_ball + d_wall >= skin, with ``disp_limit`` = skin [m]); returns the steps done, or -1
        if the members did not all start together (nothing has been changed then: step with
        ``team`` = 1). The load on wall body ``record_bodies[s]`` (if >= 0) after step k of the
        launch goes to ``record[record_offset + k, s]``: Fx, Fy, Fz [N], contacts, sum kn [N/m].
        """
        self.team_sync[0] = 0
        self.team_sync[1] = 0
        self.team_sync[2] = 0
        # Taichi's CPU backend hands a parallel loop to its threads in blocks of at least
        # TEAM_BLOCK items: item m * TEAM_BLOCK starts member m, the other items are empty
        for item in range(team * TEAM_BLOCK):
            if item % TEAM_BLOCK == 0:
                self._team_member(lb, n, nf, move_walls, team, item // TEAM_BLOCK, max_steps, disp_limit,
                                  body_disp0, body_disp_per_step, n_wall, record_bodies, record,
                                  record_offset)
        result = self.team_sync[2]
        if self.team_sync[1] != 0:
            result = -1
        return result

    @ti.kernel
    def step_serial(self, lb: ti.template(), n: ti.i32, nf: ti.i32, move_walls: ti.i32, max_steps: ti.i32,
                    disp_limit: ti.f64, body_disp0: ti.f64, body_disp_per_step: ti.f64, n_wall: ti.i32,
                    record_bodies: ti.types.vector(RECORD_SLOTS, ti.i32), record: ti.types.ndarray(dtype=ti.f64, ndim=3),
                    record_offset: ti.i32) -> ti.i32:
        """:meth:`step_team` with a team of one, run on the calling thread: no thread-pool
        hand-off at all (small models, and models whose launches are short)."""
        self.team_sync[0] = 0
        self.team_sync[1] = 0
        self.team_sync[2] = 0
        ti.loop_config(serialize=True)
        for member in range(1):
            self._team_member(lb, n, nf, move_walls, 1, member, max_steps, disp_limit, body_disp0,
                              body_disp_per_step, n_wall, record_bodies, record, record_offset)
        return self.team_sync[2]

    @ti.func
    def _team_member(self, lb: ti.template(), n, nf, move_walls, team, member, max_steps, disp_limit, body_disp0,
                     body_disp_per_step, n_wall, record_bodies, record: ti.template(), record_offset):
        """The steps of one member of :meth:`step_team`."""
        # All members must run at once. Were they run one after another, the first would wait
        # for ever: detect that (two barriers with a time limit) before anything is changed.
        if not self._team_barrier(team, ti.i64(TEAM_START_POLLS)):
            self.team_sync[1] = 1
        started = self._team_barrier(2 * team, ti.i64(TEAM_START_POLLS)) and self.team_sync[1] == 0
        if not started:
            self.team_sync[1] = 1
        else:
            dt = self.params[0]
            damping_ratio = self.params[1]
            local_damping = self.params[2]
            gravity = vec3(self.params[3], self.params[4], self.params[5])
            n_touch = self.n_touch[None]
            n_pairs = self.n_half[None]
            # this member's shares: touching pairs, other pairs, balls
            t0 = n_touch * member // team
            t1 = n_touch * (member + 1) // team
            u0 = n_touch + (n_pairs - n_touch) * member // team
            u1 = n_touch + (n_pairs - n_touch) * (member + 1) // team
            b0 = n * member // team
            b1 = n * (member + 1) // team
            disp2_max = self.max_disp2[None]
            speed2_max = 0.0
            target = 2 * team
            done = 0
            stale = False
            while done < max_steps and not stale:
                for h in range(t0, t1):
                    self._pair(lb, h, dt, damping_ratio)
                for h in range(u0, u1):
                    self._pair(lb, h, dt, damping_ratio)
                target += team
                self._team_barrier(target, ti.i64(TEAM_RUN_POLLS))
                disp2 = 0.0
                speed2 = 0.0
                for i in range(b0, b1):
                    d2, s2 = self._ball(lb, i, dt, damping_ratio, local_damping, gravity)
                    disp2 = ti.max(disp2, d2)
                    speed2 = ti.max(speed2, s2)
                self.team_disp2[member] = disp2
                self.team_speed2[member] = speed2
                target += team
                self._team_barrier(target, ti.i64(TEAM_RUN_POLLS))
                # own maxima from the locals: Taichi may order a serial kernel's read of the slot
                # just written after a later write (the slots are only for the other members)
                disp2_max = ti.max(disp2_max, disp2)
                speed2_max = speed2
                for other in range(team):
                    if other != member:
                        disp2_max = ti.max(disp2_max, self.team_disp2[other])
                        speed2_max = ti.max(speed2_max, self.team_speed2[other])
                if member == 0:  # nobody writes wall forces or reads facets before the next ball update
                    for slot in ti.static(range(RECORD_SLOTS)):
                        if record_bodies[slot] >= 0:
                            load = self._body_load(n_wall, record_bodies[slot])
                            for c in ti.static(range(5)):
                                record[record_offset + done, slot, c] = load[c]
                    if move_walls != 0:
                        for f in range(nf):
                            self._move_facet(f, dt)
                    self._servo_step(n_wall, dt)
                done += 1
                d = ti.sqrt(disp2_max)
                if 2.0 * d >= disp_limit or d + body_disp0 + body_disp_per_step * done >= disp_limit:
                    stale = True
            if member == 0:
                self.max_disp2[None] = disp2_max
                self.max_speed2[None] = speed2_max
                self.team_sync[2] = done

    @ti.kernel
    def reduce_body_forces(self, n_wall: ti.i32):
        """Per wall body: body_out[b] = (Fx, Fy, Fz [N], contacts, sum of contact kn [N/m]),
        each summed serially in stable-id order by :meth:`_body_load` (deterministic)."""
        for b in range(MAX_BODIES):
            load = self._body_load(n_wall, b)
            for c in ti.static(range(5)):
                self.body_out[b, c] = load[c]

    @ti.func
    def _body_load(self, n_wall, b):
        """(Fx, Fy, Fz, contacts, sum kn) of wall body b, summed serially in stable-id order."""
        out = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0], dt=ti.f64)
        ti.loop_config(serialize=True)
        for w in range(n_wall):
            k = self.wb_kn[w, b]
            if k > 0.0:
                fw = self.wb_force[w, b]
                out += ti.Vector([fw[0], fw[1], fw[2], 1.0, k], dt=ti.f64)
        return out

    @ti.kernel
    def body_load_of(self, n_wall: ti.i32, b: ti.i32) -> ti.types.vector(5, ti.f64):
        """(Fx, Fy, Fz, contacts, sum kn) of one wall body, as reduce_body_forces (one launch)."""
        return self._body_load(n_wall, b)

    # ------------------------------------------------------------------ rebuild
    @ti.kernel
    def bounding_box(self, n: ti.i32):
        """box = (xmin, ymin, zmin, xmax, ymax, zmax) of the ball centres [m]."""
        for c in ti.static(range(3)):
            self.box[c] = HUGE
            self.box[c + 3] = -HUGE
        ti.loop_config(serialize=True)  # cheaper than six contended atomics per ball
        for i in range(n):
            x = self.pos[i]
            for c in ti.static(range(3)):
                self.box[c] = ti.min(self.box[c], x[c])
                self.box[c + 3] = ti.max(self.box[c + 3], x[c])

    @ti.kernel
    def sort_by_cell(self, lb: ti.template(), n: ti.i32, ncell: ti.i32, origin: vec3, inv_h: ti.f64,
                     dims: ivec3):
        """Stable counting sort of the balls by grid cell: perm[new_index] = old_index."""
        for c in range(ncell):
            lb.cell_count[c] = 0
        for i in range(n):
            c = _cell_coords(self.pos[i], origin, inv_h, dims)
            lin = (c[2] * dims[1] + c[1]) * dims[0] + c[0]
            self.cell_of[i] = lin
            ti.atomic_add(lb.cell_count[lin], 1)
        lb.cell_start[0] = 0
        ti.loop_config(serialize=True)
        for c in range(ncell):
            lb.cell_start[c + 1] = lb.cell_start[c] + lb.cell_count[c]
            lb.cell_count[c] = lb.cell_start[c]
        ti.loop_config(serialize=True)
        for i in range(n):
            lin = self.cell_of[i]
            k = lb.cell_count[lin]
            self.perm[k] = i
            lb.cell_count[lin] = k + 1

    @ti.kernel
    def permute_balls(self, n: ti.i32):
        """Re-order every persistent per-ball field by perm (new[k] = old[perm[k]])."""
        for k in range(n):
            o = self.perm[k]
            for pair in ti.static(self._persistent_pairs):
                pair[1][k] = pair[0][o]
            for b in range(MAX_BODIES):
                self._tmp_wall_history[k, b] = self.wall_history[o, b]
        for k in range(n):
            for pair in ti.static(self._persistent_pairs):
                pair[0][k] = pair[1][k]
            for b in range(MAX_BODIES):
                self.wall_history[k, b] = self._tmp_wall_history[k, b]
            self.index_of_id[self.ball_id[k]] = k

    @ti.kernel
    def save_old_list(self, lb: ti.template(), n: ti.i32):
        """Keep the current neighbour list (in pre-permutation indices) for history transfer."""
        for i in range(n + 1):
            self.old_start[i] = self.nbr_start[i]
        for k in range(self.nbr_start[n]):
            lb.old_index[k] = lb.nbr_index[k]
            lb.old_history[k] = lb.nbr_history[k]

    @ti.func
    def _scan_neighbours(self, lb: ti.template(), i, skin, r_max, origin, inv_h, dims, write: ti.template()):
        """Balls j != i with |xi - xj| < ri + rj + skin, from the grid cells around ball i.

        Only the cells that overlap the box xi +- (ri + r_max + skin) are scanned (at most the
        27 around ball i's cell, fewer for a small ball: ``r_max`` [m] is an upper bound of every
        radius). Returns their number; with ``write`` also stores them at
        lb.nbr_index[nbr_start[i]:] (in scan order; :meth:`fill_neighbours` sorts them).
        """
        xi = self.pos[i]
        ri = self.radius[i]
        reach = vec3(ri + r_max + skin)
        lo = _cell_coords(xi - reach, origin, inv_h, dims)
        hi = _cell_coords(xi + reach, origin, inv_h, dims)
        count = 0
        for cz in range(lo[2], hi[2] + 1):
            for cy in range(lo[1], hi[1] + 1):
                row = (cz * dims[1] + cy) * dims[0]
                for j in range(lb.cell_start[row + lo[0]], lb.cell_start[row + hi[0] + 1]):
                    if j != i:
                        d = self.pos[j] - xi
                        cut = ri + self.radius[j] + skin
                        if d.dot(d) < cut * cut:
                            if ti.static(write):
                                lb.nbr_index[self.nbr_start[i] + count] = j
                            count += 1
        return count

    @ti.kernel
    def count_neighbours(self, lb: ti.template(), n: ti.i32, skin: ti.f64, r_max: ti.f64, origin: vec3,
                         inv_h: ti.f64, dims: ivec3) -> ti.i32:
        """Neighbour counts per ball and the CSR offsets; returns the total number of entries."""
        for i in range(n):
            self.counts[i] = self._scan_neighbours(lb, i, skin, r_max, origin, inv_h, dims, False)
        self.nbr_start[0] = 0
        ti.loop_config(serialize=True)
        for i in range(n):
            self.nbr_start[i + 1] = self.nbr_start[i] + self.counts[i]
        return self.nbr_start[n]

    @ti.kernel
    def fill_neighbours(self, lb: ti.template(), n: ti.i32, skin: ti.f64, r_max: ti.f64, origin: vec3,
                        inv_h: ti.f64, dims: ivec3):
        """Write each ball's neighbours sorted by partner id, and carry over contact history."""
        for i in range(n):
            self._scan_neighbours(lb, i, skin, r_max, origin, inv_h, dims, True)
            s = self.nbr_start[i]
            e = self.nbr_start[i + 1]
            for a in range(s + 1, e):  # insertion sort by partner id (lists are short)
                key = lb.nbr_index[a]
                key_id = self.ball_id[key]
                b = a - 1
                while b >= s and self.ball_id[lb.nbr_index[b]] > key_id:
                    lb.nbr_index[b + 1] = lb.nbr_index[b]
                    b -= 1
                lb.nbr_index[b + 1] = key
            oi = self.perm[i]
            for q in range(s, e):
                j = lb.nbr_index[q]
                lb.nbr_kn[q] = series_stiffness(self.kn[i], self.kn[j])
                lb.nbr_ks[q] = series_stiffness(self.ks[i], self.ks[j])
                lb.nbr_mu[q] = pair_friction(self.mu[i], self.mu[j])
                oj = self.perm[j]
                sh = self.history_t(0.0)
                for r in range(self.old_start[oi], self.old_start[oi + 1]):
                    if lb.old_index[r] == oj:
                        sh = lb.old_history[r]
                lb.nbr_history[q] = sh

    @ti.kernel
    def index_pairs(self, lb: ti.template(), n: ti.i32) -> ti.i32:
        """Mirror index of every entry; the owner entries (partner id larger) as one flat list.

        The flat list holds the pairs touching now first, then the others: the order does not
        change any result (each pair writes only its own entries) but makes the pair loop's
        contact test predictable until the next rebuild. Step results are cleared. Returns the
        number of entries whose pair is missing from the partner's list (always 0: the
        neighbour criterion is symmetric to the last bit; checked by the host).
        """
        missing = 0
        for i in range(n):
            idi = self.ball_id[i]
            xi = self.pos[i]
            ri = self.radius[i]
            own = 0
            touching = 0
            for q in range(self.nbr_start[i], self.nbr_start[i + 1]):
                j = lb.nbr_index[q]
                if self.ball_id[j] > idi:
                    own += 1
                    d = self.pos[j] - xi
                    rsum = ri + self.radius[j]
                    if d.dot(d) < rsum * rsum:
                        touching += 1
                mirror = -1
                for r in range(self.nbr_start[j], self.nbr_start[j + 1]):
                    if lb.nbr_index[r] == i:
                        mirror = r
                lb.nbr_mirror[q] = mirror
                if mirror < 0:
                    missing += 1
                lb.pair_fn[q] = -1.0
                lb.pair_force[q] = vec3(0.0)
                lb.pair_moment[q] = vec3(0.0)
            self.counts[i] = own
            self.touch_count[i] = touching
        self.apart_start[0] = 0
        self.touch_start[0] = 0
        ti.loop_config(serialize=True)
        for i in range(n):
            self.apart_start[i + 1] = self.apart_start[i] + self.counts[i] - self.touch_count[i]
            self.touch_start[i + 1] = self.touch_start[i] + self.touch_count[i]
        for i in range(n):
            xi = self.pos[i]
            ri = self.radius[i]
            own = self.counts[i]
            e = self.nbr_start[i + 1]
            slot_touch = self.touch_start[i]
            slot_free = self.touch_start[n] + self.apart_start[i]
            for k in range(e - own, e):  # lists are sorted by id: owner entries come last
                j = lb.nbr_index[k]
                d = self.pos[j] - xi
                rsum = ri + self.radius[j]
                slot = 0
                if d.dot(d) < rsum * rsum:
                    slot = slot_touch
                    slot_touch += 1
                else:
                    slot = slot_free
                    slot_free += 1
                    lb.nbr_history[k] = self.history_t(0.0)  # not touching: no history (as the step would do)
                lb.half_entry[slot] = k
                lb.half_owner[slot] = i
        self.n_half[None] = self.touch_start[n] + self.apart_start[n]
        self.n_touch[None] = self.touch_start[n]
        return missing

    @ti.func
    def _facet_candidate(self, x, reach, f):
        """True if facet f comes within ``reach`` [m] of point x: plane and box tests with the
        bounds set by :meth:`bin_facets`, then the closest point."""
        near = False
        if ti.abs(self.facet_normal[f].dot(x) - self.facet_offset[f]) < reach:
            if _inside_box(x, self.facet_lo[f], self.facet_hi[f], reach):
                p = closest_point_on_triangle(x, self.fv0[f], self.fv1[f], self.fv2[f])
                near = (p - x).norm() < reach
        return near

    @ti.func
    def _facet_cells(self, f, reach, origin, inv_h, dims):
        """Grid cell range (lo, hi) within ``reach`` [m] of facet f's box, and whether the box
        misses the grid altogether."""
        lo = ti.cast(ti.floor((self.facet_lo[f] - reach - origin) * inv_h), ti.i32)
        hi = ti.cast(ti.floor((self.facet_hi[f] + reach - origin) * inv_h), ti.i32)
        outside = False
        for k in ti.static(range(3)):
            if hi[k] < 0 or lo[k] > dims[k] - 1:
                outside = True
            lo[k] = ti.max(lo[k], 0)
            hi[k] = ti.min(hi[k], dims[k] - 1)
        return lo, hi, outside

    @ti.kernel
    def bin_facets(self, lb: ti.template(), nf: ti.i32, ncell: ti.i32, reach: ti.f64, capacity: ti.i32, origin: vec3,
                   inv_h: ti.f64, dims: ivec3) -> ti.i32:
        """Facet bounds, and each facet listed in every grid cell within ``reach`` [m] (the
        largest radius plus the skin) of its bounding box; returns the number of listings.

        Serial and in facet order (walls have a few hundred facets), so each cell's list is
        sorted by facet, hence grouped by body. The listings are written only if ``capacity``
        (lb.cell_facet's length) holds them all; otherwise the host grows it and calls again. Uses lb.cell_count, free
        after :meth:`sort_by_cell`. Facets in their current position (a facet of zero area is
        refused when a wall is added).
        """
        ti.loop_config(serialize=True)
        for f in range(nf):
            a = self.fv0[f]
            b = self.fv1[f]
            c = self.fv2[f]
            nrm = (b - a).cross(c - a)
            nrm = nrm / nrm.norm()
            self.facet_lo[f] = ti.min(a, ti.min(b, c))
            self.facet_hi[f] = ti.max(a, ti.max(b, c))
            self.facet_normal[f] = nrm
            self.facet_offset[f] = nrm.dot(a)
        for c in range(ncell):
            lb.cell_count[c] = 0
        ti.loop_config(serialize=True)
        for f in range(nf):
            lo, hi, outside = self._facet_cells(f, reach, origin, inv_h, dims)
            if not outside:
                for cz, cy, cx in ti.ndrange((lo[2], hi[2] + 1), (lo[1], hi[1] + 1), (lo[0], hi[0] + 1)):
                    lb.cell_count[(cz * dims[1] + cy) * dims[0] + cx] += 1
        lb.cell_facet_start[0] = 0
        ti.loop_config(serialize=True)
        for c in range(ncell):
            lb.cell_facet_start[c + 1] = lb.cell_facet_start[c] + lb.cell_count[c]
            lb.cell_count[c] = lb.cell_facet_start[c]
        fits = lb.cell_facet_start[ncell] <= capacity
        ti.loop_config(serialize=True)
        for f in range(nf):
            lo, hi, outside = self._facet_cells(f, reach, origin, inv_h, dims)
            if fits and not outside:
                for cz, cy, cx in ti.ndrange((lo[2], hi[2] + 1), (lo[1], hi[1] + 1), (lo[0], hi[0] + 1)):
                    cell = (cz * dims[1] + cy) * dims[0] + cx
                    lb.cell_facet[lb.cell_count[cell]] = f
                    lb.cell_count[cell] += 1
        return lb.cell_facet_start[ncell]

    @ti.func
    def _count_facet_candidates(self, lb: ti.template(), i, skin, origin, inv_h, dims, write: ti.template(), start):
        """Facets within r + skin of ball i, from the facets listed in its grid cell (in facet
        order, so grouped by body); with ``write`` stored at lb.wcand_facet[start:]."""
        xi = self.pos[i]
        reach = self.radius[i] + skin
        c = _cell_coords(xi, origin, inv_h, dims)
        cell = (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        count = 0
        for q in range(lb.cell_facet_start[cell], lb.cell_facet_start[cell + 1]):
            f = lb.cell_facet[q]
            if self._facet_candidate(xi, reach, f):
                if ti.static(write):
                    lb.wcand_facet[start + count] = f
                count += 1
        return count

    @ti.kernel
    def count_wall_candidates(self, lb: ti.template(), n: ti.i32, skin: ti.f64, origin: vec3, inv_h: ti.f64,
                              dims: ivec3) -> ti.i32:
        """Facets within r + skin of each ball (after :meth:`bin_facets`); lists wall balls in
        stable-id order (serial)."""
        for i in range(n):
            self.counts[i] = self._count_facet_candidates(lb, i, skin, origin, inv_h, dims, False, 0)
            self.wall_slot[i] = -1
        w = 0
        self.wcand_start[0] = 0
        ti.loop_config(serialize=True)
        for idx in range(n):
            i = self.index_of_id[idx]
            if self.counts[i] > 0:
                self.wall_slot[i] = w
                self.wall_ball[w] = i
                self.wcand_start[w + 1] = self.wcand_start[w] + self.counts[i]
                w += 1
        return w

    @ti.kernel
    def fill_wall_candidates(self, lb: ti.template(), n: ti.i32, n_wall: ti.i32, skin: ti.f64, origin: vec3,
                             inv_h: ti.f64, dims: ivec3):
        """Candidate facets per wall ball (grouped by body); stale history and loads zeroed."""
        for w in range(n_wall):
            self._count_facet_candidates(lb, self.wall_ball[w], skin, origin, inv_h, dims, True,
                                         self.wcand_start[w])
            for b in range(MAX_BODIES):
                self.wb_force[w, b] = vec3(0.0)
                self.wb_kn[w, b] = 0.0
        for i in range(n):
            w = self.wall_slot[i]
            for b in range(MAX_BODIES):
                keep = False
                if w >= 0:
                    for k in range(self.wcand_start[w], self.wcand_start[w + 1]):
                        if self.facet_body[lb.wcand_facet[k]] == b:
                            keep = True
                if not keep:
                    self.wall_history[i, b] = self.history_t(0.0)
            self.pos_at_build[i] = self.pos[i]
        self.max_disp2[None] = 0.0

    @ti.kernel
    def add_empty_lists(self, first: ti.i32, last: ti.i32):
        """Balls first..last-1 (just added) get empty neighbour lists and no wall slot."""
        base = self.nbr_start[first]
        for i in range(first, last):
            self.nbr_start[i + 1] = base
            self.wall_slot[i] = -1
            self.index_of_id[self.ball_id[i]] = i
            for b in range(MAX_BODIES):
                self.wall_history[i, b] = self.history_t(0.0)

    @ti.kernel
    def clear_body_history(self, n: ti.i32, b: ti.i32):
        for i in range(n):
            self.wall_history[i, b] = self.history_t(0.0)

    @ti.kernel
    def wall_clearance(self, first: ti.i32, last: ti.i32, nf: ti.i32, out: ti.types.ndarray()):
        """out[i - first] = (distance to the nearest facet) - radius for balls first..last-1 [m]."""
        for i in range(first, last):
            xi = self.pos[i]
            best = HUGE
            for f in range(nf):
                p = closest_point_on_triangle(xi, self.fv0[f], self.fv1[f], self.fv2[f])
                best = ti.min(best, (p - xi).norm())
            out[i - first] = best - self.radius[i]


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
    return DemState(key[0], key[1], make_model(contact_model, contact_parameters))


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
