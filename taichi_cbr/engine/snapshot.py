"""Snapshots of a :class:`~taichi_cbr.engine.Simulation` as plain numpy, and their restore.

The snapshot is the only thing renderers, writers and checkpoints read (keys and units in
docs/snapshot-format.md). Contact forces in it are the ones the kernels computed in the last
step (pair forces, wall forces and contact points), never evaluated again here; contact
histories are every value the contact model keeps, so that a restored simulation continues
bit for bit.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

SNAPSHOT_FORMAT = "taichi_cbr.snapshot/2"
READABLE_SNAPSHOT_FORMATS = ("taichi_cbr.snapshot/1", SNAPSHOT_FORMAT)


def take_snapshot(sim) -> dict:
    """``sim``'s state as a dict of numpy arrays and scalars, balls in stable-id order."""
    n = sim.n
    st = sim.s
    idx = st.index_of_id.to_numpy()[:n]
    get = lambda name: getattr(st, name).to_numpy()[idx]  # noqa: E731
    wall_history = st.wall_history.to_numpy()[idx].reshape(n, sim.MAX_BODIES, -1)
    snap = {
        "format": SNAPSHOT_FORMAT,
        "time": sim.time_s,
        "step": sim.step_count,
        "contact_model": sim.contact_model.name,
        "contact_parameters": sim.config.contact_parameter_values(),
        "contact_history_names": list(sim.contact_model.report_history()),
        "ball_position": get("pos"), "ball_velocity": get("vel"), "ball_angular_velocity": get("omega"),
        "ball_radius": get("radius"), "ball_mass": get("mass"), "ball_inertia": get("inertia"),
        "ball_kn": get("kn"), "ball_ks": get("ks"), "ball_friction": get("mu"), "ball_class": get("cls"),
        "ball_contact_force_magnitude": get("ball_force_sum"),
        "wall_contact_shear": wall_history[:, :, :3].copy(),
        "wall_contact_history": wall_history,
    }
    snap.update(_pair_contacts(sim, idx))
    snap.update(_wall_contacts(sim, idx))
    sim._pull_facets()
    snap["facet_vertices"] = sim._facets.copy()
    snap["facet_body"] = sim._facet_body.copy()
    snap["body_roles"] = [b["role"] if b is not None else "" for b in sim._bodies]
    snap["body_kn"] = np.array([b["kn"] if b else 0.0 for b in sim._bodies])
    snap["body_ks"] = np.array([b["ks"] if b else 0.0 for b in sim._bodies])
    snap["body_friction"] = np.array([b["friction"] if b else 0.0 for b in sim._bodies])
    snap["body_velocity"] = sim._body_velocity.copy()
    snap["body_force"] = sim._body_out()[:, :3].copy() if sim.step_count else np.zeros((sim.MAX_BODIES, 3))
    snap["gravity"] = sim._gravity.copy()
    snap["dt"] = sim._dt
    return snap


