"""Checks of a checkpoint's snapshot before anything uses it: keys, shapes, finite values, ranges.

:func:`validate_snapshot` raises :class:`SnapshotInvalid` (a ValueError) naming the array and
the first bad entry. The rules follow what :meth:`taichi_cbr.engine.Simulation.restore` reads
(docs/snapshot-format.md): ``n`` balls, ``m`` contacts, ``F`` facets, ``B`` wall-body slots; the
contact models' histories (``contact_history`` (m, h), ``wall_contact_history`` (n, B, h)) when
present.

:func:`validate_formed_specimen` then checks a formed specimen (a ``specimen.npz``) against its
own metadata (``meta["forming"]``, ``meta["protocol"]``, ``meta["specimen"]``), refusing a file
no forming can have written; every threshold is a module constant:

* radii within the size class each ball's ``ball_class`` names in ``forming["classes"]`` (labels
  ``"d_min-d_max mm"``: radius ``d_min/2 .. d_max/2``) and within the span of the gradation
  ``specimen["gradation"]`` records, to :data:`RADIUS_TOLERANCE` (relative). A specimen file holds
  the balls as formed (crushing happens only during a penetration); where the metadata records a
  crushing (``meta["crushing"]`` or ``forming["crushing"]``), radii down to its
  ``min_fragment_radius_m`` are allowed (fragments keep their parent's class);
* every ball inside the mould: the mould side is a polygon of ``protocol["mould_resolution"]``
  flat facets whose inscribed radius is ``forming["mould_radius_m"]``
  (:func:`taichi_cbr.lab.walls.cylinder_side`), so a ball's far side, measured normal to each
  facet, may reach the mould radius plus :data:`WALL_TOLERANCE` of its own radius (the contact
  overlap with the wall; formed packings have ~1e-3); the same tolerance below the base (z = 0)
  and above the mould's top (``forming["mould_height_m"]``; balls may stand above the specimen);
* no two balls at the same position, no pair overlapping by more than :data:`OVERLAP_LIMIT` of
  the smaller radius (formed packings overlap by ~1e-3 of a radius; a cell grid finds the pairs,
  :func:`worst_overlap`).

  Both limits grow for a specimen formed soft: the largest ball-ball overlap the forming recorded
  (``forming["packing"]["overlap_max_over_radius"]``, :func:`taichi_cbr.engine.quantities.packing_state`)
  is allowed twice over, on the walls once (a ball-ball contact is two springs in series);
* the porosity of the balls in the mould up to the specimen height
  (:func:`taichi_cbr.engine.quantities.porosity_in_cylinder`) within :data:`POROSITY_TOLERANCE`
  of ``forming["porosity"]``, the porosity the forming recorded.

Checks whose metadata the file lacks are skipped (the reader of a formed specimen,
``virtual_test._check_formed_specimen``, refuses a file without it); metadata present but not
numbers is refused as damaged.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SnapshotInvalid", "validate_snapshot", "validate_formed_specimen", "worst_overlap",
           "FORMED_SPECIMEN_KEYS", "RADIUS_TOLERANCE", "WALL_TOLERANCE", "OVERLAP_LIMIT", "POROSITY_TOLERANCE"]

#: metadata a formed specimen (specimen.npz) has beside its snapshot
FORMED_SPECIMEN_KEYS = ("forming", "protocol", "params", "specimen")
#: relative tolerance on a radius at the bounds of its size class (labels round sieve sizes to 6 digits)
RADIUS_TOLERANCE = 1e-3
#: how far past the mould's side, base or top a ball may reach, as a fraction of its radius
#: (wall contact overlap; the balls of a formed specimen overlap the walls by ~1e-3 of a radius)
WALL_TOLERANCE = 0.05
#: largest ball-ball overlap r_i + r_j - |x_i - x_j| allowed, as a fraction of the smaller radius
#: (formed packings: ~1e-3, the largest a few 1e-3)
OVERLAP_LIMIT = 0.25
#: largest difference between the recorded porosity and the one the file's balls give [-]
POROSITY_TOLERANCE = 0.02
#: facets of the mould side when the protocol does not record them (FormingProtocol's default)
DEFAULT_MOULD_RESOLUTION = 48

# array -> (trailing shape, rule); "n", "m", "F", "B" are the counts above. Arrays of the rules
# "index", "ball" and "body" hold integers, all others floating-point numbers in SI units.
_ARRAYS = {
    "ball_position": (("n", 3), "finite"),
    "ball_velocity": (("n", 3), "finite"),
    "ball_angular_velocity": (("n", 3), "finite"),
    "ball_radius": (("n",), "positive"),
    "ball_mass": (("n",), "positive"),
    "ball_inertia": (("n",), "positive"),
    "ball_kn": (("n",), "positive"),
    "ball_ks": (("n",), "positive"),
    "ball_friction": (("n",), "non-negative"),
    "ball_class": (("n",), "index"),
    "wall_contact_shear": (("n", "B", 3), "finite"),
    "contact_pairs": (("m", 2), "ball"),
    "contact_shear_force": (("m", 3), "finite"),
    "facet_vertices": (("F", 3, 3), "finite"),
    "facet_body": (("F",), "body"),
    "body_kn": (("B",), "non-negative"),
    "body_ks": (("B",), "non-negative"),
    "body_friction": (("B",), "non-negative"),
    "body_velocity": (("B", 3), "finite"),
    "gravity": ((3,), "finite"),
}
_SCALARS = ("format", "time", "step", "body_roles")
_INTEGER_RULES = ("index", "ball", "body")
_AXES = ("x", "y", "z")


class SnapshotInvalid(ValueError):
    pass


def validate_snapshot(snap: dict, where: str = "checkpoint") -> None:
    """Check every array of ``snap``; raises :class:`SnapshotInvalid` ``"<where>: <problem>"``."""
    def fail(problem):
        raise SnapshotInvalid(f"{where}: {problem}")

    missing = [k for k in (*_ARRAYS, *_SCALARS) if k not in snap]
    if missing:
        fail(f"not a complete taichi_cbr snapshot: missing {', '.join(missing)}")
    arrays = {}
    for key, (_, rule) in _ARRAYS.items():
        a = np.asarray(snap[key])
        if a.dtype.kind not in "fiu":
            fail(f"{key} must hold numbers, has dtype {a.dtype}")
        if rule in _INTEGER_RULES and a.dtype.kind == "f":
            fail(f"{key} holds floating-point numbers (dtype {a.dtype}), must hold integer indices")
        if rule not in _INTEGER_RULES and a.dtype.kind != "f":
            unit = " (metres)" if key == "ball_position" else ""
            fail(f"{key} holds integers (dtype {a.dtype}), must hold floating-point numbers in SI units{unit}: "
                 "not a snapshot taichi_cbr wrote (positions in millimetres as whole numbers?); form the specimen again")
        arrays[key] = a
    # the ball count: what most per-ball arrays hold (ball_position first on a tie), so that one
    # short array is the one named
    per_ball = [k for k, (shape, _) in _ARRAYS.items() if shape[0] == "n"]
    lengths = {k: arrays[k].shape[0] for k in per_ball if arrays[k].ndim >= 1}
    n = -1
    if lengths:
        votes = {}
        for k in per_ball:
            if k in lengths:
                votes[lengths[k]] = votes.get(lengths[k], 0) + 1
        n = max(votes, key=lambda length: (votes[length], length == lengths.get("ball_position")))
    dims = {"n": n,
            "m": arrays["contact_pairs"].shape[0] if arrays["contact_pairs"].ndim == 2 else -1,
            "F": arrays["facet_body"].shape[0] if arrays["facet_body"].ndim == 1 else -1,
            "B": arrays["body_kn"].shape[0] if arrays["body_kn"].ndim == 1 else -1}
    if dims["n"] < 1:
        fail("ball_position and ball_radius must hold at least one ball")
    for key, (shape, rule) in _ARRAYS.items():
        a = arrays[key]
        want = tuple(dims[s] if isinstance(s, str) else s for s in shape)
        if a.shape != want:
            names = "x".join(str(s) for s in shape)
            others = ""
            if shape[0] == "n" and a.ndim >= 1 and a.shape[0] != dims["n"]:  # name the odd array, and the others
                same = sum(1 for k in per_ball if lengths.get(k) == dims["n"])
                with_position = lengths.get("ball_position") == dims["n"]
                others = (f": {a.shape[0]} entries where "
                          + (f"ball_position and {same - 1} other per-ball arrays" if with_position
                             else f"{same} other per-ball arrays") + f" hold {dims['n']} balls")
            fail(f"{key} has shape {a.shape}, expected ({names}) = {want} for {dims['n']} balls, {dims['m']} contacts, "
                 f"{dims['F']} facets and {dims['B']} wall bodies{others}")
        flat = a.reshape(-1)
        bad = np.flatnonzero(~np.isfinite(flat)) if a.dtype.kind == "f" else np.array([], dtype=int)
        if bad.size:
            idx = [int(i) for i in np.unravel_index(bad[0], a.shape)]
            which = ""
            if shape[0] == "n":
                which = f" (ball {idx[0]}" + (f", {_AXES[idx[-1]]}" if shape[-1] == 3 else "") + ")"
            fail(f"{key}{idx} is {flat[bad[0]]}{which}, must be a finite number: the checkpoint holds non-finite "
                 f"values ({bad.size} in {key}) and cannot be used; form the specimen again")
        if rule == "positive" and flat.size and flat.min() <= 0:
            i = int(np.argmin(flat))
            fail(f"{key}[{i}] is {flat[i]}, must be > 0" + (f" (ball {i})" if shape[0] == "n" else ""))
        if rule in ("non-negative", "index") and flat.size and flat.min() < 0:
            i = int(np.argmin(flat))
            fail(f"{key}[{i}] is {flat[i]}, must be >= 0")
        if rule == "ball" and flat.size and (flat.min() < 0 or flat.max() >= dims["n"]):
            fail(f"{key} names balls outside 0..{dims['n'] - 1}")
        if rule == "body" and flat.size and (flat.min() < 0 or flat.max() >= dims["B"]):
            fail(f"{key} names wall bodies outside 0..{dims['B'] - 1}")
    for key, lead in (("contact_history", (dims["m"],)), ("wall_contact_history", (dims["n"], dims["B"]))):
        if key not in snap:  # contact models' histories (snapshots of format 1 have none)
            continue
        a = np.asarray(snap[key])
        if a.dtype.kind not in "fiu" or a.shape[:len(lead)] != lead or a.ndim != len(lead) + 1:
            fail(f"{key} has shape {a.shape} and dtype {a.dtype}, expected numbers of shape {lead + ('h',)}")
        bad = np.flatnonzero(~np.isfinite(a.reshape(-1)))
        if bad.size:
            idx = [int(i) for i in np.unravel_index(bad[0], a.shape)]
            fail(f"{key}{idx} is {a.reshape(-1)[bad[0]]}: the checkpoint holds non-finite values ({bad.size} in {key}) "
                 "and cannot be used; form the specimen again")
    if len(list(snap["body_roles"])) != dims["B"]:
        fail(f"body_roles has {len(list(snap['body_roles']))} entries, expected {dims['B']}")
    for key in ("time", "step"):
        try:
            ok = np.isfinite(float(snap[key])) and float(snap[key]) >= 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            fail(f"{key} is {snap[key]!r}, must be a finite number >= 0")
    dt = snap.get("dt")
    if dt is not None and not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        fail(f"dt is {dt!r}, must be None or a positive number of seconds")


# --------------------------------------------------------------------------- formed specimens
def _mm(value_m: float) -> str:
    return f"{value_m * 1e3:.4g} mm"


def _class_radii(label) -> tuple[float, float] | None:
    """``(r_min, r_max)`` in m of a size-class label ``"4.75-9.5 mm"`` (SizeClass.label); None if not one."""
    if not isinstance(label, str):
        return None
    text = label.strip()
    if text.endswith("mm"):
        text = text[:-2].strip()
    lo, sep, hi = text.partition("-")
    try:
        d_min, d_max = float(lo), float(hi)
    except ValueError:
        return None
    if not (sep and np.isfinite(d_min) and np.isfinite(d_max) and 0 < d_min < d_max):
        return None
    return d_min / 2000.0, d_max / 2000.0


def worst_overlap(position_m, radius_m, limit: float = OVERLAP_LIMIT, block_pairs: int = 1 << 20):
    """The pair of balls overlapping most beyond ``limit`` (a fraction of the smaller radius), or None.

    Returns ``(i, j, overlap_m, fraction)`` with ``i < j``, overlap ``r_i + r_j - |x_i - x_j|``.
    The balls are sorted into cubic cells of edge ``2 r_max`` (a pair that touches lies in the
    same or in neighbouring cells); each cell's 13 forward neighbours and itself are looked up by
    a binary search in the sorted cell keys, in blocks of at most ``block_pairs`` candidate pairs
    (numpy only; 5000 balls take about 10 ms). The answer is the worst pair of all, unless more than
    ``4 block_pairs`` candidates were visited and one beyond the limit was found already: a file of
    many coincident balls is then refused with the worst pair seen, without visiting every pair.
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radius_m, dtype=np.float64).reshape(-1)
    n = len(r)
    if n < 2:
        return None
    cell = 2.0 * float(r.max())
    coords = np.empty((n, 3), dtype=np.int64)
    for axis in range(3):  # cell indices, gaps of empty cells shrunk to one: no overflow however far apart
        c = np.floor((p[:, axis] - p[:, axis].min()) / cell)
        unique, inverse = np.unique(c, return_inverse=True)
        step = np.where(np.diff(unique) == 1.0, 1, 2)
        coords[:, axis] = np.concatenate([[0], np.cumsum(step)])[inverse.reshape(-1)] + 1
    size = coords.max(axis=0) + 2  # one empty cell on each side for the neighbours' offsets

    def key(c):
        return (c[:, 0] * size[1] + c[:, 1]) * size[2] + c[:, 2]

    keys = key(coords)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    offsets = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) >= (0, 0, 0)]
    balls = np.arange(n)
    best, visited = None, 0
    for offset in offsets:
        if best is not None and visited > 4 * block_pairs:
            break
        target = key(coords + np.asarray(offset, dtype=np.int64))
        lo = np.searchsorted(sorted_keys, target, side="left")
        count = np.searchsorted(sorted_keys, target, side="right") - lo
        total = np.cumsum(count)
        if not total[-1]:
            continue
        cuts = np.searchsorted(total, np.arange(block_pairs, total[-1], block_pairs), side="left") + 1
        for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [n]])):
            if a >= b:
                continue
            cnt = count[a:b]
            if not cnt.sum():
                continue
            if best is not None and visited > 4 * block_pairs:
                break
            visited += int(cnt.sum())
            i = np.repeat(balls[a:b], cnt)
            first = np.repeat(np.cumsum(cnt) - cnt, cnt)
            j = order[np.repeat(lo[a:b], cnt) + np.arange(i.size) - first]
            if offset == (0, 0, 0):
                keep = i < j
                i, j = i[keep], j[keep]
            if not i.size:
                continue
            overlap = r[i] + r[j] - np.linalg.norm(p[i] - p[j], axis=1)
            fraction = overlap / np.minimum(r[i], r[j])
            worst = int(np.argmax(fraction))
            if fraction[worst] > limit and (best is None or fraction[worst] > best[3]):
                bi, bj = sorted((int(i[worst]), int(j[worst])))
                best = (bi, bj, float(overlap[worst]), float(fraction[worst]))
    return best


