"""Time stepping: pair forces, the per-ball sum and law of motion, wall motion and the kernel servo;
the one-step, serial and team stepping kernels (see :mod:`taichi_cbr.engine.state`)."""

import taichi as ti

from taichi_cbr.engine.constants import (
    HUGE,
    MAX_BODIES,
    RECORD_SLOTS,
    SERVO_ALPHA,
    SERVO_AREA,
    SERVO_AXIS,
    SERVO_CONTACTS,
    SERVO_HELD,
    SERVO_INTERVAL,
    SERVO_MASS,
    SERVO_MAX_SPEED,
    SERVO_PEAK,
    SERVO_SPEED,
    SERVO_STEPS,
    SERVO_STRESS,
    SERVO_TARGET,
    SERVO_TOLERANCE,
    SERVO_TRAVEL,
    SERVO_TRAVEL_LIMIT,
    TEAM_BLOCK,
    TEAM_NOT_SLOW,
    TEAM_RUN_POLLS,
    TEAM_START_POLLS,
    vec3,
)
from taichi_cbr.contact.common import series_stiffness
from taichi_cbr.contact.geometry import closest_point_on_triangle
from taichi_cbr.contact.servo_law import servo_wall_speed


class SteppingKernels:
    """Kernels of :class:`~taichi_cbr.engine.state.DemState` (a mixin: the fields are DemState's)."""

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
        from the load of this step (paper eq. 18-23, :func:`taichi_cbr.contact.servo_law.servo_wall_speed`), never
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

    @ti.func
    def _team_step_barrier(self, target):
        """:meth:`_team_barrier` between the phases of a step (no poll limit). A member that waited
        ``team_slow_polls`` polls or more (set to :data:`TEAM_SLOW_POLLS`; its partner was
        descheduled: a busy machine) records the barrier in ``team_sync[3]`` (the earliest such
        ``target``, by atomic min). A member reads it after a later barrier only, so every member
        sees the same record and they end the launch after the same step (:meth:`_team_member`)."""
        arrived = ti.atomic_add(self.team_sync[0], 1) + 1
        polls = ti.i64(0)
        while arrived < target:
            arrived = ti.atomic_add(self.team_sync[0], 0)
            polls += 1
        if polls >= self.team_slow_polls[None]:
            earliest = ti.atomic_min(self.team_sync[3], target)
            if earliest < 0:  # never (targets are positive); uses the result, so it stays atomic
                self.team_sync[1] = 1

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
        d_ball + d_wall >= skin, with ``disp_limit`` = skin [m]), and at the end of a step after a
        member waited long at a barrier (:meth:`_team_step_barrier`; ``team_sync[3]`` then holds
        a barrier's target, which the host reads to see the busy machine at once); returns the steps done, or -1
        if the members did not all start together (nothing has been changed then: step with
        ``team`` = 1). The load on wall body ``record_bodies[s]`` (if >= 0) after step k of the
        launch goes to ``record[record_offset + k, s]``: Fx, Fy, Fz [N], contacts, sum kn [N/m].
        """
        self.team_sync[0] = 0
        self.team_sync[1] = 0
        self.team_sync[2] = 0
        self.team_sync[3] = TEAM_NOT_SLOW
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
        self.team_sync[3] = TEAM_NOT_SLOW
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
            slow = False
            while done < max_steps and not stale and not slow:
                for h in range(t0, t1):
                    self._pair(lb, h, dt, damping_ratio)
                for h in range(u0, u1):
                    self._pair(lb, h, dt, damping_ratio)
                target += team
                self._team_step_barrier(target)
                disp2 = 0.0
                speed2 = 0.0
                for i in range(b0, b1):
                    d2, s2 = self._ball(lb, i, dt, damping_ratio, local_damping, gravity)
                    disp2 = ti.max(disp2, d2)
                    speed2 = ti.max(speed2, s2)
                self.team_disp2[member] = disp2
                self.team_speed2[member] = speed2
                target += team
                self._team_step_barrier(target)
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
                # a member waited long at an earlier barrier: end the launch after this step
                if ti.atomic_add(self.team_sync[3], 0) < target:
                    slow = True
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
