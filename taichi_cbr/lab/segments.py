"""Protocol segments after the CBR push: hold, unload, reload, push on at another speed.

Pure Python and numpy; no Taichi. The virtual test pushes the piston monotonically to
``PenetrationConfig.max_depth_mm`` (the curve the CBR is read from, segment 0) and holds it
there for ``hold_time_s``; ``PenetrationConfig.segments`` then appends, in order:

* ``push``: push on to ``depth_mm`` at ``speed_mm_s`` (default: the run's penetration speed),
  e.g. a second penetration speed;
* ``hold``: keep the piston still for ``time_s`` (force relaxation, the surcharge ring resting);
* ``unload``: raise the piston at ``speed_mm_s`` until its force is at most ``force_kN``
  (default 0: contact lost), the surcharge ring staying on;
* ``reload``: after an unload, push again to ``depth_mm`` (default: the depth the unload started
  from) at ``speed_mm_s``.

Depths are measured, as the curve's, from the piston's first contact with the specimen [mm].
A lab recording carries the same segments in a ``segment`` column (lab/recording.py); the
measures of each segment (:func:`segment_measures`) are those the run reports and
``taichi-cbr cbr`` prints: the force kept after a hold [%], the elastic rebound of an unload
[mm], the reload stiffness [kN/mm] and the reload's force against the force before the unload.

CLI spelling (``taichi-cbr run --segment``, :func:`parse_segment`): the kind, then its values
separated by ``:``, each with its unit: ``hold:0.05s``, ``unload``, ``unload:0.1kN``,
``reload``, ``reload:8mm``, ``push:10mm:20mm/s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SEGMENT_KINDS = ("push", "hold", "unload", "reload")
#: the kind of segment 0 of a run or a recording: the monotonic push the CBR is read from
FIRST_KIND = "push"
MAX_DEPTH_MM = 25.0  # as lab.recording.MAX_DEPTH_MM: a CBR test penetrates 12.7 mm at most
MAX_HOLD_S = 1.0  # simulated seconds: a hold of the virtual test is milliseconds (the run's 1000 x lab speed)
MAX_SPEED_MM_S = 1000.0  # beyond the engine's step limit on any preset (checked again at run time)
MAX_FORCE_KN = 1000.0
# the fields each kind takes (the others must be None)
FIELDS = {"push": ("depth_mm", "speed_mm_s"), "hold": ("time_s",), "unload": ("speed_mm_s", "force_kN"),
          "reload": ("depth_mm", "speed_mm_s")}
# CLI units -> (field, factor to the field's unit); longest suffix first
_UNITS = (("mm/s", "speed_mm_s", 1.0), ("kN", "force_kN", 1.0), ("mm", "depth_mm", 1.0),
          ("ms", "time_s", 1e-3), ("N", "force_kN", 1e-3), ("s", "time_s", 1.0))
_RANGES = {"depth_mm": (0.0, MAX_DEPTH_MM, True, "mm"), "time_s": (0.0, MAX_HOLD_S, True, "s"),
           "speed_mm_s": (0.0, MAX_SPEED_MM_S, True, "mm/s"), "force_kN": (0.0, MAX_FORCE_KN, False, "kN")}
#: the force kept after a hold is the mean over the last HOLD_TAIL_FRACTION of it against the force at its start
HOLD_TAIL_FRACTION = 0.1
#: the reload stiffness is the slope of force on depth over this part of the reload's force rise
RELOAD_FIT_FRACTIONS = (0.2, 0.8)


@dataclass(frozen=True)
class Segment:
    """One segment after the CBR push (module docstring).

    kind: "push", "hold", "unload" or "reload".
    depth_mm: push / reload: the depth to reach [mm], in (0, 25]; reload None = the depth the last
        unload started from.
    time_s: hold: how long the piston stands still [s], in (0, 1].
    speed_mm_s: push / unload / reload: piston speed [mm/s], in (0, 1000]; None = the run's
        penetration speed (the engine's step limit is checked when the run starts).
    force_kN: unload: it ends when the piston force is at most this [kN], in [0, 1000]; None = 0,
        contact lost.
    """

    kind: str
    depth_mm: float | None = None
    time_s: float | None = None
    speed_mm_s: float | None = None
    force_kN: float | None = None

    def __post_init__(self):
        if self.kind not in SEGMENT_KINDS:
            raise ValueError(f"segment kind must be one of {', '.join(SEGMENT_KINDS)}, got {self.kind!r}")
        for name, (lo, hi, low_open, unit) in _RANGES.items():
            value = getattr(self, name)
            if value is None:
                continue
            if name not in FIELDS[self.kind]:
                hint = " (it holds the piston at the depth it is at)" if self.kind == "hold" and name == "depth_mm" else ""
                raise ValueError(f"a {self.kind} segment takes {_field_list(self.kind)}, not {name}{hint}")
            ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                  and (lo < value if low_open else lo <= value) and value <= hi)
            if not ok:
                bracket = "(" if low_open else "["
                raise ValueError(f"{self.kind} segment: {name} must be in {bracket}{lo:g}, {hi:g}] {unit}, got {value!r}")
        if self.kind == "push" and self.depth_mm is None:
            raise ValueError("a push segment needs depth_mm (the depth to push on to), e.g. push:10mm")
        if self.kind == "hold" and self.time_s is None:
            raise ValueError("a hold segment needs time_s (how long the piston stands still), e.g. hold:0.05s")

    @property
    def label(self) -> str:
        """The CLI spelling of this segment (``hold:0.05s``)."""
        parts = [self.kind]
        if self.depth_mm is not None:
            parts.append(f"{self.depth_mm:g}mm")
        if self.time_s is not None:
            parts.append(f"{self.time_s:g}s")
        if self.speed_mm_s is not None:
            parts.append(f"{self.speed_mm_s:g}mm/s")
        if self.force_kN is not None:
            parts.append(f"{self.force_kN:g}kN")
        return ":".join(parts)


def _field_list(kind: str) -> str:
    return " and ".join(FIELDS[kind])


def check_sequence(segments, first_depth_mm: float) -> tuple:
    """The segments as a tuple, checked in order against the depth the CBR push ends at [mm]:
    a push goes deeper than the piston was, a reload follows an unload and reaches at least the
    depth that unload started from, an unload needs a loaded piston (not right after another
    unload). ValueError names the segment (counted from 1) and the rule."""
    segments = tuple(segments)
    depth, unloaded_from = float(first_depth_mm), None
    for k, seg in enumerate(segments, start=1):
        if not isinstance(seg, Segment):
            raise ValueError(f"segments[{k - 1}] must be a Segment, got {type(seg).__name__}")
        where = f"segment {k} ({seg.label})"
        if seg.kind == "push":
            if unloaded_from is not None:
                raise ValueError(f"{where}: the piston is unloaded; reload it first (reload, or reload:DEPTHmm)")
            if seg.depth_mm <= depth:
                raise ValueError(f"{where}: depth_mm must be deeper than the {depth:g} mm the piston is at")
            depth = seg.depth_mm
        elif seg.kind == "unload":
            if unloaded_from is not None:
                raise ValueError(f"{where}: the piston is unloaded already")
            unloaded_from = depth
        elif seg.kind == "reload":
            if unloaded_from is None:
                raise ValueError(f"{where}: a reload follows an unload")
            target = unloaded_from if seg.depth_mm is None else seg.depth_mm
            if target < unloaded_from:
                raise ValueError(f"{where}: depth_mm must be at least the {unloaded_from:g} mm the unload started from")
            depth, unloaded_from = target, None
    return segments


def parse_segment(text: str) -> Segment:
    """A :class:`Segment` from its CLI spelling: ``KIND[:VALUE UNIT]...`` (module docstring).
    Units: mm (depth), s or ms (hold time), mm/s (speed), kN or N (unload force)."""
    parts = [p.strip() for p in str(text).split(":")]
    kind = parts[0].lower()
    if kind not in SEGMENT_KINDS:
        raise ValueError(f"{text!r}: the kind must be one of {', '.join(SEGMENT_KINDS)}")
    values = {}
    for part in parts[1:]:
        for suffix, name, factor in _UNITS:
            if part.endswith(suffix) and part[: -len(suffix)].strip():
                number = part[: -len(suffix)].strip()
                break
        else:
            raise ValueError(f"{text!r}: {part!r} needs a unit: mm (depth), s or ms (time), mm/s (speed), kN or N "
                             "(force)")
        try:
            value = float(number)
        except ValueError:
            raise ValueError(f"{text!r}: {number!r} is not a number") from None
        if name in values:
            raise ValueError(f"{text!r}: {name} is given twice")
        values[name] = value * factor
    try:
        return Segment(kind, **values)
    except ValueError as exc:
        raise ValueError(f"{text!r}: {exc}") from None


def segment_time_s(seg: Segment, speed_mm_s: float, depth_mm: float) -> float:
    """Nominal simulated time of a segment [s] from the piston depth before it [mm] (for the
    run's estimate): a hold its time, a move its travel at its speed (an unload: back to 0 at most)."""
    v = seg.speed_mm_s or speed_mm_s
    if seg.kind == "hold":
        return float(seg.time_s)
    if seg.kind == "unload":
        return depth_mm / v
    return abs((seg.depth_mm if seg.depth_mm is not None else depth_mm) - depth_mm) / v + (
        depth_mm / v if seg.kind == "reload" else 0.0)


# --------------------------------------------------------------------------- measures

def infer_kinds(labels, depth_mm, named: dict | None = None) -> list[str]:
    """The kind of each segment of a recording, in order of appearance (``labels`` one per row,
    ``depth_mm`` beside them): the first is the push; a later one's kind is its label or
    ``named[label]`` when that names a kind, else from its depths: unchanged (within 1 um) a
    hold, falling an unload, rising a reload after an unload and a push otherwise."""
    labels = list(labels)
    named = named or {}
    depth = np.asarray(depth_mm, dtype=float)
    kinds, unloaded = [], False
    for k, label in enumerate(dict.fromkeys(labels)):
        d = depth[np.asarray([lab == label for lab in labels])]
        name = str(named.get(label, label)).strip().lower()
        if k == 0:
            kind = FIRST_KIND
        elif name in SEGMENT_KINDS:
            kind = name
        elif len(d) < 2 or abs(d[-1] - d[0]) <= 1e-3:
            kind = "hold"
        elif d[-1] < d[0]:
            kind = "unload"
        else:
            kind = "reload" if unloaded else "push"
        unloaded = kind == "unload" or (unloaded and kind == "hold")
        kinds.append(kind)
    return kinds


def segment_measures(kind: str, depth_mm, force_kN, time_s=None, unload: tuple | None = None) -> dict:
    """What one segment shows, from its own rows (depth mm, force kN, time s or None; the first
    row is its first reading) and, for a reload, ``unload``: (depth mm, force kN) of the first
    reading of the unload before it. Pure arithmetic:

    * every kind: ``from_depth_mm``, ``to_depth_mm``, ``from_force_kN``, ``to_force_kN``, ``rows``
      (and ``duration_s`` with times);
    * hold: ``force_kept_percent`` = mean force over the last HOLD_TAIL_FRACTION of its rows /
      its first force x 100 (relaxation: below 100);
    * unload: ``rebound_mm`` = its first depth - its last (the elastic rebound: the piston
      followed the surface up until its force fell to the target);
    * reload: ``stiffness_kN_per_mm`` = slope of force on depth over RELOAD_FIT_FRACTIONS of its
      force rise (least squares); ``force_ratio`` = its force at the unload's first depth / the
      unload's first force (1 = back on the curve; NaN when it did not get back there);
    * push: ``mean_force_kN`` over its rows.
    """
    d = np.asarray(depth_mm, dtype=float)
    f = np.asarray(force_kN, dtype=float)
    out = {"kind": kind, "rows": int(len(d))}
    if not len(d):
        return out
    out.update(from_depth_mm=float(d[0]), to_depth_mm=float(d[-1]), from_force_kN=float(f[0]),
               to_force_kN=float(f[-1]))
    if time_s is not None:
        t = np.asarray(time_s, dtype=float)
        out["duration_s"] = float(t[-1] - t[0])
    if kind == "hold":
        tail = f[-max(int(round(len(f) * HOLD_TAIL_FRACTION)), 1):]
        out["held_force_kN"] = float(np.mean(tail))
        out["force_kept_percent"] = float(np.mean(tail) / f[0] * 100.0) if f[0] > 0 else math.nan
    elif kind == "unload":
        out["rebound_mm"] = float(d[0] - d[-1])
    elif kind == "reload":
        lo, hi = (float(f.max()) * x for x in RELOAD_FIT_FRACTIONS)
        sel = (f >= lo) & (f <= hi)
        slope = math.nan
        if np.count_nonzero(sel) >= 3 and np.ptp(d[sel]) > 0:
            slope = float(np.polyfit(d[sel], f[sel], 1)[0])
        out["stiffness_kN_per_mm"] = slope
        out["force_ratio"] = math.nan
        if unload is not None and unload[1] > 0 and d.max() >= unload[0] - 1e-9:
            near = np.abs(d - unload[0]) <= 0.05
            at = float(np.mean(f[near])) if np.any(near) else float(f[int(np.argmax(d >= unload[0] - 1e-9))])
            out["force_at_unload_depth_kN"] = at
            out["force_ratio"] = at / unload[1]
    elif kind == "push":
        out["mean_force_kN"] = float(np.mean(f))
    return out


def measures_of(kinds, rows) -> list[dict]:
    """:func:`segment_measures` of every segment after the first (segment 0, the CBR push):
    ``rows`` one (depth, force, time or None) per segment in order, ``kinds`` theirs; a reload
    is measured against the unload before it."""
    out, unload = [], None
    for k in range(1, len(rows)):
        d, f, t = rows[k]
        m = segment_measures(kinds[k], d, f, t, unload if kinds[k] == "reload" else None)
        m["segment"] = k
        out.append(m)
        if kinds[k] == "unload" and len(d):
            unload = (float(d[0]), float(f[0]))
        elif kinds[k] in ("reload", "push"):
            unload = None
    return out


def measure_lines(measures) -> list[str]:
    """One line per segment measure (for the run's summary and ``taichi-cbr cbr``)."""
    lines = []
    for m in measures:
        label = m.get("label")
        name = label if label and label != str(m["segment"]) else m["kind"]
        if not m["rows"]:
            lines.append(f"segment {m['segment']} {name}: no readings")
            continue
        head = (f"segment {m['segment']} {name}: {m['from_depth_mm']:.3f} -> {m['to_depth_mm']:.3f} mm, "
                f"{m['from_force_kN']:.3f} -> {m['to_force_kN']:.3f} kN")
        if m["kind"] == "hold":
            head += f"; force kept {_pct(m.get('force_kept_percent'))} after {m.get('duration_s', math.nan) * 1e3:.3g} ms"
        elif m["kind"] == "unload":
            head += f"; elastic rebound {m['rebound_mm']:.3f} mm"
        elif m["kind"] == "reload":
            head += (f"; reload stiffness {_num(m.get('stiffness_kN_per_mm'), '.3g')} kN/mm, force back at the "
                     f"unload depth {_pct(None if m.get('force_ratio') is None else m['force_ratio'] * 100)} of before")
        elif m["kind"] == "push":
            head += f"; mean force {m['mean_force_kN']:.3f} kN"
        lines.append(head)
    return lines


def _pct(value) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.0f} %"


def _num(value, spec) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:{spec}}"