def validate_formed_specimen(snap: dict, meta: dict, where: str = "specimen file") -> None:
    """Check a formed specimen's balls against its metadata (module docstring); raises
    :class:`SnapshotInvalid` ``"<where>: <problem>"`` naming the ball, its value and the allowed
    range. ``snap`` must have passed :func:`validate_snapshot`."""
    again = "form the specimen again"

    def fail(problem):
        raise SnapshotInvalid(f"{where}: {problem}")

    forming = meta.get("forming") if isinstance(meta, dict) else None
    if not isinstance(forming, dict):
        return

    def number(source, name, key, positive=True):
        if not isinstance(source, dict) or source.get(key) is None:
            return None
        value = source[key]
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
        if not ok or (positive and value <= 0):
            fail(f"its metadata is damaged ({name}[{key!r}] is {value!r}, not a "
                 f"{'positive ' if positive else ''}finite number); {again}")
        return float(value)

    pos = np.asarray(snap["ball_position"], dtype=np.float64)
    rad = np.asarray(snap["ball_radius"], dtype=np.float64)
    cls = np.asarray(snap["ball_class"], dtype=np.int64)
    n = len(rad)

    # --- radii: the size classes the metadata records
    crushing = meta.get("crushing") or forming.get("crushing")
    fragments_from = 0.0
    if crushing:
        fragments_from = (number(crushing, "crushing", "min_fragment_radius_m", positive=False) or 0.0) \
            if isinstance(crushing, dict) else 0.0
    labels = forming.get("classes")
    if labels is not None:
        if not isinstance(labels, list) or not labels:
            fail(f"its forming metadata is damaged (classes is {labels!r}, not a list of size classes); {again}")
        bounds = []
        for k, label in enumerate(labels):
            b = _class_radii(label)
            if b is None:
                fail(f"its forming metadata is damaged (classes[{k}] is {label!r}, not a size class like "
                     f"'9.5-13.2 mm'); {again}")
            bounds.append(b)
        if cls.max() >= len(bounds):
            i = int(np.argmax(cls))
            fail(f"ball {i} has ball_class {cls[i]}, the metadata records {len(bounds)} size class"
                 f"{'es' if len(bounds) > 1 else ''} (ball_class 0..{len(bounds) - 1}: {', '.join(labels)}); {again}")
        lo = np.asarray([b[0] for b in bounds])[cls] * (1.0 - RADIUS_TOLERANCE)
        hi = np.asarray([b[1] for b in bounds])[cls] * (1.0 + RADIUS_TOLERANCE)
        if crushing:
            lo = np.minimum(lo, fragments_from)
        bad = np.flatnonzero((rad < lo) | (rad > hi))
        if bad.size:
            i = int(bad[0])
            c = int(cls[i])
            fail(f"ball {i} has radius {_mm(rad[i])}, outside the radii {_mm(bounds[c][0])} to {_mm(bounds[c][1])} "
                 f"of its size class {labels[c]} (ball_class {c}; tolerance {RADIUS_TOLERANCE:.1%}"
                 + (f", fragments from {_mm(fragments_from)}" if crushing else "")
                 + f"; {bad.size} such ball{'s' if bad.size > 1 else ''}): not a ball of this specimen's gradation; {again}")
    gradation = meta.get("specimen", {}).get("gradation") if isinstance(meta.get("specimen"), dict) else None
    if isinstance(gradation, dict) and gradation.get("sieve_mm") is not None:
        try:
            sieve = np.asarray(gradation["sieve_mm"], dtype=np.float64)
            passing = np.asarray(gradation["passing_percent"], dtype=np.float64)
            ok = sieve.ndim == 1 and sieve.shape == passing.shape and sieve.size >= 2 and np.all(np.isfinite(sieve))
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            fail(f"its specimen metadata is damaged (gradation {gradation!r} has no sieve sizes with their "
                 f"passing percentages); {again}")
        retained = np.flatnonzero(np.diff(passing) > 0)
        if retained.size:
            g_lo, g_hi = sieve[retained[0]] / 2000.0, sieve[retained[-1] + 1] / 2000.0
            low = min(g_lo * (1.0 - RADIUS_TOLERANCE), fragments_from) if crushing else g_lo * (1.0 - RADIUS_TOLERANCE)
            bad = np.flatnonzero((rad < low) | (rad > g_hi * (1.0 + RADIUS_TOLERANCE)))
            if bad.size:
                i = int(bad[0])
                fail(f"ball {i} has radius {_mm(rad[i])}, outside the radii {_mm(g_lo)} to {_mm(g_hi)} of the "
                     f"gradation {gradation.get('name', '')!s} the metadata records (sieves "
                     f"{sieve[retained[0]]:g}-{sieve[retained[-1] + 1]:g} mm; tolerance {RADIUS_TOLERANCE:.1%}); {again}")

    # --- the overlaps the forming left (a specimen formed soft has deeper ones)
    packing = forming.get("packing")
    recorded_overlap = number(packing, "forming['packing']", "overlap_max_over_radius", positive=False) \
        if isinstance(packing, dict) else None
    recorded_overlap = max(recorded_overlap or 0.0, 0.0)
    overlap_limit = max(OVERLAP_LIMIT, 2.0 * recorded_overlap)
    wall_tolerance = max(WALL_TOLERANCE, recorded_overlap)

    # --- inside the mould: its polygon side, its base, its top
    radius = number(forming, "forming", "mould_radius_m")
    if radius is not None:
        protocol = meta.get("protocol") if isinstance(meta.get("protocol"), dict) else {}
        res = protocol.get("mould_resolution", DEFAULT_MOULD_RESOLUTION)
        if isinstance(res, bool) or not isinstance(res, (int, float)) or res != int(res) or res < 3:
            fail(f"its protocol metadata is damaged (mould_resolution is {res!r}, not a whole number >= 3); {again}")
        res = int(res)
        normal = (2 * np.arange(res) + 1) * np.pi / res  # facet normals (walls.cylinder_side: corners at 2 pi k / res)
        reach = (pos[:, :2] @ np.stack([np.cos(normal), np.sin(normal)])).max(axis=1) + rad  # far side, normal to a facet
        allowed = radius + wall_tolerance * rad
        bad = np.flatnonzero(reach > allowed)
        if bad.size:
            i = int(bad[np.argmax((reach - allowed)[bad])])
            fail(f"ball {i} is outside the mould: its far side reaches {_mm(reach[i])} from the mould's axis (centre "
                 f"{_mm(float(np.hypot(*pos[i, :2])))} out, radius {_mm(rad[i])}), the mould's free inner radius is "
                 f"{_mm(radius)} ({res} flat facets; allowed up to {_mm(allowed[i])}, {wall_tolerance:.0%} of the ball's "
                 f"radius of wall overlap; {bad.size} such ball{'s' if bad.size > 1 else ''}); {again}")
    bottom = pos[:, 2] - rad
    bad = np.flatnonzero(bottom < -wall_tolerance * rad)
    if bad.size:
        i = int(bad[np.argmin(bottom[bad])])
        fail(f"ball {i} is below the mould's base: its bottom is at z = {_mm(bottom[i])} (centre z = {_mm(pos[i, 2])}, "
             f"radius {_mm(rad[i])}), allowed down to {_mm(-wall_tolerance * rad[i])} ({wall_tolerance:.0%} of its "
             f"radius of overlap with the base at z = 0; {bad.size} such ball{'s' if bad.size > 1 else ''}); {again}")
    mould_top = number(forming, "forming", "mould_height_m")
    if mould_top is not None:
        top = pos[:, 2] + rad
        bad = np.flatnonzero(top > mould_top + wall_tolerance * rad)
        if bad.size:
            i = int(bad[np.argmax(top[bad])])
            fail(f"ball {i} stands above the mould: its top is at z = {_mm(top[i])} (centre z = {_mm(pos[i, 2])}, "
                 f"radius {_mm(rad[i])}), the mould is {_mm(mould_top)} high (allowed up to "
                 f"{_mm(mould_top + wall_tolerance * rad[i])}; {bad.size} such ball{'s' if bad.size > 1 else ''}); {again}")

    # --- overlaps no formed packing has
    order = np.lexsort((pos[:, 2], pos[:, 1], pos[:, 0]))
    same = np.flatnonzero(np.all(pos[order[1:]] == pos[order[:-1]], axis=1))
    if same.size:
        i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        fail(f"balls {i} and {j} are at the same position ({', '.join(_mm(v) for v in pos[i])}): no formed packing "
             f"has two balls in one place ({same.size} such pair{'s' if same.size > 1 else ''}); {again}")
    worst = worst_overlap(pos, rad, overlap_limit)
    if worst is not None:
        i, j, overlap, fraction = worst
        fail(f"balls {i} and {j} overlap by {_mm(overlap)}, {fraction:.0%} of the smaller radius "
             f"({_mm(min(rad[i], rad[j]))}); allowed up to {overlap_limit:.0%} ("
             + ("twice the largest overlap the forming recorded" if overlap_limit > OVERLAP_LIMIT
                else "a formed packing overlaps by about 0.1%") + f"): no forming leaves them so; {again}")

    # --- the porosity the forming recorded
    recorded = number(forming, "forming", "porosity", positive=False)
    height = number(forming, "forming", "specimen_height_m")
    if height is None and isinstance(meta.get("specimen"), dict):
        height = number(meta["specimen"], "specimen", "height_m")
    if recorded is not None and radius is not None and height is not None:
        from taichi_cbr.engine.quantities import porosity_in_cylinder

        actual = porosity_in_cylinder(pos, rad, radius, 0.0, height)
        if abs(actual - recorded) > POROSITY_TOLERANCE:
            fail(f"its {n} balls give a porosity of {actual:.4f} in the mould (radius {_mm(radius)}) up to the specimen "
                 f"height {_mm(height)}, the forming recorded {recorded:.4f} (allowed {recorded - POROSITY_TOLERANCE:.4f} "
                 f"to {recorded + POROSITY_TOLERANCE:.4f}): the balls are not the specimen its metadata describes; {again}")
