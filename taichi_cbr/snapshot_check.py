"""Checks of a checkpoint's snapshot before anything uses it: keys, shapes, finite values, ranges.

:func:`validate_snapshot` raises :class:`SnapshotInvalid` (a ValueError) naming the array and
the first bad entry. The rules follow what :meth:`taichi_cbr.engine.Simulation.restore` reads
(docs/snapshot-format.md): ``n`` balls, ``m`` contacts, ``F`` facets, ``B`` wall-body slots; the
contact models' histories (``contact_history`` (m, h), ``wall_contact_history`` (n, B, h)) when
present.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SnapshotInvalid", "validate_snapshot", "FORMED_SPECIMEN_KEYS"]

#: metadata a formed specimen (specimen.npz) has beside its snapshot
FORMED_SPECIMEN_KEYS = ("forming", "protocol", "params", "specimen")

# array -> (trailing shape, rule); "n", "m", "F", "B" are the counts above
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
    for key in _ARRAYS:
        a = np.asarray(snap[key])
        if a.dtype.kind not in "fiu":
            fail(f"{key} must hold numbers, has dtype {a.dtype}")
        arrays[key] = a
    dims = {"n": arrays["ball_radius"].shape[0] if arrays["ball_radius"].ndim == 1 else -1,
            "m": arrays["contact_pairs"].shape[0] if arrays["contact_pairs"].ndim == 2 else -1,
            "F": arrays["facet_body"].shape[0] if arrays["facet_body"].ndim == 1 else -1,
            "B": arrays["body_kn"].shape[0] if arrays["body_kn"].ndim == 1 else -1}
    if dims["n"] < 1:
        fail("ball_radius must be a 1-D array of at least one ball")
    for key, (shape, rule) in _ARRAYS.items():
        a = arrays[key]
        want = tuple(dims[s] if isinstance(s, str) else s for s in shape)
        if a.shape != want:
            names = "x".join(str(s) for s in shape)
            fail(f"{key} has shape {a.shape}, expected ({names}) = {want} for {dims['n']} balls, {dims['m']} contacts, "
                 f"{dims['F']} facets and {dims['B']} wall bodies")
        flat = a.reshape(-1)
        bad = np.flatnonzero(~np.isfinite(flat)) if a.dtype.kind == "f" else np.array([], dtype=int)
        if bad.size:
            idx = [int(i) for i in np.unravel_index(bad[0], a.shape)]
            fail(f"{key}{idx} is {flat[bad[0]]}: the checkpoint holds non-finite values ({bad.size} in {key}) "
                 "and cannot be used; form the specimen again")
        if rule == "positive" and flat.size and flat.min() <= 0:
            i = int(np.argmin(flat))
            fail(f"{key}[{i}] is {flat[i]}, must be > 0")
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
