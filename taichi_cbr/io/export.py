"""Exports for ParaView and pandas: VTK time series, force chains, CSV / NumPy tables.

Writers only read *snapshots* (``docs/snapshot-format.md``) and the per-step table of the
penetration stage; they never touch a running simulation. Lengths are in m, forces in N,
times in s (simulated), unless a column name says otherwise.

Layout written by :class:`Exporter` into ``out_dir``::

    vtk/<movie>.pvd             every frame of the movie: balls (part 0), contacts (part 1),
                                one wall mesh per body (part 2 + body index)
    vtk/<movie>_balls.pvd       the same frames, one kind per collection, so that ParaView
    vtk/<movie>_contacts.pvd    filters (Glyph by radius, Tube) apply directly
    vtk/<movie>_walls.pvd
    vtk/<movie>/balls_000012.vtp, contacts_000012.vtp, wall_<role>_000012.vtp
    steps.csv                   per-step record of the penetration (units in the header)
    balls_final.csv / .npz      final per-ball state
    export.json                 format, package version, parameters, columns, frame index

Movies are the observer's movies: ``forming`` and ``penetration`` (the surcharge stage is
the first frame of ``penetration``; the last frame is the end of the penetration at 8 mm).
``taichi-cbr export CHECKPOINT`` (:func:`export_snapshot`) writes the one-frame movie
``checkpoint``, ``balls_checkpoint.csv`` / ``.npz`` and the index ``export_checkpoint.json``.

Balls (``.vtp`` points, one per ball in stable-id order) carry point data ``id``,
``radius`` (m), ``size_class``, ``mass`` (kg), ``velocity`` (m/s), ``angular_velocity``
(rad/s), ``displacement`` (m, since the reference: the start of the penetration stage when
the run sets it, else the movie's first frame), ``displacement_magnitude`` (m),
``contact_force`` (N, sum of the ball's contact-force magnitudes, from the engine) and
``contacts`` (number of ball-ball and ball-wall contacts).

Contacts (``.vtp`` lines, the force chains): points are the ball centres (point ``k`` =
ball ``k``) followed by one point per ball-wall contact (the touching point on the wall).
One line per touching ball pair (``kind`` 0, from the snapshot's ``contact_pairs``) and one
per ball-wall contact (``kind`` 1, ball centre to the wall point). Cell data: ``kind``,
``ball_i``, ``ball_j`` (-1 for a wall), ``body`` (wall-body index, -1 for a ball pair),
``normal_force``, ``shear_force``, ``force`` (3-vectors, N, **on ball i**, the engine's
convention), their magnitudes ``normal_force_magnitude``, ``shear_force_magnitude``,
``force_magnitude`` (N). The force on a wall body is minus the sum of its lines' ``force``.

Contact forces are the ones the engine computed in its last step (the snapshot's
``contact_normal_force``, ``contact_shear_force``, ``wall_contact_force`` and
``wall_contact_point``, whatever the contact model), never evaluated again here.

Walls: one triangle mesh per body (cell data ``body``), field data ``role``,
``body_force`` (N, the engine's sum over the body's contacts in the last step) and
``body_velocity`` (m/s). Every file carries field data ``time_s``, ``step``, ``movie``,
``stage``, ``caption`` and ``package_version``.

Every file is written to a temporary file and renamed into place, and the ``.pvd`` files
are rewritten after each frame, so the files of a stopped run are complete up to the last
written frame.

Public API: :class:`Exporter`, :class:`ObserverList`, :func:`combine_observers`,
:func:`wall_contacts`, :func:`contact_table`, :func:`balls_mesh`, :func:`contacts_mesh`,
:func:`wall_meshes`, :func:`write_table_csv`, :func:`ball_table`, :func:`export_snapshot`,
:data:`STEP_COLUMNS`, :data:`BALL_COLUMNS`.
"""

from __future__ import annotations

import json
import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Callable, Mapping

import warnings

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.io.files import json_default as _json_default
from taichi_cbr.io.files import write_atomically
from taichi_cbr.io.files import write_json as _write_json

