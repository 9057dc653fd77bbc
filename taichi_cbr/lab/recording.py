"""Force–depth recordings of CBR penetration tests (lab or virtual), as CSV files.

A recording is a CSV file with a header row and one row per reading, typically every
0.5 mm of penetration in the lab (GB/T 50123-2019, ASTM D1883).  A :class:`Recording`
holds penetration depth in **mm** and force on the piston in **kN**, whatever the file's units.

Accepted column names (case-insensitive, surrounding spaces ignored): a depth column
``depth``, ``penetration`` or ``penetration_depth`` and a force column ``force``, ``load``
or ``penetration_force``, each bare or with a unit (``depth_mm``, ``Depth (in)``,
``force_N``, ``Force (kN)``, ``load [lbf]``; see :func:`taichi_cbr.core.units.parse_column`).
Depth units: mm, in; force units: N, kN, kgf, lbf.  Units given to :func:`read_recording`
(``--force-unit``, ``--depth-unit``) win over the header's.  A column without a unit is
read as mm / kN unless that is implausible: depths that end below 0.5 are read as inches,
forces that would give a CBR above 1000 % as newtons; :attr:`Recording.notes` says what
was assumed and :attr:`Recording.units` where each unit came from.

Readings a lab gets wrong are refused with the line and what to do (see :func:`read_recording`):

* a cell that is no plain number: ``1_000`` (Python would read 1000), digits other than 0-9;
* depths below zero (the depth gauge was not zeroed at the start of the test);
* depths beyond :data:`MAX_DEPTH_MM` (25 mm): a CBR test penetrates 12.7 mm (0.5 in) at most, so
  such depths are in another unit (µm, 0.01 mm dial divisions, mm under an inch header);
* an isolated force spike (:func:`_find_spike`): a reading more than :data:`SPIKE_RATIO` (20) times
  the median of the readings within two rows of it and more than 20 times every reading that is
  no such spike, e.g. one reading in N among readings in kN (14439 among 5 to 30); ordinary growth
  and load drops are never 20 times their neighbours.  The last reading is not checked, as a
  curve may rise steeply at its end.

A recording whose largest force is below :data:`EMPTY_FORCE_FRACTION` (1e-3) of the force the
CBR 100 % standard takes at 2.5 mm (13.74 kN on the 50 mm piston) is read, with a note that the
forces look like another unit or an empty test (a virtual test that carried no force is such a
recording, and is still read).

Segments: a recording may go on after its monotonic push (a hold, an unload and reload, a push
at another speed; :mod:`taichi_cbr.lab.segments`). An optional ``segment`` column labels every
row (a number or a kind: push, hold, unload, reload); rows of one segment come together. The
first segment is the push: :attr:`Recording.depth_mm` and :attr:`Recording.force_kN` hold it,
the rules above apply to it, and the CBR is read from it; the rows after it are
:attr:`Recording.segments` (depths in range, forces >= 0, depth may stay or fall). Their kinds
come from the label, else from a ``# segments: 0=push 1=hold:0.05s ...`` comment (as the virtual
test writes it), else from the depths (:func:`taichi_cbr.lab.segments.infer_kinds`). An optional
``time_s`` (or ``time``) column gives the segments' durations.

Other columns are ignored.  Blank lines and lines starting with ``#`` are skipped;
``# key: value`` lines are kept as :attr:`Recording.comments`.  The delimiter is a comma
(a semicolon or a tab is accepted when the header has no comma); decimal commas
(``0,5`` between semicolons, or quoted) are read as decimal points, with a note.

Example::

    # specimen: gradation one
    depth_mm,force_kN
    0.0,0.0
    0.5,1.9
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from taichi_cbr.core import units as _units
from taichi_cbr.io.files import publish
from taichi_cbr.lab.cbr import STANDARDS, format_number, validate_curve

__all__ = [
    "DEPTH_COLUMNS",
    "FORCE_COLUMNS",
    "MAX_DEPTH_MM",
    "SPIKE_RATIO",
    "EMPTY_FORCE_FRACTION",
    "Recording",
    "RecordedSegment",
    "RecordingError",
    "read_recording",
    "write_curve_csv",
    "average_recordings",
]

#: largest depth [mm] a recording may reach: a CBR test penetrates 12.7 mm (0.5 in) at most
MAX_DEPTH_MM = 25.0
#: a force reading this many times the readings around it, and every other reading, is a spike
SPIKE_RATIO = 20.0
#: a recording whose largest force is below this fraction of the CBR 100 % force at 2.5 mm gets a note
EMPTY_FORCE_FRACTION = 1e-3

DEPTH_COLUMNS = ("depth_mm", "depth", "penetration_mm", "penetration_depth_mm")
FORCE_COLUMNS = ("force_kn", "force", "load_kn", "penetration_force_kn")
_FORCE_COLUMNS_SHOWN = ("force_kN", "force", "load_kN", "penetration_force_kN")


class RecordingError(ValueError):
    """A recording that cannot be read; ``str()`` is ``"<path>: <problem>"``."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass(frozen=True, eq=False)
