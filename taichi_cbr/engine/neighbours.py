"""Neighbour-list rebuild: grid sort, re-ordering of the balls, the Verlet list with its history
carried over, the flat pair list (see :mod:`taichi_cbr.engine.state`)."""

import taichi as ti

from taichi_cbr.engine.constants import (
    HUGE,
    MAX_BODIES,
    ivec3,
    vec3,
    _cell_coords,
)
from taichi_cbr.contact.common import pair_friction, series_stiffness


class NeighbourKernels:
    """Kernels of :class:`~taichi_cbr.engine.state.DemState` (a mixin: the fields are DemState's)."""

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
