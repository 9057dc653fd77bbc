"""The snapshot format: a :class:`~taichi_cbr.engine.Simulation`'s whole state as plain numpy.

What a snapshot holds (keys and units in docs/snapshot-format.md), and the numpy that reads,
checks and edits one without a simulation: the format names, the digest of a snapshot, the
contact histories of a snapshot as a model of another history size reads them, the neighbour
lists they make, and the editing of the ball set (:func:`replace_in_snapshot`). Taking and
restoring a snapshot is the simulation's own (:meth:`Simulation.snapshot`,
:meth:`Simulation.restore`). Contact forces in a snapshot are the ones the kernels computed in
the last step (pair forces, wall forces and contact points), never evaluated again; contact
histories are every value the contact model keeps, so that a restored simulation continues bit
for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SNAPSHOT_FORMAT = "taichi_cbr.snapshot/2"
READABLE_SNAPSHOT_FORMATS = ("taichi_cbr.snapshot/1", SNAPSHOT_FORMAT)


def check_format(snap: dict) -> None:
    """ValueError unless ``snap`` names a snapshot format this version reads."""
    if snap.get("format") not in READABLE_SNAPSHOT_FORMATS:
        raise ValueError(f"not a taichi_cbr snapshot (format {snap.get('format')!r}, expected one of "
                         f"{READABLE_SNAPSHOT_FORMATS})")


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


def history_values(snap: dict, history_key: str, shear_key: str, size: int, shape_lead) -> np.ndarray:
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


def neighbour_lists(snap: dict, history_size: int, ball_capacity: int):
    """The contact histories of ``snap`` as a full neighbour list in id order, CSR form: ``(start``
    (ball_capacity + 1,) int32, ``partner`` (2 P,) int64, ``history`` (2 P, history_size)``).

    Every pair is listed at both balls, in order of (ball, partner); the history is read at a
    pair's owner entry (the smaller id), the partner's entry holds its negative."""
    pairs = np.asarray(snap["contact_pairs"], dtype=np.int64).reshape(-1, 2)
    history = history_values(snap, "contact_history", "contact_shear_force", history_size, (len(pairs),))
    owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
    partner = np.concatenate([pairs[:, 1], pairs[:, 0]])
    sh = np.concatenate([history, -history])
    order = np.lexsort((partner, owner))
    owner, partner, sh = owner[order], partner[order], sh[order]
    start = np.zeros(ball_capacity + 1, dtype=np.int32)
    np.add.at(start, owner + 1, 1)
    start = np.cumsum(start).astype(np.int32)
    return start, partner, sh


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