class RecordedSegment:
    """A segment of a recording after its first push: its ``label`` (the ``segment`` cell),
    ``kind`` (push, hold, unload, reload), depth mm, force kN and time s (None without a time
    column), read-only float64 arrays."""

    label: str
    kind: str
    depth_mm: np.ndarray
    force_kN: np.ndarray
    time_s: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Recording:
    """One force–depth recording.

    Attributes
    ----------
    depth_mm:
        Penetration depth, mm, strictly increasing, between 0 and :data:`MAX_DEPTH_MM`
        (read-only float64 array).
    force_kN:
        Force on the piston, kN, >= 0 (read-only float64 array).
    path:
        The file it was read from.
    source_columns:
        ``(depth column, force column)`` as spelled in the file's header.
    comments:
        ``key -> value`` from ``# key: value`` comment lines (strings).
    units:
        ``{"depth": unit, "force": unit, "depth_source": ..., "force_source": ...}``: the
        units of the file's columns and where they came from (``"given"``: an argument of
        :func:`read_recording`, ``"header"``, ``"assumed"``: the header names none and the
        default was plausible, ``"detected"``: the default was implausible).
    notes:
        What was assumed or converted while reading (units, decimal commas).
    segments:
        The segments after the first push (a ``segment`` column), :class:`RecordedSegment` each.
    first_label, first_time_s:
        The first segment's label (None without a ``segment`` column) and its times (None
        without a time column).
    """

    depth_mm: np.ndarray
    force_kN: np.ndarray
    path: str
    source_columns: tuple
    comments: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    notes: tuple = ()
    segments: tuple = ()
    first_label: str | None = None
    first_time_s: np.ndarray | None = None

    def segment_rows(self) -> list:
        """(depth, force, time or None) of the first push and of every segment after it, in order."""
        return [(self.depth_mm, self.force_kN, self.first_time_s)] + [
            (seg.depth_mm, seg.force_kN, seg.time_s) for seg in self.segments]