__all__ = [
    "EXPORT_FORMAT",
    "EXPORT_CHOICES",
    "STEP_COLUMNS",
    "BALL_COLUMNS",
    "Exporter",
    "ObserverList",
    "combine_observers",
    "wall_contacts",
    "contact_table",
    "balls_mesh",
    "contacts_mesh",
    "wall_meshes",
    "write_table_csv",
    "ball_table",
    "export_snapshot",
]

EXPORT_FORMAT = "taichi_cbr.export/1"
#: values of ``run_virtual_cbr(export=...)`` / ``taichi-cbr run --export``: "vtk" = VTK series + tables
EXPORT_CHOICES = ("vtk", "tables")

#: Columns of ``steps.csv`` (the per-step record of the penetration stage) and their meaning.
STEP_COLUMNS = {
    "time_s": "simulated time, s",
    "depth_mm": "penetration depth below the first contact of the indenter, mm (constant in the rows of the "
                "holds, where the indenter stands still; falling in an unload segment)",
    "force_kN": "vertical force of the balls on the indenter, kN",
    "surcharge_stress_kPa": "stress the balls exert on the surcharge ring (a dead weight) at this step, kPa",
    "servo_velocity_mm_s": "surcharge ring velocity, mean over the stepping launch, mm/s (positive = downwards)",
    "servo_held": "1 when the mean surcharge stress over this row's window (1 mm of depth, or the hold) was within "
                  "the tolerance of the target (taichi_cbr.lab.penetration.check_surcharge), else 0",
    "kinetic_energy_J": "kinetic energy of all balls, J (every diagnostics_interval_steps steps, NaN between)",
    "contact_count": "ball-ball + ball-wall contacts (every diagnostics_interval_steps steps, NaN between)",
    "unbalanced_force_ratio": "mean unbalanced force / mean contact force, - (every diagnostics_interval_steps "
                              "steps, NaN between)",
    "crushed_balls": "balls crushed (replaced by their fragments) since the previous row (only with crushing)",
    "segment": "0 in the rows of the CBR push and its hold, then 1, 2, ... in those of the segments after it "
               "(PenetrationConfig.segments, taichi_cbr.lab.segments)",
    "surcharge_heave_mm": "height of the surcharge ring above its height at the indenter's first contact, mm "
                          "(positive = up; read after every stepping launch, linear in time within it)",
    "base_force_kN": "vertical force of the balls on the mould's base, kN (positive = pushing down)",
}

#: Columns of ``balls_final.csv`` / keys of ``balls_final.npz``.
BALL_COLUMNS = {
    "id": "stable ball id (order of creation)",
    "size_class": "size-class index (0 = finest)",
    "radius_m": "radius, m",
    "mass_kg": "mass, kg",
    "x_m": "centre x, m", "y_m": "centre y, m", "z_m": "centre z, m",
    "vx_m_s": "velocity x, m/s", "vy_m_s": "velocity y, m/s", "vz_m_s": "velocity z, m/s",
    "wx_rad_s": "angular velocity x, rad/s", "wy_rad_s": "angular velocity y, rad/s",
    "wz_rad_s": "angular velocity z, rad/s",
    "dx_m": "displacement x since the reference, m", "dy_m": "displacement y since the reference, m",
    "dz_m": "displacement z since the reference, m", "displacement_m": "displacement magnitude, m",
    "contact_force_N": "sum of the ball's contact-force magnitudes, N",
    "contacts": "number of ball-ball and ball-wall contacts",
}

_INT_COLUMNS = {"id", "size_class", "contacts", "servo_held", "crushed_balls", "segment"}


# --------------------------------------------------------------------------- files


def _atomic(path: Path, write: Callable[[str], None]) -> Path:
    """Write ``path`` atomically (see :func:`taichi_cbr.io.files.write_atomically`)."""
    return write_atomically(path, write)


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("_") or "movie"


