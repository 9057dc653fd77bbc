"""The lab curve a study compares with, and the error of a virtual curve against it.

Every study reads its recordings here: calibration (:mod:`taichi_cbr.studies.calibration`),
diagnosis (:mod:`taichi_cbr.studies.diagnosis`), sweeps ranked by a recording
(:mod:`taichi_cbr.studies.sweep`) and the report page (:mod:`taichi_cbr.studies.report`).

* :class:`LabCurve` / :func:`load_lab_curve`: one recording, or the mean of replicate recordings
  on the first one's depths (their spread kept), and the recorded depths that count
  (``depth_range_mm``, default 1-8 mm).
* :func:`sample_curve`: the force of a simulated curve at a depth, smoothed over a window (the
  value at the depth of a least-squares line through the window, ``WINDOW_MM`` = 0.5 mm).
* :class:`CurveError` / :func:`curve_error`: the signed relative error at every counted depth,
  its max, mean and bias (the measure of "within 5 %", see :mod:`taichi_cbr.studies.calibration`).
* :func:`lab_like_recording`: readings every 0.5 mm from a simulated curve (for planted tests).

Bad recordings or curves that cannot be compared raise :class:`LabCurveError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from taichi_cbr.studies.errors import StudyError

__all__ = ["DEPTH_RANGE_MM", "WINDOW_MM", "LabCurveError", "LabCurve", "load_lab_curve", "sample_curve", "CurveError",
           "error_from_samples", "curve_error", "lab_like_recording"]

#: the recorded depths that count by default [mm]
DEPTH_RANGE_MM = (1.0, 8.0)
#: the window a simulated force is smoothed over at a recorded depth [mm] (the readings' spacing)
WINDOW_MM = 0.5


class LabCurveError(StudyError):
    """A recording that cannot be compared (no common depth range, too few counted depths, a zero
    force where a relative error is taken), or a virtual curve that ends before the counted depths."""

@dataclass(frozen=True, eq=False)
class LabCurve:
    """The lab curve to fit: the recording (or the mean of replicates) at its recorded depths.

    depth_mm, force_kN: all recorded depths (mm) and the (mean) force (kN); std_kN: the sample
    standard deviation over replicate recordings (zeros for one); counted: mask of the depths
    that count (``depth_range_mm``); paths: the files.
    """

    depth_mm: np.ndarray
    force_kN: np.ndarray
    std_kN: np.ndarray
    counted: np.ndarray
    paths: tuple
    depth_range_mm: tuple = DEPTH_RANGE_MM

    @property
    def counted_depths_mm(self) -> np.ndarray:
        return self.depth_mm[self.counted]

    @property
    def counted_force_kN(self) -> np.ndarray:
        return self.force_kN[self.counted]

    @property
    def spread_percent(self) -> float | None:
        """Mean relative spread (std / mean) of replicate recordings at the counted depths (%)."""
        if len(self.paths) < 2:
            return None
        return float(np.mean(self.std_kN[self.counted] / self.force_kN[self.counted]) * 100.0)

    def describe_depths(self) -> str:
        d = self.counted_depths_mm
        return f"the {len(d)} recorded depths from {d[0]:g} to {d[-1]:g} mm"


def load_lab_curve(paths, depth_range_mm: tuple = DEPTH_RANGE_MM, min_points: int = 3,
                   require_positive: bool = True) -> LabCurve:
    """Read one or several replicate recordings (CSV, depth mm / force kN) as a :class:`LabCurve`.

    Raises :class:`~taichi_cbr.lab.recording.RecordingError` for an unreadable file and
    :class:`LabCurveError` when the recordings cannot be compared: no common depth range,
    fewer than ``min_points`` recorded depths in ``depth_range_mm``, a zero force at a counted depth
    (unless ``require_positive`` is False: measures in force, not relative force, allow zeros; a
    recording with no positive force at a counted depth is still an error).
    """
    from taichi_cbr.lab.recording import average_recordings, read_recording

    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [str(p) for p in paths]
    if not paths:
        raise LabCurveError("give at least one recording")
    lo, hi = (float(x) for x in depth_range_mm)
    if not (0 <= lo < hi):
        raise LabCurveError(f"depth range must be 0 <= from < to (mm), got {lo:g}-{hi:g}")
    recs = [read_recording(p) for p in paths]
    if len(recs) > 1:
        try:
            depth, force, std = average_recordings(recs)
        except ValueError as exc:
            raise LabCurveError(f"replicate recordings {', '.join(paths)}: {exc}") from None
    else:
        depth, force, std = np.array(recs[0].depth_mm), np.array(recs[0].force_kN), np.zeros(len(recs[0].depth_mm))
    counted = (depth >= lo - 1e-9) & (depth <= hi + 1e-9)
    name = paths[0] if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1} replicates)"
    if counted.sum() < min_points:
        raise LabCurveError(
            f"{name}: {int(counted.sum())} recorded depth(s) between {lo:g} and {hi:g} mm (recorded from "
            f"{depth[0]:g} to {depth[-1]:g} mm); the error is measured at every recorded depth in "
            f"[{lo:g}, {hi:g}] mm and needs at least {min_points}")
    zero = np.nonzero(counted & (force <= 0))[0]
    if not require_positive and zero.size < counted.sum():
        zero = zero[:0]
    if zero.size and not require_positive:
        raise LabCurveError(f"{name}: the force is <= 0 kN at every counted depth from {lo:g} to {hi:g} mm")
    if zero.size:
        raise LabCurveError(
            f"{name}: the force is {force[zero[0]]:g} kN at {depth[zero[0]]:g} mm, so the relative error is "
            f"undefined there; start the counted depths above it (depth range from {depth[zero[-1]] + 0.5:g} mm)")
    for arr in (depth, force, std):
        arr.setflags(write=False)
    return LabCurve(depth, force, std, counted, tuple(paths), (lo, hi))


def sample_curve(depth_mm, force_kN, at_mm, window_mm: float = WINDOW_MM) -> np.ndarray:
    """The force of a (simulated) curve at each depth, smoothed over ``at +- window/2`` [kN].

    The value at d is that at d of the straight line fitted by least squares to the curve's points
    in the window (clipped to the curve's depth range): it averages the jumps of a DEM force record
    and, unlike a plain mean, stays unbiased on a rising curve where the window is one-sided (at
    8 mm). With fewer than 3 points in the window (or ``window_mm=0``) the curve is interpolated.
    """
    d = np.asarray(depth_mm, dtype=float)
    f = np.asarray(force_kN, dtype=float)
    out = []
    top = float(d.max())
    for g in np.atleast_1d(np.asarray(at_mm, dtype=float)):
        a, b = max(g - window_mm / 2, 0.0), min(g + window_mm / 2, top)
        sel = (d >= a) & (d <= b)
        if window_mm > 0 and np.count_nonzero(sel) >= 3 and np.ptp(d[sel]) > 0:
            slope, icept = np.polyfit(d[sel], f[sel], 1)
            out.append(float(slope * g + icept))
        else:
            out.append(float(np.interp(g, d, f)))
    return np.asarray(out)


@dataclass
class CurveError:
    """Relative error of a virtual curve at the counted recorded depths (see the module docstring)."""

    depths_mm: np.ndarray
    lab_kN: np.ndarray
    sim_kN: np.ndarray
    relative: np.ndarray  # signed, fraction
    max_percent: float
    mean_percent: float
    bias_percent: float
    worst_depth_mm: float

    def objective(self, kind: str) -> float:
        return self.max_percent if kind == "max" else self.mean_percent

    def to_dict(self) -> dict:
        return {"max_error_percent": self.max_percent, "mean_error_percent": self.mean_percent,
                "bias_percent": self.bias_percent, "worst_depth_mm": self.worst_depth_mm,
                "depths_mm": self.depths_mm.tolist(), "lab_force_kN": self.lab_kN.tolist(),
                "virtual_force_kN": self.sim_kN.tolist(),
                "relative_error_percent": (self.relative * 100.0).tolist()}


def error_from_samples(depths, lab, sim) -> CurveError:
    rel = (sim - lab) / lab
    a = np.abs(rel)
    k = int(np.argmax(a))
    return CurveError(depths, lab, sim, rel, float(a.max() * 100.0), float(a.mean() * 100.0),
                      float((sim.sum() / lab.sum() - 1.0) * 100.0), float(depths[k]))


def curve_error(lab: LabCurve, depth_mm, force_kN, window_mm: float = WINDOW_MM) -> CurveError:
    """Error of a virtual curve (e.g. binned every 0.02 mm) against ``lab`` at its counted depths."""
    d = np.asarray(depth_mm, dtype=float)
    need = float(lab.counted_depths_mm[-1])
    if d.size == 0 or d.max() < need - 0.05:
        raise LabCurveError(f"the virtual curve ends at {0 if d.size == 0 else d.max():.2f} mm, before the last "
                               f"counted recorded depth {need:g} mm")
    sim = sample_curve(d, force_kN, lab.counted_depths_mm, window_mm)
    return error_from_samples(lab.counted_depths_mm, lab.counted_force_kN, sim)


def lab_like_recording(depth_mm, force_kN, step_mm: float = 0.5, max_depth_mm: float = 8.0,
                       window_mm: float | None = None):
    """A lab-like recording from a simulated curve: readings every ``step_mm`` from 0 to 8 mm.

    Each reading (depth > 0) is :func:`sample_curve` over a window of one step; the reading at
    0 mm is 0 kN. Returns ``(depth_mm, force_kN)`` for :func:`~taichi_cbr.lab.recording.write_curve_csv`.
    """
    n = int(round(max_depth_mm / step_mm))
    depth = np.round(np.arange(n + 1) * step_mm, 9)
    force = np.zeros(n + 1)
    force[1:] = np.maximum(sample_curve(depth_mm, force_kN, depth[1:], step_mm if window_mm is None else window_mm),
                           0.0)
    return depth, force