def read_recording(path, *, force_unit: str | None = None, depth_unit: str | None = None,
                   detect_units: bool = True) -> Recording:
    """Read a force–depth recording from a CSV file; returns depth in mm and force in kN.

    ``force_unit`` (N, kN, kgf, lbf) and ``depth_unit`` (mm, in) state the file's units and
    win over its header; None = the header's, else mm / kN, with ``detect_units`` the
    plausibility rules of the module docstring.

    Raises
    ------
    RecordingError
        with the file path and the problem: missing or unreadable file, not a CSV file
        or no header row, missing columns, an unknown unit, a non-numeric, non-plain
        (``1_000``) or non-finite cell (line and column named), a row with more cells than
        the header, no data rows, depth not strictly increasing, a depth below zero or
        beyond :data:`MAX_DEPTH_MM`, a negative force, an isolated force spike (a reading
        in N among kN), forces implausible in kN and in N.
        Line numbers are those of the file, counted from 1.
    """
    path = str(path)
    try:
        given_force = None if force_unit is None else _units.normalise_force_unit(force_unit)
        given_depth = None if depth_unit is None else _units.normalise_depth_unit(depth_unit)
    except _units.UnitError as exc:
        raise RecordingError(path, str(exc)) from None
    try:
        with open(path, "r", encoding="utf-8-sig", newline="") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise RecordingError(path, "file not found") from None
    except IsADirectoryError:
        raise RecordingError(path, "is a folder, not a recording file") from None
    except UnicodeDecodeError:
        raise RecordingError(path, "not a text CSV file (cannot decode as UTF-8)") from None
    except OSError as exc:
        raise RecordingError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if "\x00" in text:
        raise RecordingError(path, "not a text CSV file (contains NUL bytes)")

    comments: dict[str, str] = {}
    rows: list[tuple[int, str]] = []  # (line number, line text) of non-comment lines
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            content = stripped[1:].strip()
            if ":" in content:
                key, value = content.split(":", 1)
                comments[key.strip()] = value.strip()
            continue
        rows.append((lineno, line))
    if not rows:
        raise RecordingError(path, "empty: no header row and no data rows")

    header_lineno, header_line = rows[0]
    delimiter = ","
    if "," not in header_line:
        delimiter = ";" if ";" in header_line else "\t" if "\t" in header_line else ","
    header = [c.strip() for c in next(csv.reader([header_line], delimiter=delimiter))]
    if all(_is_number(c) for c in header):
        raise RecordingError(
            path,
            f"no header row: line {header_lineno} holds numbers; the first non-comment "
            "line must name the columns, e.g. 'depth_mm,force_kN'",
        )
    if len(header) < 2:
        raise RecordingError(
            path,
            f"not a CSV file: the header on line {header_lineno} has a single column "
            f"({header_line.strip()[:60]!r}); expected comma-separated columns such as "
            "'depth_mm,force_kN'",
        )
    parsed = [_units.parse_column(c) for c in header]
    i_depth = next((i for i, p in enumerate(parsed) if p[0] == "depth"), None)
    i_force = next((i for i, p in enumerate(parsed) if p[0] == "force"), None)
    missing = []
    if i_depth is None:
        missing.append(f"a depth column (one of {', '.join(DEPTH_COLUMNS)}, or depth with a unit: mm, in)")
    if i_force is None:
        missing.append(f"a force column (one of {', '.join(_FORCE_COLUMNS_SHOWN)}, or force with a unit: "
                       f"{', '.join(_units.FORCE_UNITS)})")
    if missing:
        unknown = [f"{c!r} names the unit {p[2]!r}, which is not one of mm, in, N, kN, kgf, lbf"
                   for c, p in zip(header, parsed) if p[2]]
        raise RecordingError(
            path,
            f"missing {' and '.join(missing)}; found columns: {', '.join(header)} "
            "(names are matched case-insensitively)" + ("; " + "; ".join(unknown) if unknown else ""),
        )
    depth_name, force_name = header[i_depth], header[i_force]
    names = [c.strip().lower() for c in header]
    i_segment = names.index("segment") if "segment" in names else None
    i_time = next((names.index(n) for n in ("time_s", "time") if n in names), None)
    header_depth_unit, header_force_unit = parsed[i_depth][1], parsed[i_force][1]
    notes: list[str] = []
    comma_lines: list[int] = []

    depths: list[float] = []
    forces: list[float] = []
    lines: list[int] = []
    labels: list[str] = []
    times: list[float] = []
    for lineno, line in rows[1:]:
        cells = next(csv.reader([line], delimiter=delimiter))
        if len(cells) > len(header) and any(c.strip() for c in cells[len(header):]):
            hint = (" (decimal commas in a comma-separated file? separate the columns with ';' or write "
                    "decimal points)" if delimiter == "," else "")
            raise RecordingError(
                path, f"line {lineno} has {len(cells)} cells but the header on line {header_lineno} names "
                      f"{len(header)} columns{hint}"
            )
        values = []
        for i, name in ((i_depth, depth_name), (i_force, force_name)):
            if i >= len(cells):
                raise RecordingError(
                    path, f"line {lineno} has {len(cells)} cells; column {name!r} is missing"
                )
            cell = cells[i].strip()
            try:
                value, comma = _units.parse_decimal(cell)
                if comma:
                    comma_lines.append(lineno)
            except ValueError:
                shown = repr(cell) if cell else "an empty cell"
                raise RecordingError(
                    path, f"line {lineno}, column {name!r}: {shown} is not a number"
                ) from None
            if "_" in cell:
                raise RecordingError(
                    path, f"line {lineno}, column {name!r}: {cell!r} is not a plain number (an underscore is no digit "
                          f"separator in a CSV file); write {cell.replace('_', '')}"
                )
            if not cell.isascii():
                raise RecordingError(
                    path, f"line {lineno}, column {name!r}: {cell!r} is not a plain number; write it with the "
                          "digits 0-9"
                )
            if not math.isfinite(value):
                raise RecordingError(
                    path, f"line {lineno}, column {name!r}: {cell!r} is not a finite number"
                )
            values.append(value)
        depths.append(values[0])
        forces.append(values[1])
        lines.append(lineno)
        if i_segment is not None:
            label = cells[i_segment].strip() if i_segment < len(cells) else ""
            if not label:
                raise RecordingError(path, f"line {lineno}, column {header[i_segment]!r}: no segment label (a number "
                                           "or push, hold, unload, reload)")
            if labels and label != labels[-1] and label in labels:
                raise RecordingError(path, f"line {lineno}: segment {label!r} again after segment {labels[-1]!r}: "
                                           "the rows of a segment come together")
            labels.append(label)
        if i_time is not None:
            cell = cells[i_time].strip() if i_time < len(cells) else ""
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise RecordingError(path, f"line {lineno}, column {header[i_time]!r}: {cell!r} is not a time in s")
            times.append(value)
    if not depths:
        raise RecordingError(path, f"empty: the header on line {header_lineno} has no data rows")
    # the first segment (all rows without a segment column) is the push; the rules below are its
    n_first = next((k for k, label in enumerate(labels) if label != labels[0]), len(depths)) if labels else len(depths)
    rest = (depths[n_first:], forces[n_first:], lines[n_first:])
    depths, forces, lines = depths[:n_first], forces[:n_first], lines[:n_first]

    d_unit = given_depth or header_depth_unit
    f_unit = given_force or header_force_unit
    d_shown = f" {d_unit}" if d_unit else ""
    f_shown = f" {f_unit}" if f_unit else ""
    for k in range(1, len(depths)):
        if depths[k] <= depths[k - 1]:
            raise RecordingError(
                path,
                f"depth must increase strictly; line {lines[k]} has {format_number(depths[k])}{d_shown} after "
                f"{format_number(depths[k - 1])}{d_shown} (column {depth_name!r})",
            )
    if depths[0] < 0:
        raise RecordingError(
            path, f"depth {format_number(depths[0])}{d_shown} on line {lines[0]} (column {depth_name!r}) is below "
                  f"zero: depths are measured from the start of the penetration; zero the depth there (add "
                  f"{format_number(-depths[0])} to every depth)"
        )
    for k, value in enumerate(forces + rest[1]):
        if value < 0:
            raise RecordingError(
                path, f"negative force {format_number(value)}{f_shown} on line {(lines + rest[2])[k]} (column "
                      f"{force_name!r})"
            )
    for value, lineno in zip(rest[0], rest[2]):
        if value < 0:
            raise RecordingError(path, f"depth {format_number(value)}{d_shown} on line {lineno} (column "
                                       f"{depth_name!r}) is below zero")
    unit_factor = _units.FORCE_UNITS[given_force or header_force_unit or "kN"]
    spike = _find_spike(forces, _empty_force_kN() / unit_factor)
    if spike is not None:
        k, around, largest_other = spike
        times = f"{forces[k] / around:.0f} times" if around > 0 else "far above"
        raise RecordingError(
            path, f"line {lines[k]} (depth {format_number(depths[k])}{d_shown}): the force {format_number(forces[k])}"
                  f"{f_shown} is {times} the median {format_number(around)}{f_shown} of the readings around it "
                  f"and {forces[k] / largest_other:.0f} times the largest other reading "
                  f"({format_number(largest_other)}{f_shown}): one reading in N among readings in kN, or a typing "
                  f"error? correct the line or delete it (column {force_name!r})"
        )
    if comma_lines:
        notes.append(f"decimal commas read as decimal points ({len(comma_lines)} lines, first line {comma_lines[0]})")

    depth_arr = np.array(depths, dtype=float)
    force_arr = np.array(forces, dtype=float)
    unit_info = _resolve_units(path, depth_arr, force_arr, depth_name, force_name, given_depth, given_force,
                               header_depth_unit, header_force_unit, detect_units, notes)
    from taichi_cbr.io.run_folder import foreign_file_warning

    foreign = foreign_file_warning(path, comments.get("run_id"))
    if foreign:
        notes.append(foreign)
    depth_arr = depth_arr * _units.DEPTH_UNITS[unit_info["depth"]]
    force_arr = force_arr * _units.FORCE_UNITS[unit_info["force"]]
    empty = _empty_force_note(force_arr, force_name, unit_info)
    if empty:
        notes.append(empty)
    depth_arr.setflags(write=False)
    force_arr.setflags(write=False)
    segments, first_time = _segments_after(path, labels, times, n_first, rest, unit_info, comments, depth_name, notes)
    return Recording(
        depth_mm=depth_arr,
        force_kN=force_arr,
        path=path,
        source_columns=(depth_name, force_name),
        comments=comments,
        units=unit_info,
        notes=tuple(notes),
        segments=segments,
        first_label=labels[0] if labels else None,
        first_time_s=first_time,
    )


