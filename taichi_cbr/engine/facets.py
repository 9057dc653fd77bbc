"""Triangle-facet walls: facets binned by grid cell, each ball's candidate facets, wall clearance
of new balls (see :mod:`taichi_cbr.engine.state`)."""

import taichi as ti

from taichi_cbr.engine.constants import (
    HUGE,
    MAX_BODIES,
    ivec3,
    vec3,
    _cell_coords,
    _inside_box,
)
from taichi_cbr.contact.geometry import closest_point_on_triangle


class FacetKernels:
    """Kernels of :class:`~taichi_cbr.engine.state.DemState` (a mixin: the fields are DemState's)."""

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
