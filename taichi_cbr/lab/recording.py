"""Force–depth recordings of CBR penetration tests (lab or virtual), as CSV files.

A recording is a CSV file with a header row and one row per reading, typically every
0.5 mm of penetration in the lab (GB/T 50123-2019, ASTM D1883).  Units: penetration
depth in **mm**, force on the 50 mm piston in **kN**.

Accepted column names (case-insensitive, surrounding spaces ignored):

* depth: ``depth_mm``, ``depth``, ``penetration_mm``, ``penetration_depth_mm``
* force: ``force_kN``, ``force``, ``load_kN``, ``penetration_force_kN``

Other columns are ignored.  Blank lines and lines starting with ``#`` are skipped;
``# key: value`` lines are kept as :attr:`Recording.comments`.  The delimiter is a comma
(a semicolon or a tab is accepted when the header has no comma).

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

from taichi_cbr.lab.cbr import format_number, validate_curve
from taichi_cbr.io.files import publish

__all__ = [
    "DEPTH_COLUMNS",
    "FORCE_COLUMNS",
    "Recording",
    "RecordingError",
    "read_recording",
    "write_curve_csv",
    "average_recordings",
]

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
class Recording:
    """One force–depth recording.

    Attributes
    ----------
    depth_mm:
        Penetration depth, mm, strictly increasing (read-only float64 array).
    force_kN:
        Force on the piston, kN, >= 0 (read-only float64 array).
    path:
        The file it was read from.
    source_columns:
        ``(depth column, force column)`` as spelled in the file's header.
    comments:
        ``key -> value`` from ``# key: value`` comment lines (strings).
    """

    depth_mm: np.ndarray
    force_kN: np.ndarray
    path: str
    source_columns: tuple
    comments: dict = field(default_factory=dict)


def _find_column(header_lower, accepted):
    for name in accepted:
        if name in header_lower:
            return header_lower.index(name)
    return None


def read_recording(path) -> Recording:
    """Read a force–depth recording (depth mm, force kN) from a CSV file.

    Raises
    ------
    RecordingError
        with the file path and the problem: missing or unreadable file, not a CSV file
        or no header row, missing columns, a non-numeric or non-finite cell (line and
        column named), no data rows, depth not strictly increasing, a negative force.
        Line numbers are those of the file, counted from 1.
    """
    path = str(path)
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
    header_lower = [c.lower() for c in header]
    i_depth = _find_column(header_lower, DEPTH_COLUMNS)
    i_force = _find_column(header_lower, FORCE_COLUMNS)
    missing = []
    if i_depth is None:
        missing.append(f"a depth column (one of {', '.join(DEPTH_COLUMNS)})")
    if i_force is None:
        missing.append(f"a force column (one of {', '.join(_FORCE_COLUMNS_SHOWN)})")
    if missing:
        raise RecordingError(
            path,
            f"missing {' and '.join(missing)}; found columns: {', '.join(header)} "
            "(names are matched case-insensitively)",
        )
    depth_name, force_name = header[i_depth], header[i_force]

    depths: list[float] = []
    forces: list[float] = []
    lines: list[int] = []
    for lineno, line in rows[1:]:
        cells = next(csv.reader([line], delimiter=delimiter))
        values = []
        for i, name in ((i_depth, depth_name), (i_force, force_name)):
            if i >= len(cells):
                raise RecordingError(
                    path, f"line {lineno} has {len(cells)} cells; column {name!r} is missing"
                )
            cell = cells[i].strip()
            try:
                value = float(cell)
            except ValueError:
                shown = repr(cell) if cell else "an empty cell"
                raise RecordingError(
                    path, f"line {lineno}, column {name!r}: {shown} is not a number"
                ) from None
            if not math.isfinite(value):
                raise RecordingError(
                    path, f"line {lineno}, column {name!r}: {cell!r} is not a finite number"
                )
            values.append(value)
        depths.append(values[0])
        forces.append(values[1])
        lines.append(lineno)
    if not depths:
        raise RecordingError(path, f"empty: the header on line {header_lineno} has no data rows")

    for k in range(1, len(depths)):
        if depths[k] <= depths[k - 1]:
            raise RecordingError(
                path,
                f"depth must increase strictly; line {lines[k]} has {format_number(depths[k])} mm after "
                f"{format_number(depths[k - 1])} mm (column {depth_name!r})",
            )
    for k, value in enumerate(forces):
        if value < 0:
            raise RecordingError(
                path, f"negative force {format_number(value)} kN on line {lines[k]} (column {force_name!r})"
            )

    depth_arr = np.array(depths, dtype=float)
    force_arr = np.array(forces, dtype=float)
    depth_arr.setflags(write=False)
    force_arr.setflags(write=False)
    return Recording(
        depth_mm=depth_arr,
        force_kN=force_arr,
        path=path,
        source_columns=(depth_name, force_name),
        comments=comments,
    )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_curve_csv(path, depth_mm, force_kN, header_comments: dict | None = None) -> None:
    """Write a force–depth curve (depth mm, force kN) as a CSV that :func:`read_recording` reads.

    Layout: one ``# key: value`` line per entry of ``header_comments`` (parameters,
    package version, ...), then the header ``depth_mm,force_kN``, then one row per
    point.  Numbers are written with ``repr`` so they read back exactly.  The file is
    written to a temporary file in the same folder and moved into place with
    :func:`os.replace`, so readers never see a half-written file.

    Raises
    ------
    ValueError
        if the curve breaks the rules of :func:`taichi_cbr.lab.cbr.validate_curve`, or a
        comment key/value contains a line break (or the key a ``:``).
    """
    depth, force = validate_curve(depth_mm, force_kN)
    lines = []
    for key, value in (header_comments or {}).items():
        key, value = str(key).strip(), str(value).strip()
        if not key or ":" in key or "\n" in key or "\r" in key:
            raise ValueError(f"comment key {key!r} must be non-empty, without ':' or line breaks")
        if "\n" in value or "\r" in value:
            raise ValueError(f"comment value for {key!r} must not contain line breaks")
        lines.append(f"# {key}: {value}\n")
    lines.append("depth_mm,force_kN\n")
    lines.extend(f"{float(d)!r},{float(f)!r}\n" for d, f in zip(depth, force))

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