def _readonly(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


def _segments_after(path, labels, times, n_first, rest, unit_info, comments, depth_name, notes):
    """The segments after the first push (:class:`RecordedSegment` each) and the push's times;
    their kinds from the labels, the ``# segments:`` comment or the depths; a note when there are any."""
    from taichi_cbr.lab.segments import infer_kinds

    first_time = _readonly(times[:n_first]) if times else None
    if not rest[0]:
        return (), first_time
    d_factor = _units.DEPTH_UNITS[unit_info["depth"]]
    f_factor = _units.FORCE_UNITS[unit_info["force"]]
    depth = np.asarray(rest[0], dtype=float) * d_factor
    force = np.asarray(rest[1], dtype=float) * f_factor
    deep = np.flatnonzero(depth > MAX_DEPTH_MM)
    if deep.size:
        raise RecordingError(path, f"depth {format_number(depth[deep[0]])} mm on line {rest[2][deep[0]]} (column "
                                   f"{depth_name!r}) is beyond the {MAX_DEPTH_MM:g} mm a CBR test reaches")
    named = {}
    for token in comments.get("segments", "").split():
        label, _, spelled = token.partition("=")
        named[label] = spelled.split(":")[0].lower()
    later = labels[n_first:]
    order = list(dict.fromkeys(later))
    all_labels = labels[:1] * n_first + later
    all_depth = np.concatenate([np.zeros(n_first), depth])
    kinds = infer_kinds(all_labels, all_depth, named)
    segments = []
    for label, kind in zip(order, kinds[1:]):
        rows = np.asarray([lab == label for lab in later])
        segments.append(RecordedSegment(label, kind, _readonly(depth[rows]), _readonly(force[rows]),
                                        _readonly(np.asarray(times[n_first:])[rows]) if times else None))
    notes.append(f"{len(segments)} segment(s) after the first push ({', '.join(s.kind for s in segments)}): the "
                 f"curve (and its CBR) is the first push, segment {labels[0]!r}, {n_first} rows")
    return tuple(segments), first_time


def _cbr_ratio_gbt(depth_mm: np.ndarray, force_kN: np.ndarray) -> float:
    """CBR (percent) at the first GB/T 50123 depth a curve reaches, without seating; 0 if none."""
    std = STANDARDS["gbt50123"]
    best = 0.0
    for d, p in zip(std.depths_mm, std.standard_pressures_kPa):
        if depth_mm[0] <= d <= depth_mm[-1]:
            best = max(best, float(np.interp(d, depth_mm, force_kN)) / std.piston_area_m2 / p * 100.0)
    return best


def _resolve_units(path, depth, force, depth_name, force_name, given_depth, given_force, header_depth,
                   header_force, detect, notes) -> dict:
    """The units of the depth and force columns and their sources (see :attr:`Recording.units`)."""
    info = {}
    if given_depth:
        info["depth"], info["depth_source"] = given_depth, "given"
        if header_depth and header_depth != given_depth:
            notes.append(f"depths read as {given_depth} as given, although the header {depth_name!r} says {header_depth}")
    elif header_depth:
        info["depth"], info["depth_source"] = header_depth, "header"
    elif detect and float(depth[-1]) < _units.INCH_DEPTH_BOUND_MM:
        info["depth"], info["depth_source"] = "in", "detected"
        notes.append(f"the depth column {depth_name!r} names no unit and ends at {format_number(depth[-1])}, too short "
                     f"for mm (a CBR needs 2.5 mm): read as inches (x 25.4); give --depth-unit mm if they are mm")
    else:
        info["depth"], info["depth_source"] = "mm", "assumed"
        notes.append(f"the depth column {depth_name!r} names no unit: read as mm (give --depth-unit in for inches)")
    depth_mm = depth * _units.DEPTH_UNITS[info["depth"]]
    _check_depth_range(path, depth, depth_mm, depth_name, info)
    if given_force:
        info["force"], info["force_source"] = given_force, "given"
        if header_force and header_force != given_force:
            notes.append(f"forces read as {given_force} as given, although the header {force_name!r} says {header_force}")
    elif header_force:
        info["force"], info["force_source"] = header_force, "header"
    else:
        as_kN = _cbr_ratio_gbt(depth_mm, force)
        if detect and not as_kN <= _units.IMPLAUSIBLE_CBR_PERCENT:
            as_N = _cbr_ratio_gbt(depth_mm, force * 1e-3)
            if not as_N <= _units.IMPLAUSIBLE_CBR_PERCENT:
                raise RecordingError(
                    path, f"the force column {force_name!r} names no unit and its forces (up to "
                          f"{float(np.max(force)):.4g}) give a CBR of {as_kN:.4g} % read as kN and {as_N:.4g} % read "
                          f"as N, above {_units.IMPLAUSIBLE_CBR_PERCENT:g} % either way: check the column, or give "
                          f"its unit (--force-unit {'|'.join(_units.FORCE_UNITS)})")
            info["force"], info["force_source"] = "N", "detected"
            notes.append(f"the force column {force_name!r} names no unit; read as kN the CBR would be {as_kN:.4g} %, "
                         f"above {_units.IMPLAUSIBLE_CBR_PERCENT:g} %: read as N; give --force-unit if they are kN, kgf "
                         f"or lbf")
        else:
            info["force"], info["force_source"] = "kN", "assumed"
            notes.append(f"the force column {force_name!r} names no unit: read as kN (give --force-unit N, kgf or "
                         f"lbf otherwise)")
    return info


def _empty_force_kN() -> float:
    """Below this force [kN] a recording looks empty: :data:`EMPTY_FORCE_FRACTION` of the CBR 100 % force at 2.5 mm."""
    return EMPTY_FORCE_FRACTION * STANDARDS["gbt50123"].standard_forces_kN[0]


def _find_spike(forces, least_other: float) -> tuple | None:
    """The first isolated force spike: ``(index, median around it, largest other reading)``, or None.

    A reading is a spike when it is more than :data:`SPIKE_RATIO` times the median of the
    readings within two rows of it (up to four) and more than :data:`SPIKE_RATIO` times every
    reading that is no such candidate.  A monotone curve is at most twice that median; a load
    drop lowers the reading against its neighbours.  The last reading is not checked (a curve
    may rise steeply at its end), nor a recording of fewer than three readings, nor one whose
    other readings are all below ``least_other`` (in the file's unit): an empty test, such as a
    virtual test with a few contacts, not one bad reading.
    """
    f = np.asarray(forces, dtype=float)
    n = f.size
    if n < 3:
        return None
    padded = np.concatenate(([np.nan, np.nan], f, [np.nan, np.nan]))
    neighbours = np.stack([padded[2 + i:2 + i + n] for i in (-2, -1, 1, 2)], axis=1)  # NaN beyond the ends
    around = np.nanmedian(neighbours / SPIKE_RATIO, axis=1) * SPIKE_RATIO  # scaled: no overflow near 1e308
    candidate = f / SPIKE_RATIO > around
    candidate[-1] = False
    if not candidate.any():
        return None
    largest_other = float(np.max(f[~candidate]))
    if largest_other < least_other:
        return None
    for k in np.flatnonzero(candidate):
        if f[k] / SPIKE_RATIO > largest_other:
            return int(k), float(around[k]), largest_other
    return None


def _source_text(source: str, column: str) -> str:
    """Where a column's unit came from, for a message."""
    return {"given": "as given", "header": f"from the header {column!r}", "assumed": "the header names none",
            "detected": "detected"}[source]


def _check_depth_range(path, depth, depth_mm, depth_name, info) -> None:
    """Refuse depths beyond :data:`MAX_DEPTH_MM`, with the unit they are more likely in."""
    end = float(depth[-1])
    end_mm = float(depth_mm[-1])
    if end_mm <= MAX_DEPTH_MM:
        return
    unit = info["depth"]
    source = _source_text(info["depth_source"], depth_name)
    in_mm = "" if unit == "mm" else f" = {format_number(end_mm)} mm"
    if unit == "in":
        hint = "if they are mm, give --depth-unit mm"
    elif end <= MAX_DEPTH_MM * 100:
        hint = "in dial gauge divisions of 0.01 mm? multiply them by 0.01; in µm? divide them by 1000"
    elif end <= MAX_DEPTH_MM * 1000:
        hint = "in µm? divide them by 1000"
    else:
        hint = "check the column and its unit"
    raise RecordingError(
        path, f"the depths end at {format_number(end)} {unit}{in_mm} (read as {unit}, {source}), "
              f"beyond the {MAX_DEPTH_MM:g} mm a CBR test reaches (it penetrates 12.7 mm at most): {hint} "
              f"(column {depth_name!r})"
    )


def _empty_force_note(force_kN, force_name, info) -> str | None:
    """A note when every force is below :data:`EMPTY_FORCE_FRACTION` of the CBR 100 % force at 2.5 mm."""
    std = STANDARDS["gbt50123"]
    standard_kN = std.standard_forces_kN[0]
    largest = float(np.max(force_kN))
    if largest >= _empty_force_kN():
        return None
    source = _source_text(info["force_source"], force_name)
    return (f"the largest force is {largest:.4g} kN, below {EMPTY_FORCE_FRACTION:g} of the {standard_kN:.2f} kN the "
            f"CBR 100 % standard takes at {format_number(std.depths_mm[0])} mm ({std.name}): the forces look like "
            f"another unit (read as {info['force']}, {source}; give --force-unit) or an empty test")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_curve_csv(path, depth_mm, force_kN, header_comments: dict | None = None, columns: dict | None = None) -> None:
    """Write a force–depth curve (depth mm, force kN) as a CSV that :func:`read_recording` reads.

    Layout: one ``# key: value`` line per entry of ``header_comments`` (parameters,
    package version, ...), then the header ``depth_mm,force_kN`` (and the names of
    ``columns``, in their order), then one row per point.  Numbers are written with ``repr``
    so they read back exactly (a ``segment`` column as whole numbers).  The file is
    written to a temporary file in the same folder and moved into place with
    :func:`os.replace`, so readers never see a half-written file.

    ``columns``: more per-row arrays of the same length. With a ``segment`` column the
    curve rules hold for the rows of the first segment (the push); the rows after it (other
    segments: depth may fall or stay) need finite depths and forces >= 0.

    Raises
    ------
    ValueError
        if the curve breaks the rules of :func:`taichi_cbr.lab.cbr.validate_curve`, or a
        comment key/value contains a line break (or the key a ``:``).
    """
    columns = dict(columns or {})
    depth = np.asarray(depth_mm, dtype=float)
    force = np.asarray(force_kN, dtype=float)
    for name, values in columns.items():
        if len(values) != len(depth):
            raise ValueError(f"column {name!r} has {len(values)} rows, the curve {len(depth)}")
    n_first = len(depth)
    if "segment" in columns and len(depth):
        seg = np.asarray(columns["segment"])
        n_first = int(np.argmax(seg != seg[0])) if np.any(seg != seg[0]) else len(seg)
    head = validate_curve(depth[:n_first], force[:n_first])
    rest_d, rest_f = depth[n_first:], force[n_first:]
    if not (np.all(np.isfinite(rest_d)) and np.all(np.isfinite(rest_f)) and np.all(rest_f >= 0)):
        raise ValueError("the rows after the first segment need finite depths and forces >= 0")
    depth = np.concatenate([head[0], rest_d])
    force = np.concatenate([head[1], rest_f])
    lines = []
    for key, value in (header_comments or {}).items():
        key, value = str(key).strip(), str(value).strip()
        if not key or ":" in key or "\n" in key or "\r" in key:
            raise ValueError(f"comment key {key!r} must be non-empty, without ':' or line breaks")
        if "\n" in value or "\r" in value:
            raise ValueError(f"comment value for {key!r} must not contain line breaks")
        lines.append(f"# {key}: {value}\n")
    lines.append(",".join(["depth_mm", "force_kN", *columns]) + "\n")
    cells = [[repr(float(v)) for v in depth], [repr(float(v)) for v in force]]
    cells += [[str(int(v)) for v in values] if name == "segment" else [repr(float(v)) for v in values]
              for name, values in columns.items()]
    lines.extend(",".join(row) + "\n" for row in zip(*cells))

    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.writelines(lines)
            fh.flush()
            os.fsync(fh.fileno())
        publish(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def average_recordings(
    recordings: list[Recording], depth_grid_mm=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and standard deviation of replicate recordings on a common depth grid.

    Each recording's force (kN) is linearly interpolated at the grid depths (mm); no
    extrapolation.  The default grid is the first recording's depths inside the range
    covered by every recording.  The standard deviation is the sample one (ddof=1);
    it is zero for a single recording.

    Returns
    -------
    (depth_mm, mean_force_kN, std_force_kN)

    Raises
    ------
    ValueError
        no recordings, no common depth range, or a grid outside it / not increasing.
    """
    recordings = list(recordings)
    if not recordings:
        raise ValueError("average_recordings needs at least one recording")
    start_mm = max(float(r.depth_mm[0]) for r in recordings)
    end_mm = min(float(r.depth_mm[-1]) for r in recordings)
    if start_mm >= end_mm:
        raise ValueError(
            f"the recordings have no common depth range (latest start {start_mm:g} mm, "
            f"earliest end {end_mm:g} mm)"
        )
    if depth_grid_mm is None:
        first = np.asarray(recordings[0].depth_mm, dtype=float)
        grid = first[(first >= start_mm - 1e-12) & (first <= end_mm + 1e-12)]
    else:
        grid = np.asarray(depth_grid_mm, dtype=float).ravel()
        if grid.size == 0 or not np.all(np.isfinite(grid)):
            raise ValueError("depth_grid_mm must hold finite depths (mm)")
        if np.any(np.diff(grid) <= 0):
            raise ValueError("depth_grid_mm must increase strictly")
        if grid[0] < start_mm - 1e-12 or grid[-1] > end_mm + 1e-12:
            raise ValueError(
                f"depth_grid_mm spans {grid[0]:g}–{grid[-1]:g} mm, outside the range "
                f"{start_mm:g}–{end_mm:g} mm covered by every recording"
            )
    forces = np.vstack([np.interp(grid, r.depth_mm, r.force_kN) for r in recordings])
    mean = forces.mean(axis=0)
    if len(recordings) > 1:
        std = forces.std(axis=0, ddof=1)
    else:
        std = np.zeros_like(mean)
    return grid.copy(), mean, std