def snapshot_digest(snap: dict) -> str:
    """sha256 of every array and number of a snapshot, keys in sorted order: two snapshots with
    the same digest hold the same bits (the same state, the same contacts and forces)."""
    import hashlib

    h = hashlib.sha256()
    for key in sorted(snap):
        value = snap[key]
        if isinstance(value, (str, list, tuple, dict)) or value is None:
            h.update(f"{key}={value!r};".encode())
            continue
        arr = np.ascontiguousarray(value)
        h.update(f"{key}:{arr.dtype.str}:{arr.shape};".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def take_contact_forces(sim) -> dict:
    """The part of :func:`take_snapshot` a load measure needs, at about half its cost: the keys
    ``ball_position``, ``ball_radius``, ``contact_pairs``, ``contact_shear_force``,
    ``contact_normal_force``, ``contact_history``, ``wall_contact_force`` and
    ``wall_contact_point``, with the same values."""
    n = sim.n
    idx = sim.s.index_of_id.to_numpy()[:n]
    out = {"ball_position": sim.s.pos.to_numpy()[idx], "ball_radius": sim.s.radius.to_numpy()[idx]}
    out.update(_pair_contacts(sim, idx))
    out.update(_wall_contacts(sim, idx))
    return out


def _pair_contacts(sim, idx: np.ndarray) -> dict:
    """Ball pairs that touched in the last step or keep a history, from the kernels' results.

    Normal force on i = the pair's force on i (``pair_force``) minus its shear force (the
    first three history values); zero for a pair not evaluated since the last restore.
    """
    n = sim.n
    h = sim.s.history_size
    empty = {"contact_pairs": np.zeros((0, 2), np.int32), "contact_shear_force": np.zeros((0, 3)),
             "contact_normal_force": np.zeros((0, 3)), "contact_history": np.zeros((0, h))}
    if n == 0:
        return empty
    start = sim.s.nbr_start.to_numpy()[: n + 1]
    total = int(start[n])
    if total == 0:
        return empty
    lb = sim.lb
    nbr = lb.nbr_index.to_numpy()[:total]
    history = lb.nbr_history.to_numpy()[:total].reshape(total, h)
    fn = lb.pair_fn.to_numpy()[:total]
    force = lb.pair_force.to_numpy()[:total]
    owner = np.repeat(np.arange(n), np.diff(start))
    ids = sim.s.ball_id.to_numpy()[:n]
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


def _wall_contacts(sim, idx: np.ndarray) -> dict:
    """Per ball and wall body: the force of the last step on the ball and the touching point."""
    n, nb = sim.n, sim.MAX_BODIES
    force = np.zeros((n, nb, 3))
    point = np.zeros((n, nb, 3))
    n_wall = sim._n_wall if sim.step_count else 0
    if n and n_wall:
        balls = sim.s.wall_ball.to_numpy()[:n_wall]
        on_wall = sim.s.wb_force.to_numpy()[:n_wall]
        touching = sim.s.wb_kn.to_numpy()[:n_wall] > 0.0
        where = sim.s.wb_point.to_numpy()[:n_wall]
        ids = sim.s.ball_id.to_numpy()[balls]
        force[ids] = np.where(touching[..., None], -on_wall, 0.0)
        point[ids] = np.where(touching[..., None], where, 0.0)
    return {"wall_contact_force": force, "wall_contact_point": point}


def _history(snap: dict, history_key: str, shear_key: str, size: int, shape_lead) -> np.ndarray:
    """A history array of ``size`` values per contact from a snapshot (padded with zeros or cut
    when the snapshot's contact model keeps another number of values)."""
    data = snap.get(history_key)
    if data is None:
        data = snap[shear_key]
    out = np.zeros((*shape_lead, size))
    data = np.asarray(data, dtype=np.float64)
    if data.size == 0:  # no contacts (reshape cannot infer the length of an empty axis)
        return out
    data = data.reshape(*shape_lead, -1)
    k = min(size, data.shape[-1])
    out[..., :k] = data[..., :k]
    return out


def restore_snapshot(sim, snap: dict) -> None:
    """Replace ``sim``'s whole state by ``snap`` (continuation is bit-for-bit identical).

    A snapshot of another contact model is accepted: the histories it has are kept (the
    shear force always), values the model keeps and the snapshot lacks start at zero (a
    warning says which are dropped when the snapshot has more).
    """
    from taichi_cbr.engine.simulation import BufferOverflowError

    if snap.get("format") not in READABLE_SNAPSHOT_FORMATS:
        raise ValueError(f"not a taichi_cbr snapshot (format {snap.get('format')!r}, expected one of "
                         f"{READABLE_SNAPSHOT_FORMATS})")
    n = len(snap["ball_radius"])
    if n > sim._capacity:
        raise BufferOverflowError(f"snapshot has {n} balls, capacity is {sim._capacity}")
    s = sim.s
    hsize = s.history_size
    model_in_snap = str(snap.get("contact_model", "linear"))
    if model_in_snap != sim.contact_model.name:
        names = snap.get("contact_history_names")
        kept = len(names) if names is not None else 3
        if kept > hsize:
            warnings.warn(f"snapshot of contact model {model_in_snap!r} restored into a {sim.contact_model.name!r} "
                          f"simulation: {kept - hsize} history values per contact are dropped", RuntimeWarning,
                          stacklevel=3)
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
    wall_history = _history(snap, "wall_contact_history", "wall_contact_shear", hsize, (n, sim.MAX_BODIES))
    s.wall_history.from_numpy(pad(wall_history, wall_history.shape[1:]))
    s.ball_force_sum.fill(0.0)
    s.ball_contacts.fill(0)
    s.force.fill(0.0)
    s.torque.fill(0.0)
    sim.n = n
    sim._critical_cache = None
    sim.time_s = float(snap["time"])
    sim.step_count = int(snap["step"])
    sim._dt = snap.get("dt")
    sim._gravity = np.asarray(snap["gravity"], dtype=np.float64)
    r = np.asarray(snap["ball_radius"])
    sim._r_min = float(r.min()) if n else math.inf
    sim._r_max = float(r.max()) if n else 0.0
    # contact history as a full neighbour list in id (= memory) order; the history is read
    # at each pair's owner entry (smaller id), the partner's entry holds its negative
    pairs = np.asarray(snap["contact_pairs"], dtype=np.int64).reshape(-1, 2)
    history = _history(snap, "contact_history", "contact_shear_force", hsize, (len(pairs),))
    owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
    partner = np.concatenate([pairs[:, 1], pairs[:, 0]])
    sh = np.concatenate([history, -history])
    order = np.lexsort((partner, owner))
    owner, partner, sh = owner[order], partner[order], sh[order]
    start = np.zeros(cap + 1, dtype=np.int32)
    np.add.at(start, owner + 1, 1)
    start = np.cumsum(start).astype(np.int32)
    if len(owner) > sim.lb.pair_capacity:
        sim._grow_lists(pair_capacity=int(len(owner) * 1.3) + 16, what="neighbour pairs", needed=len(owner))
    s.nbr_start.from_numpy(start)
    nbr = np.zeros(sim.lb.pair_capacity, dtype=np.int32)
    nbr[: len(partner)] = partner
    sim.lb.nbr_index.from_numpy(nbr)
    shr = np.zeros((sim.lb.pair_capacity, hsize))
    shr[: len(partner)] = sh
    sim.lb.nbr_history.from_numpy(shr)
    # walls
    sim._bodies = [None] * sim.MAX_BODIES
    roles = list(snap["body_roles"])
    for b, role in enumerate(roles):
        if role:
            sim._bodies[b] = {"role": role, "kn": float(snap["body_kn"][b]), "ks": float(snap["body_ks"][b]),
                              "friction": float(snap["body_friction"][b])}
            s.body_kn[b] = float(snap["body_kn"][b])
            s.body_ks[b] = float(snap["body_ks"][b])
            s.body_mu[b] = float(snap["body_friction"][b])
    sim._facets = np.asarray(snap["facet_vertices"], dtype=np.float64).reshape(-1, 3, 3)
    sim._facet_body = np.asarray(snap["facet_body"], dtype=np.int32)
    sim._nf = len(sim._facet_body)
    sim._push_facets()
    sim._body_velocity = np.asarray(snap["body_velocity"], dtype=np.float64).copy()
    sim._last_pushed_velocity = None
    sim.s.wall_slot.fill(-1)
    sim._n_wall = 0
    sim._loads_valid = False
    sim._needs_rebuild = True


# ------------------------------------------------------------------ editing the ball set
#: per-ball physical state an added ball needs (keys of the snapshot, one row per ball)
NEW_BALL_KEYS = ("ball_position", "ball_velocity", "ball_angular_velocity", "ball_radius", "ball_mass",
                 "ball_inertia", "ball_kn", "ball_ks", "ball_friction", "ball_class")
#: per-ball results of the last step and per-ball contact histories: zero for an added ball
_ZERO_FOR_ADDED_KEYS = ("ball_contact_force_magnitude", "wall_contact_shear", "wall_contact_history",
                        "wall_contact_force", "wall_contact_point")
#: per-contact arrays, one row per entry of ``contact_pairs``
_PAIR_KEYS = ("contact_shear_force", "contact_normal_force", "contact_history")


@dataclass(frozen=True)
class BallRenumbering:
    """How the stable ids changed when balls were removed (and others added) in one operation.

    The balls that stay keep their order and are numbered 0..n_kept-1 (a ball's new id is its old
    id minus the number of removed balls with a smaller id); the added balls follow, n_kept.. in
    the order they were given.

    new_id_of_old: (n_old,) new id of every old ball, -1 for a removed one.
    added_ids: (k,) ids of the added balls.
    parent_of_added: (k,) old id of the removed ball each added ball comes from (-1: none).
    added_position_m: (k, 3) centres of the added balls when they were added [m].
    added_offset_m: (k, 3) centre of each added ball minus its parent's centre [m] (0 without parent).
    """

    new_id_of_old: np.ndarray
    added_ids: np.ndarray
    parent_of_added: np.ndarray
    added_position_m: np.ndarray
    added_offset_m: np.ndarray

    @property
    def removed_ids(self) -> np.ndarray:
        """Old ids of the removed balls, ascending."""
        return np.flatnonzero(self.new_id_of_old < 0)

    def carry(self, values, added_values) -> np.ndarray:
        """A per-ball array of the old ids (first axis) as one of the new ids: the kept balls' rows,
        then ``added_values`` (one row per added ball)."""
        values = np.asarray(values)
        if len(values) != len(self.new_id_of_old):
            raise ValueError(f"values have {len(values)} rows, the renumbering maps {len(self.new_id_of_old)} balls")
        added = np.asarray(added_values, dtype=values.dtype).reshape((len(self.added_ids),) + values.shape[1:])
        return np.concatenate([values[self.new_id_of_old >= 0], added])

    def carry_positions(self, reference_m) -> np.ndarray:
        """Reference positions (n_old, 3) [m] for the new ids: an added ball with a parent starts at
        its parent's reference plus its offset (so it inherits the parent's displacement), one
        without a parent at its own centre (displacement 0)."""
        ref = np.asarray(reference_m, dtype=np.float64).reshape(-1, 3)
        has_parent = self.parent_of_added >= 0
        added = self.added_position_m.copy()
        added[has_parent] = ref[self.parent_of_added[has_parent]] + self.added_offset_m[has_parent]
        return self.carry(ref, added)


def _check_new_balls(new_balls: dict) -> int:
    """Number of balls in ``new_balls`` (dict of NEW_BALL_KEYS); ValueError for a missing key,
    a wrong shape or a value out of range."""
    missing = [k for k in NEW_BALL_KEYS if k not in new_balls]
    if missing:
        raise ValueError(f"new balls lack {', '.join(missing)} (needed: {', '.join(NEW_BALL_KEYS)})")
    k = len(np.asarray(new_balls["ball_radius"]).reshape(-1))
    for key in NEW_BALL_KEYS:
        a = np.asarray(new_balls[key])
        want = (k, 3) if key in ("ball_position", "ball_velocity", "ball_angular_velocity") else (k,)
        if a.shape != want:
            raise ValueError(f"new balls' {key} has shape {a.shape}, expected {want}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"new balls' {key} contains non-finite values")
    for key in ("ball_radius", "ball_mass", "ball_inertia", "ball_kn", "ball_ks"):
        if np.any(np.asarray(new_balls[key]) <= 0.0):
            raise ValueError(f"new balls' {key} must be > 0")
    if np.any(np.asarray(new_balls["ball_friction"]) < 0.0):
        raise ValueError("new balls' ball_friction must be >= 0")
    return k


def replace_in_snapshot(snap: dict, remove_ids, new_balls: dict | None = None, parents=None):
    """``snap`` with the balls ``remove_ids`` taken out and ``new_balls`` appended; returns
    ``(edited snapshot, BallRenumbering)``. ``snap`` itself is not changed.

    Every contact of a removed ball is dropped (its pairs and its wall histories); every other
    contact keeps its history and its last forces, under the new ids (see
    :class:`BallRenumbering`). Added balls have no contact history. ``new_balls``: dict of
    :data:`NEW_BALL_KEYS` (SI units, as the snapshot's); ``parents``: per added ball the old id
    of the ball it comes from, or -1 (None: -1 for all). Cost O(balls + contacts), numpy only.
    """
    n = len(snap["ball_radius"])
    remove_ids = np.asarray(remove_ids, dtype=np.int64).reshape(-1)
    if remove_ids.size and (remove_ids.min() < 0 or remove_ids.max() >= n):
        raise ValueError(f"ball ids to remove must be in [0, {n - 1}], got {remove_ids.min()}..{remove_ids.max()}")
    if len(np.unique(remove_ids)) != len(remove_ids):
        raise ValueError("ball ids to remove contain duplicates")
    k = _check_new_balls(new_balls) if new_balls is not None else 0
    parents = np.full(k, -1, dtype=np.int64) if parents is None else np.asarray(parents, dtype=np.int64).reshape(-1)
    if len(parents) != k or np.any(parents >= n) or np.any(parents < -1):
        raise ValueError(f"parents must give one old id in [-1, {n - 1}] per added ball ({k})")
    keep = np.ones(n, dtype=bool)
    keep[remove_ids] = False
    n_kept = int(keep.sum())
    new_id = np.full(n, -1, dtype=np.int64)
    new_id[keep] = np.arange(n_kept)
    out = dict(snap)
    for key in NEW_BALL_KEYS + _ZERO_FOR_ADDED_KEYS:
        if key not in snap:
            continue
        old = np.asarray(snap[key])
        if key in NEW_BALL_KEYS and k:
            added = np.asarray(new_balls[key], dtype=old.dtype)
        else:
            added = np.zeros((k,) + old.shape[1:], dtype=old.dtype)
        out[key] = np.concatenate([old[keep], added])
    pairs = np.asarray(snap["contact_pairs"], dtype=np.int64).reshape(-1, 2)
    both = keep[pairs[:, 0]] & keep[pairs[:, 1]] if len(pairs) else np.zeros(0, dtype=bool)
    out["contact_pairs"] = new_id[pairs[both]].astype(np.int32).reshape(-1, 2)
    for key in _PAIR_KEYS:
        if key in snap:
            out[key] = np.asarray(snap[key])[both]
    positions = np.asarray(out["ball_position"])[n_kept:]
    offsets = np.zeros((k, 3))
    with_parent = parents >= 0
    offsets[with_parent] = positions[with_parent] - np.asarray(snap["ball_position"])[parents[with_parent]]
    renumbering = BallRenumbering(new_id, np.arange(n_kept, n_kept + k), parents, positions.copy(), offsets)
    return out, renumbering