def write_table_csv(path, columns: Mapping[str, Any]) -> Path:
    """Write equal-length columns as CSV (header = the names, units in them), atomically.

    Columns named in ``_INT_COLUMNS`` are written as integers, others as the shortest text
    that reads back to the same float64 (``nan``/``inf`` as such), so ``pandas.read_csv``
    and ``numpy.loadtxt`` get the values back exactly.
    """
    names = list(columns)
    arrays = [np.asarray(columns[n]).reshape(-1) for n in names]
    lengths = {len(a) for a in arrays}
    if len(lengths) > 1:
        raise ValueError(f"columns of unequal length: {dict(zip(names, map(len, arrays)))}")
    values = [(a.astype(np.int64) if n in _INT_COLUMNS else a.astype(np.float64)).tolist()
              for n, a in zip(names, arrays)]

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            fh.write(",".join(names) + "\n")
            fh.writelines(",".join(map(repr, row)) + "\n" for row in zip(*values))

    return _atomic(Path(path), write)


def wall_contacts(snapshot: Mapping[str, Any]) -> dict:
    """Ball-wall contacts of a snapshot, as the engine computed them in its last step.

    Returns arrays over the W contacts: ``ball`` (W,) ball id, ``body`` (W,) body index,
    ``point`` (W,3) touching point on the wall, m, ``normal_force`` and ``shear_force`` (W,3)
    on the ball, N (shear: the stored shear history; normal: the contact force minus it).
    A snapshot of format 1 has no wall forces: it gives no wall contacts (with a warning).
    """
    if "wall_contact_force" not in snapshot:
        warnings.warn("snapshot of format 1: it holds no ball-wall contact forces, none are exported",
                      RuntimeWarning, stacklevel=2)
        return {"ball": np.zeros(0, np.int64), "body": np.zeros(0, np.int64), "point": np.zeros((0, 3)),
                "normal_force": np.zeros((0, 3)), "shear_force": np.zeros((0, 3))}
    force = np.asarray(snapshot["wall_contact_force"], dtype=np.float64)
    point = np.asarray(snapshot["wall_contact_point"], dtype=np.float64)
    shear = np.asarray(snapshot["wall_contact_shear"], dtype=np.float64)
    ball, body = np.nonzero(np.any(force != 0.0, axis=2))  # sorted by ball, then body
    return {"ball": ball.astype(np.int64), "body": body.astype(np.int64), "point": point[ball, body],
            "normal_force": force[ball, body] - shear[ball, body], "shear_force": shear[ball, body]}


def contact_table(snapshot: Mapping[str, Any]) -> dict:
    """Every contact of a snapshot: the ball pairs (from the snapshot) then the ball-wall contacts.

    Arrays over the C contacts: ``kind`` (0 ball-ball, 1 ball-wall), ``ball_i``, ``ball_j``
    (-1 for a wall), ``body`` (-1 for a ball pair), ``point_j`` (C,3) the other end (centre of
    ball j or the point on the wall), ``normal_force``, ``shear_force`` (C,3) on ball i, N.
    """
    pos = np.asarray(snapshot["ball_position"], dtype=np.float64).reshape(-1, 3)
    pairs = np.asarray(snapshot.get("contact_pairs", np.zeros((0, 2), int)), dtype=np.int64).reshape(-1, 2)
    fn = np.asarray(snapshot.get("contact_normal_force", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    fs = np.asarray(snapshot.get("contact_shear_force", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    w = wall_contacts(snapshot)
    nb, nw = len(pairs), len(w["ball"])
    names = list(snapshot.get("contact_history_names", ("shear_x", "shear_y", "shear_z")))
    pair_history = np.asarray(snapshot.get("contact_history", fs), dtype=np.float64).reshape(nb, -1) if nb \
        else np.zeros((0, len(names)))
    wall_history = np.asarray(snapshot.get("wall_contact_history", np.zeros((0, 0, len(names)))), dtype=np.float64)
    wall_history = wall_history[w["ball"], w["body"]] if nw else np.zeros((0, pair_history.shape[1]))
    return {
        "history_names": names,
        "history": np.concatenate([pair_history, wall_history.reshape(nw, pair_history.shape[1])]),
        "kind": np.concatenate([np.zeros(nb, np.int32), np.ones(nw, np.int32)]),
        "ball_i": np.concatenate([pairs[:, 0], w["ball"]]).astype(np.int64),
        "ball_j": np.concatenate([pairs[:, 1], np.full(nw, -1)]).astype(np.int64),
        "body": np.concatenate([np.full(nb, -1), w["body"]]).astype(np.int64),
        "point_j": np.concatenate([pos[pairs[:, 1]], w["point"]]),
        "normal_force": np.concatenate([fn, w["normal_force"]]),
        "shear_force": np.concatenate([fs, w["shear_force"]]),
    }


# --------------------------------------------------------------------------- meshes


def _pv():
    import pyvista as pv

    return pv


def _ascii(text: str) -> str:
    """VTK string arrays are ASCII: the captions' middle dots become '|', other symbols '?'."""
    return text.replace("\u00b7", "|").encode("ascii", "replace").decode("ascii")


def _field_data(mesh, info: Mapping[str, Any]) -> None:
    for key, value in info.items():
        if isinstance(value, str):
            mesh.field_data[key] = [_ascii(value)]
        elif value is not None:
            mesh.field_data[key] = np.atleast_1d(np.asarray(value))


def _displacement(pos: np.ndarray, reference) -> np.ndarray:
    if reference is None:
        return np.zeros_like(pos)
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    out = np.zeros_like(pos)
    m = min(len(ref), len(pos))  # balls added after the reference have moved 0
    out[:m] = pos[:m] - ref[:m]
    return out


def _ball_contacts(n: int, table: Mapping[str, np.ndarray]) -> np.ndarray:
    count = np.bincount(table["ball_i"], minlength=n)
    j = table["ball_j"]
    count += np.bincount(j[j >= 0], minlength=n)
    return count[:n].astype(np.int32)


def balls_mesh(snapshot: Mapping[str, Any], reference_positions=None, table=None, info=None):
    """Point cloud of the balls (PolyData with one vertex per ball); see the module docstring."""
    pv = _pv()
    pos = np.array(snapshot["ball_position"], dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    mesh = pv.PolyData(pos.copy()) if n else pv.PolyData()
    if n:
        disp = _displacement(pos, reference_positions)
        table = table if table is not None else contact_table(snapshot)
        mesh.point_data["id"] = np.arange(n, dtype=np.int64)
        mesh.point_data["radius"] = np.array(snapshot["ball_radius"], dtype=np.float64)
        mesh.point_data["size_class"] = np.array(snapshot["ball_class"], dtype=np.int32)
        mesh.point_data["mass"] = np.array(snapshot["ball_mass"], dtype=np.float64)
        mesh.point_data["velocity"] = np.array(snapshot["ball_velocity"], dtype=np.float64)
        mesh.point_data["angular_velocity"] = np.array(snapshot["ball_angular_velocity"], dtype=np.float64)
        mesh.point_data["displacement"] = disp
        mesh.point_data["displacement_magnitude"] = np.linalg.norm(disp, axis=1)
        mesh.point_data["contact_force"] = np.array(snapshot["ball_contact_force_magnitude"], dtype=np.float64)
        mesh.point_data["contacts"] = _ball_contacts(n, table)
    _field_data(mesh, info or {})
    return mesh


def contacts_mesh(snapshot: Mapping[str, Any], table=None, info=None):
    """Force-chain lines (PolyData): ball pairs and ball-wall contacts; see the module docstring."""
    pv = _pv()
    pos = np.array(snapshot["ball_position"], dtype=np.float64).reshape(-1, 3)
    t = table if table is not None else contact_table(snapshot)
    n, c = len(pos), len(t["kind"])
    wall = t["kind"] == 1
    points = np.vstack([pos, t["point_j"][wall]]) if n else np.zeros((0, 3))
    if c == 0:
        mesh = pv.PolyData(points) if len(points) else pv.PolyData()
        if len(points):
            mesh.verts = np.zeros(0, dtype=np.int64)
    else:
        end = t["ball_j"].copy()
        end[wall] = n + np.arange(int(wall.sum()))
        lines = np.column_stack([np.full(c, 2), t["ball_i"], end]).ravel()
        mesh = pv.PolyData(points, lines=lines)
        fn, fs = t["normal_force"], t["shear_force"]
        f = fn + fs
        cd = mesh.cell_data
        cd["kind"] = t["kind"].astype(np.int32)
        cd["ball_i"] = t["ball_i"]
        cd["ball_j"] = t["ball_j"]
        cd["body"] = t["body"].astype(np.int32)
        cd["normal_force"] = fn
        cd["shear_force"] = fs
        cd["force"] = f
        cd["normal_force_magnitude"] = np.linalg.norm(fn, axis=1)
        cd["shear_force_magnitude"] = np.linalg.norm(fs, axis=1)
        cd["force_magnitude"] = np.linalg.norm(f, axis=1)
        for k, name in enumerate(t.get("history_names", [])[3:], start=3):  # beyond the shear force
            cd[name] = t["history"][:, k]
    _field_data(mesh, info or {})
    return mesh


def wall_meshes(snapshot: Mapping[str, Any], info=None) -> dict:
    """{body index: (role, triangle PolyData)} of every wall body with facets."""
    pv = _pv()
    facets = np.asarray(snapshot.get("facet_vertices", np.zeros((0, 3, 3))), dtype=np.float64).reshape(-1, 3, 3)
    fbody = np.asarray(snapshot.get("facet_body", np.zeros(0, int)), dtype=np.int64).reshape(-1)
    roles = list(snapshot.get("body_roles", []))
    bforce = np.asarray(snapshot.get("body_force", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    bvel = np.asarray(snapshot.get("body_velocity", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    out = {}
    for b in np.unique(fbody):
        tri = facets[fbody == b]
        k = len(tri)
        faces = np.column_stack([np.full(k, 3), np.arange(3 * k).reshape(k, 3)]).ravel()
        mesh = pv.PolyData(tri.reshape(-1, 3).copy(), faces=faces)
        mesh.cell_data["body"] = np.full(k, b, dtype=np.int32)
        role = str(roles[b]) if b < len(roles) and roles[b] else f"body{b}"
        extra = {"role": role, "body": int(b),
                 "body_force": bforce[b] if b < len(bforce) else np.zeros(3),
                 "body_velocity": bvel[b] if b < len(bvel) else np.zeros(3)}
        _field_data(mesh, {**extra, **(info or {})})
        out[int(b)] = (role, mesh)
    return out


def ball_table(snapshot: Mapping[str, Any], reference_positions=None, table=None) -> dict:
    """Per-ball state as columns (:data:`BALL_COLUMNS`), in stable-id order."""
    pos = np.asarray(snapshot["ball_position"], dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    vel = np.asarray(snapshot["ball_velocity"], dtype=np.float64).reshape(-1, 3)
    om = np.asarray(snapshot["ball_angular_velocity"], dtype=np.float64).reshape(-1, 3)
    disp = _displacement(pos, reference_positions)
    table = table if table is not None else contact_table(snapshot)
    cols = {"id": np.arange(n), "size_class": np.asarray(snapshot["ball_class"]),
            "radius_m": np.asarray(snapshot["ball_radius"], dtype=np.float64),
            "mass_kg": np.asarray(snapshot["ball_mass"], dtype=np.float64)}
    for k, ax in enumerate("xyz"):
        cols[f"{ax}_m"] = pos[:, k]
    for k, ax in enumerate("xyz"):
        cols[f"v{ax}_m_s"] = vel[:, k]
    for k, ax in enumerate("xyz"):
        cols[f"w{ax}_rad_s"] = om[:, k]
    for k, ax in enumerate("xyz"):
        cols[f"d{ax}_m"] = disp[:, k]
    cols["displacement_m"] = np.linalg.norm(disp, axis=1)
    cols["contact_force_N"] = np.asarray(snapshot["ball_contact_force_magnitude"], dtype=np.float64)
    cols["contacts"] = _ball_contacts(n, table)
    assert list(cols) == list(BALL_COLUMNS)
    return cols


# --------------------------------------------------------------------------- observers


class ObserverList:
    """Several observers behind one ``observe()``; the snapshot is taken at most once per call.

    Observers that are ``None`` are dropped. ``observe`` returns True if any observer used
    the snapshot.
    """

    def __init__(self, *observers) -> None:
        self.observers = [o for o in observers if o is not None]

    def observe(self, stage, sim_time_s, snapshot_fn, caption="", movie=None, **kwargs) -> bool:
        cache = []

        def once():
            if not cache:
                cache.append(snapshot_fn())
            return cache[0]

        used = False
        for o in self.observers:
            used = bool(o.observe(stage, sim_time_s, once, caption, movie, **kwargs)) or used
        return used

    def balls_replaced(self, renumbering) -> None:
        """Pass a change of the ball ids on to the observers that keep per-ball arrays."""
        for o in self.observers:
            hook = getattr(o, "balls_replaced", None)
            if hook is not None:
                hook(renumbering)


def combine_observers(*observers):
    """None, the only observer, or an :class:`ObserverList` of the ones that are not None."""
    present = [o for o in observers if o is not None]
    if not present:
        return None
    return present[0] if len(present) == 1 else ObserverList(*present)


class _Series:
    def __init__(self, name: str) -> None:
        self.name = name
        self.frames: list[dict] = []
        self.reference: np.ndarray | None = None
        self.last_time: float | None = None
        self.last_stage: str | None = None


class Exporter:
    """Writes VTK frames at most once per ``interval_s`` of simulated time, and the tables.

    Has the ``observe()`` interface of :class:`~taichi_cbr.io.render.SnapshotObserver`: the
    stages call it as often as they like; a frame of ``movie`` (default: the stage name) is
    written (and only then the snapshot taken) when the simulated time advanced by
    ``interval_s`` since that movie's last frame, or the stage changed. A frame at the same
    simulated time as the movie's last frame replaces it (simulated times in a ``.pvd`` stay
    unique). ``vtk=False`` writes only the tables and the index. ``metadata`` (JSON-able:
    parameters, seed, ...) goes into the index ``out_dir/<index_name>`` (``export.json``),
    rewritten after every file. See the module docstring for the files.
    """

    def __init__(self, out_dir, interval_s: float = 0.02, *, vtk: bool = True, metadata: dict | None = None,
                 enabled: bool = True, index_name: str = "export.json") -> None:
        if not (isinstance(interval_s, (int, float)) and interval_s > 0 and math.isfinite(interval_s)):
            raise ValueError(f"interval_s must be a positive simulated time in s, got {interval_s!r}")
        self.out_dir = Path(out_dir)
        self.vtk_dir = self.out_dir / "vtk"
        self.interval_s = float(interval_s)
        self.vtk = bool(vtk)
        self.enabled = bool(enabled)
        self.metadata = dict(metadata or {})
        self.index_path = self.out_dir / index_name
        self.reference: np.ndarray | None = None
        self.tables: dict[str, dict] = {}
        self._series: dict[str, _Series] = {}

    # ---------------------------------------------------------------- frames
    def set_reference(self, positions) -> None:
        """Positions (N,3), m, that ``displacement`` is measured from in the frames that follow."""
        self.reference = None if positions is None else np.array(positions, dtype=np.float64).reshape(-1, 3)

    def balls_replaced(self, renumbering) -> None:
        """The ball ids changed (:class:`~taichi_cbr.engine.snapshot.BallRenumbering`): carry the
        reference positions over, so that a fragment inherits its parent's displacement."""
        if self.reference is not None:
            self.reference = renumbering.carry_positions(self.reference)
        for series in self._series.values():
            if series.reference is not None:
                series.reference = renumbering.carry_positions(series.reference)

    @property
    def frames(self) -> list[dict]:
        return [f for s in self._series.values() for f in s.frames]

    def observe(self, stage: str, sim_time_s: float, snapshot_fn: Callable[[], Mapping[str, Any]], caption: str = "",
                movie: str | None = None, reference_positions=None) -> bool:
        """Write a frame of ``movie`` if one is due; True if it did (``snapshot_fn`` only called then)."""
        if not (self.enabled and self.vtk):
            return False
        s = self._series.get(_safe_name(movie or stage))
        due = (s is None or s.last_time is None or stage != s.last_stage
               or sim_time_s - s.last_time >= self.interval_s * (1 - 1e-9))
        if not due:
            return False
        self.write_frame(snapshot_fn(), movie=movie or stage, stage=stage, caption=caption,
                         reference_positions=reference_positions)
        return True

    def write_frame(self, snapshot: Mapping[str, Any], *, movie: str, stage: str = "", caption: str = "",
                    reference_positions=None) -> dict:
        """Write one frame of ``movie`` now (balls, contacts, walls, then the ``.pvd`` files).

        Returns the frame's record (also in ``export.json``).
        """
        name = _safe_name(movie)
        s = self._series.setdefault(name, _Series(name))
        t = float(snapshot.get("time", 0.0))
        pos = np.asarray(snapshot["ball_position"], dtype=np.float64).reshape(-1, 3)
        if s.reference is None:
            s.reference = pos.copy()
        elif len(s.reference) < len(pos):  # balls added since: they start at their place
            s.reference = np.vstack([s.reference, pos[len(s.reference):]])
        if reference_positions is not None:
            ref = reference_positions
        elif self.reference is not None and len(self.reference) == len(pos):
            ref = self.reference
        else:
            ref = s.reference
        replace = bool(s.frames) and s.frames[-1]["time_s"] == t
        index = s.frames[-1]["index"] if replace else (s.frames[-1]["index"] + 1 if s.frames else 0)
        info = {"time_s": t, "step": int(snapshot.get("step", 0)), "movie": name, "stage": str(stage),
                "caption": str(caption), "package_version": __version__, "format": EXPORT_FORMAT}
        table = contact_table(snapshot)
        folder = self.vtk_dir / name
        files = []  # (part, kind, path relative to vtk_dir, block name)

        def save(mesh, fname, part, kind, block):
            path = folder / fname
            _atomic(path, lambda tmp: mesh.save(tmp, binary=True))
            files.append({"part": part, "kind": kind, "file": f"{name}/{fname}", "name": block})

        save(balls_mesh(snapshot, ref, table, info), f"balls_{index:06d}.vtp", 0, "balls", "balls")
        save(contacts_mesh(snapshot, table, info), f"contacts_{index:06d}.vtp", 1, "contacts", "contacts")
        for b, (role, mesh) in wall_meshes(snapshot, info).items():
            save(mesh, f"wall_{_safe_name(role)}_{index:06d}.vtp", 2 + b, "walls", role)
        record = {"movie": name, "index": index, "stage": str(stage), "caption": str(caption), "time_s": t,
                  "step": int(snapshot.get("step", 0)), "n_balls": int(len(pos)),
                  "n_ball_contacts": int(np.sum(table["kind"] == 0)),
                  "n_wall_contacts": int(np.sum(table["kind"] == 1)), "files": files}
        if replace:
            old = {f["file"] for f in s.frames[-1]["files"]} - {f["file"] for f in files}
            s.frames[-1] = record
            for f in old:  # e.g. a wall that was removed in between
                try:
                    os.remove(self.vtk_dir / f)
                except FileNotFoundError:
                    pass
        else:
            s.frames.append(record)
        s.last_time, s.last_stage = t, str(stage)
        self._write_collections(s)
        self._write_index()
        return record

    def _write_collections(self, s: _Series) -> None:
        self._write_pvd(self.vtk_dir / f"{s.name}.pvd", s, None)
        for kind in ("balls", "contacts", "walls"):
            self._write_pvd(self.vtk_dir / f"{s.name}_{kind}.pvd", s, kind)

    def _write_pvd(self, path: Path, s: _Series, kind: str | None) -> None:
        root = ET.Element("VTKFile", type="Collection", version="1.0", byte_order="LittleEndian")
        coll = ET.SubElement(root, "Collection")
        for frame in s.frames:
            for f in frame["files"]:
                if kind is None or f["kind"] == kind:
                    part = f["part"] if kind != "walls" else f["part"] - 2
                    ET.SubElement(coll, "DataSet", timestep=repr(frame["time_s"]), group="", part=str(part),
                                  file=f["file"], name=f["name"])
        ET.indent(root)
        _atomic(path, lambda tmp: ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True))

    # ---------------------------------------------------------------- tables
    def write_steps(self, table: Mapping[str, Any], name: str = "steps.csv") -> Path | None:
        """Write the per-step record (columns of :data:`STEP_COLUMNS` that are present) as CSV."""
        if not self.enabled:
            return None
        cols = {k: table[k] for k in STEP_COLUMNS if k in table}
        cols.update({k: v for k, v in table.items() if k not in cols})
        path = write_table_csv(self.out_dir / name, cols)
        self.tables[name] = {"rows": int(len(next(iter(cols.values())))) if cols else 0,
                             "columns": {k: STEP_COLUMNS.get(k, "") for k in cols}}
        self._write_index()
        return path

    def write_balls(self, snapshot: Mapping[str, Any], reference_positions=None, stem: str = "balls_final") -> list:
        """Write the per-ball state as ``<stem>.csv`` and ``<stem>.npz`` (arrays named as the columns)."""
        if not self.enabled:
            return []
        pos = np.asarray(snapshot["ball_position"]).reshape(-1, 3)
        ref = reference_positions
        if ref is None and self.reference is not None and len(self.reference) == len(pos):
            ref = self.reference
        cols = ball_table(snapshot, ref)
        csv_path = write_table_csv(self.out_dir / f"{stem}.csv", cols)
        meta = {"format": EXPORT_FORMAT, "package_version": __version__, "time_s": float(snapshot.get("time", 0.0)),
                "step": int(snapshot.get("step", 0)), "columns": BALL_COLUMNS,
                "displacement_reference": "given" if ref is not None else "none (zero)"}

        def write_npz(tmp):
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **{k: np.asarray(v) for k, v in cols.items()},
                                    metadata_json=np.array(json.dumps(meta, default=_json_default)))

        npz_path = _atomic(self.out_dir / f"{stem}.npz", write_npz)
        for p in (csv_path, npz_path):
            self.tables[p.name] = {"rows": int(len(pos)), "time_s": meta["time_s"], "columns": BALL_COLUMNS}
        self._write_index()
        return [csv_path, npz_path]

    # ---------------------------------------------------------------- index
    def _write_index(self) -> None:
        data = {
            "format": EXPORT_FORMAT, "package": "taichi_cbr", "package_version": __version__,
            "interval_s": self.interval_s, "metadata": self.metadata,
            "collections": {name: [f"vtk/{name}{sfx}.pvd" for sfx in ("", "_balls", "_contacts", "_walls")]
                            for name, s in self._series.items() if s.frames},
            "tables": self.tables,
            "frames": self.frames,
        }
        _write_json(self.index_path, data)

    def finish(self, metadata: dict | None = None) -> list[Path]:
        """Update the metadata in ``export.json``; return the paths of the ``.pvd`` files."""
        if not self.enabled:
            return []
        if metadata:
            self.metadata.update(metadata)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._write_index()
        return [self.vtk_dir / f"{name}.pvd" for name, s in self._series.items() if s.frames]


def export_snapshot(snapshot: Mapping[str, Any], out_dir, *, movie: str = "checkpoint", metadata=None,
                    reference_positions=None) -> Exporter:
    """Export one snapshot (e.g. a checkpoint): a one-frame VTK series ``vtk/<movie>.pvd``, the
    per-ball tables ``balls_<movie>.csv`` / ``.npz`` and the index ``export_<movie>.json`` (so that
    exporting into a run's folder leaves the run's ``export.json`` alone)."""
    ex = Exporter(out_dir, metadata=metadata, index_name=f"export_{_safe_name(movie)}.json")
    ex.write_frame(snapshot, movie=movie, stage=movie, caption=f"t = {float(snapshot.get('time', 0.0)):.4f} s",
                   reference_positions=reference_positions)
    ex.write_balls(snapshot, reference_positions, stem=f"balls_{_safe_name(movie)}")
    ex.finish()
    return ex
