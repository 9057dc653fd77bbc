"""California Bearing Ratio (CBR) arithmetic on a force–depth curve.

Pure numpy; no Taichi. Units throughout: penetration depth in **mm**, force on the
piston in **kN**, unit pressure in **kPa** (kN/m^2), CBR in **percent**.

The rules follow GB/T 50123-2019 (Standard for geotechnical testing method, CBR test)
and ASTM D1883 (CBR of laboratory-compacted soils):

* CBR at a standard depth = unit pressure on the piston at that depth /
  standard pressure at that depth x 100.
* The piston: GB/T 50123-2019 50 mm (1963.5 mm^2); ASTM D1883 3 in^2 (1935.5 mm^2, diameter
  49.64 mm). A laboratory's own piston can be given (``piston_diameter_mm``).
* GB/T 50123-2019: 7000 kPa at 2.5 mm and 10500 kPa at 5.0 mm.
  ASTM D1883: 6900 kPa at 2.54 mm (0.1 in) and 10300 kPa at 5.08 mm (0.2 in).
* The value at the first standard depth is the CBR, unless the value at the second
  depth is larger; then the second governs.  (Both standards ask the laboratory to
  repeat the test in that case and to use the second-depth value if the repeat
  agrees.  This module reports the rule; it does not enforce a retest.)
* Seating correction: when the start of the curve is concave upward, draw the
  tangent at the steepest point of the initial part; its intercept with the depth
  axis is the corrected zero (see :func:`seating_correction`).

Field names ``*_2_5_*`` and ``*_5_0_*`` mean "first" and "second" standard depth; under
ASTM D1883 these are 2.54 mm and 5.08 mm (``CBRResult.depths_mm`` says which).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "CBRStandard",
    "STANDARDS",
    "STANDARD_CRUSHED_STONE_CURVE_MM_KN",
    "CBRResult",
    "validate_curve",
    "seating_correction",
    "compute_cbr",
]


# ---------------------------------------------------------------------------
# Standards
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CBRStandard:
    """Standard depths and pressures of one CBR standard.

    Attributes
    ----------
    name:
        Human-readable name, e.g. ``"GB/T 50123-2019"``.
    depths_mm:
        The two standard penetration depths, mm (first, second).
    standard_pressures_kPa:
        Standard unit pressures at those depths, kPa.
    piston_diameter_mm:
        Diameter of the penetration piston, mm: 50 mm (GB/T 50123-2019), or
        :data:`ASTM_PISTON_DIAMETER_MM` (49.64 mm, the 3 in^2 piston of ASTM D1883).
    """

    name: str
    depths_mm: tuple
    standard_pressures_kPa: tuple
    piston_diameter_mm: float = 50.0

    def __post_init__(self) -> None:
        if len(self.depths_mm) != 2 or len(self.standard_pressures_kPa) != 2:
            raise ValueError(
                f"{self.name}: need exactly two standard depths and two standard pressures"
            )
        if not (0 < self.depths_mm[0] < self.depths_mm[1]):
            raise ValueError(f"{self.name}: standard depths_mm must be positive and increasing")
        if min(self.standard_pressures_kPa) <= 0 or self.piston_diameter_mm <= 0:
            raise ValueError(f"{self.name}: pressures and piston diameter must be positive")

    @property
    def piston_area_m2(self) -> float:
        """Piston face area, m^2 (pi * 0.025^2 = 1.9635e-3 m^2 for 50 mm; 1.9355e-3 m^2 for ASTM D1883)."""
        radius_m = self.piston_diameter_mm / 2000.0
        return math.pi * radius_m**2

    @property
    def standard_forces_kN(self) -> tuple:
        """Standard pressures times piston area, kN (13.74 / 20.62 kN for GB/T 50123)."""
        return tuple(p * self.piston_area_m2 for p in self.standard_pressures_kPa)


#: ASTM D1883's piston has a face of 3 in^2 = 1935.48 mm^2: diameter 49.64 mm
ASTM_PISTON_DIAMETER_MM = math.sqrt(4.0 * 3.0 * 25.4**2 / math.pi)
#: fewest readings from the start of a curve to the second standard depth (or the curve's end) that
#: give a CBR: labs read every 0.5 mm or so (ASTM D1883 every 0.025 in = 0.64 mm), eight to ten
#: readings to 5 mm; with fewer than four the CBR is a straight line drawn between two or three of them
MIN_READINGS_TO_SECOND_DEPTH = 4
#: --piston-diameter is accepted in this range [mm] (the standards' pistons are about 50 mm)
PISTON_DIAMETER_RANGE_MM = (10.0, 200.0)

#: The CBR 100 % standard curve, a crushed stone's, on the 50 mm piston: depth [mm] -> force [kN]
#: (GB/T 50123 takes 13.74 / 20.62 kN at 2.5 / 5 mm; docs/validation.md compares curves with it)
STANDARD_CRUSHED_STONE_CURVE_MM_KN = ((2.5, 13.4), (5.0, 20.2), (7.5, 25.8), (10.0, 31.2), (12.5, 35.3))

STANDARDS: dict[str, CBRStandard] = {
    "gbt50123": CBRStandard(
        name="GB/T 50123-2019",
        depths_mm=(2.5, 5.0),
        standard_pressures_kPa=(7000.0, 10500.0),
    ),
    "astm-d1883": CBRStandard(
        name="ASTM D1883",
        depths_mm=(2.54, 5.08),
        standard_pressures_kPa=(6900.0, 10300.0),
        piston_diameter_mm=ASTM_PISTON_DIAMETER_MM,
    ),
}


def _get_standard(standard: str | CBRStandard) -> CBRStandard:
    if isinstance(standard, CBRStandard):
        return standard
    try:
        return STANDARDS[standard]
    except KeyError:
        raise ValueError(
            f"unknown CBR standard {standard!r}; choose one of {', '.join(STANDARDS)}"
        ) from None


# ---------------------------------------------------------------------------
# Input validation
# ---------------------------------------------------------------------------


def format_number(value) -> str:
    """A number for a message: 6 significant digits, '3.0' rather than '3'."""
    text = f"{float(value):.6g}"
    return text if any(c in text for c in ".en") else text + ".0"


MAX_CURVE_VALUE = 1e6  # largest |depth| [mm] and force [kN] a curve may hold


def validate_curve(depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
    """Check a force–depth curve and return it as two float64 arrays.

    Rules: same length, at least 2 points, finite values, depth (mm) strictly
    increasing, force (kN) not negative, both at most :data:`MAX_CURVE_VALUE` in size (1 km of
    depth, 1 GN of force: larger numbers are no measurement and overflow the seating fit).
    Rows in messages are counted from 1.

    Raises
    ------
    ValueError
        naming the first problem found.
    """
    depth = np.asarray(depth_mm, dtype=float).ravel()
    force = np.asarray(force_kN, dtype=float).ravel()
    if depth.shape != force.shape:
        raise ValueError(
            f"depth_mm and force_kN must have the same length; got {depth.size} depths "
            f"and {force.size} forces"
        )
    if depth.size < 2:
        raise ValueError(f"a force–depth curve needs at least 2 points; got {depth.size}")
    for name, values in (("depth_mm", depth), ("force_kN", force)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = bad[0]
            raise ValueError(f"{name} must be finite; row {i + 1} has {format_number(values[i])}")
    for name, values, unit in (("depth_mm", depth, "mm"), ("force_kN", force, "kN")):
        bad = np.flatnonzero(np.abs(values) > MAX_CURVE_VALUE)
        if bad.size:
            i = bad[0]
            raise ValueError(f"{name} must be at most {MAX_CURVE_VALUE:g} {unit} in size; row {i + 1} has "
                             f"{format_number(values[i])} {unit}: check the column and its unit")
    steps = np.diff(depth)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ValueError(
            f"depth_mm must increase strictly; row {i + 1} has {format_number(depth[i])} "
            f"after {format_number(depth[i - 1])} (rows counted from 1)"
        )
    bad = np.flatnonzero(force < 0)
    if bad.size:
        i = bad[0]
        raise ValueError(f"force_kN must not be negative; row {i + 1} has {format_number(force[i])} kN")
    return depth, force


# ---------------------------------------------------------------------------
# Seating correction
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Tangent:
    """The tangent drawn at the steepest point of the initial part of a curve."""

    offset_mm: float  # intercept of the tangent with the depth axis, mm
    point_depth_mm: float  # depth of the steepest point, mm
    slope_kN_per_mm: float  # slope of the tangent, kN/mm
    initial_slope_kN_per_mm: float  # slope fitted at the first point, kN/mm
    at_search_end: bool  # steepest point is the last point searched


def _default_half_window_mm(depth: np.ndarray) -> float:
    """max(0.5 mm, 1.01 x median spacing): 3 points for 0.5 mm lab spacing."""
    return max(0.5, 1.01 * float(np.median(np.diff(depth))))


def _windowed_fits(depth, force, half_window_mm):
    """Least-squares line through the points within +-half_window_mm of each point.

    Returns (slope_kN_per_mm, fitted_force_kN) at every point.  Windows are clipped at
    the ends of the curve and always hold at least the point and one neighbour.
    Sums are taken with cumulative sums on depths centred on the curve mean.
    """
    n = depth.size
    x = depth - depth.mean()
    y = force
    lo = np.searchsorted(depth, depth - half_window_mm - 1e-12, side="left")
    hi = np.searchsorted(depth, depth + half_window_mm + 1e-12, side="right")
    # at least two points in every window
    small = (hi - lo) < 2
    hi = np.where(small, np.minimum(np.arange(n) + 2, n), hi)
    lo = np.where(small, hi - 2, lo)

    def window_sum(values):
        c = np.concatenate(([0.0], np.cumsum(values)))
        return c[hi] - c[lo]

    m = (hi - lo).astype(float)
    sx, sy = window_sum(x), window_sum(y)
    sxx, sxy = window_sum(x * x), window_sum(x * y)
    denom = m * sxx - sx * sx
    slope = (m * sxy - sx * sy) / denom
    intercept = (sy - slope * sx) / m
    return slope, intercept + slope * x


def _steepest_tangent(depth, force, max_search_depth_mm, half_window_mm) -> _Tangent:
    if half_window_mm is None:
        half_window_mm = _default_half_window_mm(depth)
    slope, fitted = _windowed_fits(depth, force, half_window_mm)
    search = np.flatnonzero(depth <= max_search_depth_mm + 1e-12)
    if search.size == 0:
        search = np.array([0])
    k = search[np.argmax(slope[search])]
    s = float(slope[k])
    if s > 0:
        offset = float(depth[k] - fitted[k] / s)
    else:
        offset = float("-inf")  # flat or falling start: no tangent intercept
    return _Tangent(
        offset_mm=offset,
        point_depth_mm=float(depth[k]),
        slope_kN_per_mm=s,
        initial_slope_kN_per_mm=float(slope[0]),
        at_search_end=bool(k == search[-1] and search[-1] < depth.size - 1 and k > 0),
    )


def _is_concave_start(tangent: _Tangent, concavity_ratio: float) -> bool:
    return tangent.initial_slope_kN_per_mm < concavity_ratio * tangent.slope_kN_per_mm


def seating_correction(
    depth_mm,
    force_kN,
    *,
    tolerance_mm: float = 0.05,
    require_concave: bool = True,
    max_search_depth_mm: float = 2.5,
    half_window_mm: float | None = None,
    concavity_ratio: float = 0.9,
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Seating (zero-point) correction of a concave-upward start (GB/T 50123-2019, ASTM D1883).

    What is done, exactly:

    1. At every point a straight line is fitted by least squares to the points within
       ``half_window_mm`` (default: max(0.5 mm, 1.01 x the median point spacing), i.e.
       the point and its two neighbours for lab data every 0.5 mm) on either side.
       Its slope (kN/mm) is the smoothed local slope; its value there is the smoothed force.
    2. The steepest point is the one with the largest smoothed slope among the points
       at depths <= ``max_search_depth_mm`` (the initial part; default 2.5 mm, the first
       standard depth).
    3. The tangent there is the fitted line; its intercept with the depth axis is
       ``offset_mm = depth_k - force_fit_k / slope_k``.
    4. The correction is applied when ``offset_mm > tolerance_mm`` and (if
       ``require_concave``) the start is concave upward, i.e. the smoothed slope at the
       first point is below ``concavity_ratio`` x the steepest slope.  A negative offset is
       never applied.
    5. Applied: corrected depth = depth - offset; points at corrected depth <= 0 are
       dropped and a (0 mm, 0 kN) point is prepended.

    Parameters
    ----------
    depth_mm, force_kN:
        The curve: penetration depth (mm, strictly increasing) and force (kN, >= 0).
    tolerance_mm:
        Smallest offset (mm) worth applying.
    require_concave:
        Also require a concave-upward start (step 4).  ``False`` with
        ``tolerance_mm=0`` applies any positive offset.

    Returns
    -------
    (corrected_depth_mm, corrected_force_kN, offset_mm, applied)
        Unchanged copies of the curve, 0.0 and ``False`` when no correction is applied.
    """
    depth, force = validate_curve(depth_mm, force_kN)
    tangent = _steepest_tangent(depth, force, max_search_depth_mm, half_window_mm)
    return _apply_tangent(depth, force, tangent, tolerance_mm, require_concave, concavity_ratio)


def _apply_tangent(depth, force, tangent, tolerance_mm, require_concave, concavity_ratio):
    offset = tangent.offset_mm
    needed = offset > max(tolerance_mm, 0.0)
    if require_concave:
        needed = needed and _is_concave_start(tangent, concavity_ratio)
    if not needed:
        return depth.copy(), force.copy(), 0.0, False
    keep = depth - offset > 0
    corrected_depth = np.concatenate(([0.0], depth[keep] - offset))
    corrected_force = np.concatenate(([0.0], force[keep]))
    return corrected_depth, corrected_force, float(offset), True


# ---------------------------------------------------------------------------
# CBR
# ---------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CBRResult:
    """CBR of one force–depth curve.

    ``*_2_5_*`` refers to the first standard depth (2.5 mm GB/T 50123, 2.54 mm ASTM
    D1883), ``*_5_0_*`` to the second (5.0 / 5.08 mm).  The second-depth values are
    ``None`` when the curve does not reach the second depth.

    Attributes
    ----------
    cbr_percent:
        The governing CBR, percent.
    cbr_2_5_percent, cbr_5_0_percent:
        CBR at the first / second standard depth, percent.
    governing_depth_mm:
        The standard depth whose value is ``cbr_percent``, mm.
    seating_offset_mm, seating_applied:
        The seating correction subtracted from the depths (mm) and whether it was applied.
    force_2_5_kN, force_5_0_kN:
        Force on the piston at the standard depths (corrected curve), kN.
    pressure_2_5_kPa, pressure_5_0_kPa:
        Unit pressure on the piston at the standard depths, kPa.
    standard:
        Name of the standard, e.g. ``"GB/T 50123-2019"``.
    piston_diameter_mm, piston_area_mm2:
        The piston the pressures were computed on.
    depths_mm, standard_pressures_kPa:
        The standard depths (mm) and standard pressures (kPa) used.
    corrected_depth_mm, corrected_force_kN:
        The curve after the seating correction (a copy of the input when not applied).
    notes:
        Remarks an engineer should read (second depth governs, curve too short, ...).
    """

    cbr_percent: float
    cbr_2_5_percent: float
    cbr_5_0_percent: float | None
    governing_depth_mm: float
    seating_offset_mm: float
    seating_applied: bool
    force_2_5_kN: float
    force_5_0_kN: float | None
    pressure_2_5_kPa: float
    pressure_5_0_kPa: float | None
    standard: str
    depths_mm: tuple
    standard_pressures_kPa: tuple
    corrected_depth_mm: np.ndarray = field(repr=False)
    corrected_force_kN: np.ndarray = field(repr=False)
    notes: tuple = ()
    piston_diameter_mm: float = 50.0
    piston_area_mm2: float = math.pi * 25.0**2

    def to_dict(self) -> dict:
        """Plain, JSON-serialisable dict (arrays as lists, missing values as None)."""
        return {
            "cbr_percent": self.cbr_percent,
            "cbr_2_5_percent": self.cbr_2_5_percent,
            "cbr_5_0_percent": self.cbr_5_0_percent,
            "governing_depth_mm": self.governing_depth_mm,
            "seating_offset_mm": self.seating_offset_mm,
            "seating_applied": self.seating_applied,
            "force_2_5_kN": self.force_2_5_kN,
            "force_5_0_kN": self.force_5_0_kN,
            "pressure_2_5_kPa": self.pressure_2_5_kPa,
            "pressure_5_0_kPa": self.pressure_5_0_kPa,
            "standard": self.standard,
            "depths_mm": list(self.depths_mm),
            "standard_pressures_kPa": list(self.standard_pressures_kPa),
            "piston_diameter_mm": self.piston_diameter_mm,
            "piston_area_mm2": self.piston_area_mm2,
            "corrected_depth_mm": [float(v) for v in self.corrected_depth_mm],
            "corrected_force_kN": [float(v) for v in self.corrected_force_kN],
            "notes": list(self.notes),
        }


def compute_cbr(
    depth_mm,
    force_kN,
    standard: str | CBRStandard = "gbt50123",
    seating: str = "auto",
    piston_diameter_mm: float | None = None,
) -> CBRResult:
    """CBR (percent) of a force–depth curve, per GB/T 50123-2019 or ASTM D1883.

    Parameters
    ----------
    depth_mm:
        Penetration depth of the piston, mm, strictly increasing.
    force_kN:
        Force on the piston, kN, not negative.
    standard:
        ``"gbt50123"`` (7000 / 10500 kPa at 2.5 / 5.0 mm), ``"astm-d1883"``
        (6900 / 10300 kPa at 2.54 / 5.08 mm), or a :class:`CBRStandard`.
    seating:
        ``"auto"``: seating correction only when the start is concave upward and the
        offset exceeds 0.05 mm (see :func:`seating_correction`); ``"on"``: apply any
        positive tangent offset; ``"off"``: never.
    piston_diameter_mm:
        Diameter of the piston the force was measured on, mm; None = the standard's
        (50 mm GB/T 50123-2019, 49.64 mm = 3 in^2 ASTM D1883). Accepted in
        :data:`PISTON_DIAMETER_RANGE_MM`.

    The force at a standard depth is linearly interpolated on the corrected curve;
    unit pressure (kPa) = force (kN) / piston area (m^2); CBR = pressure / standard
    pressure x 100.  The second-depth CBR governs when larger than the first-depth
    CBR, otherwise the first.  In that case GB/T 50123-2019 and ASTM D1883 ask the
    laboratory to repeat the test (and keep the second-depth value if the repeat
    agrees); we report the rule and add a note, we do not enforce a retest.

    If the curve reaches the first standard depth but not the second, the second-depth
    values are ``None``, the first depth governs and a note says so.

    The retest note is given when the second-depth CBR is larger as reported, to 0.1 %.

    Raises
    ------
    ValueError
        bad arrays (see :func:`validate_curve`), unknown standard or seating mode, a
        curve that does not cover the first standard depth, or one with fewer than
        :data:`MIN_READINGS_TO_SECOND_DEPTH` readings up to the second standard depth.
    """
    std = _get_standard(standard)
    if piston_diameter_mm is not None:
        lo, hi = PISTON_DIAMETER_RANGE_MM
        if not (isinstance(piston_diameter_mm, (int, float)) and lo <= piston_diameter_mm <= hi):
            raise ValueError(f"piston diameter must be in [{lo:g}, {hi:g}] mm, got {piston_diameter_mm!r}")
        std = replace(std, piston_diameter_mm=float(piston_diameter_mm))
    if seating not in ("auto", "on", "off"):
        raise ValueError(f"seating must be 'auto', 'on' or 'off'; got {seating!r}")
    depth, force = validate_curve(depth_mm, force_kN)
    d1, d2 = std.depths_mm
    p1_std, p2_std = std.standard_pressures_kPa
    notes: list[str] = []

    if depth[0] > d1:
        raise ValueError(
            f"the curve starts at {format_number(depth[0])} mm, after the first standard depth {format_number(d1)} mm"
        )

    # --- seating correction -------------------------------------------------------
    if seating == "off":
        c_depth, c_force, offset, applied = depth.copy(), force.copy(), 0.0, False
    else:
        tangent = _steepest_tangent(depth, force, d1, None)
        if seating == "auto":
            c_depth, c_force, offset, applied = _apply_tangent(
                depth, force, tangent, 0.05, True, 0.9
            )
        else:
            c_depth, c_force, offset, applied = _apply_tangent(
                depth, force, tangent, 0.0, False, 0.9
            )
            if not applied:
                notes.append(
                    "seating correction requested but the tangent at the steepest point "
                    "does not cut the depth axis at a positive depth; curve left unchanged"
                )
        if applied:
            notes.append(
                f"seating correction: tangent at {format_number(tangent.point_depth_mm)} mm "
                f"(slope {tangent.slope_kN_per_mm:.4g} kN/mm) cuts the depth axis at "
                f"{offset:.3f} mm, the new zero"
            )
            if tangent.at_search_end:
                notes.append(
                    f"the curve is still steepening at {format_number(d1)} mm, where the search for the "
                    "steepest point stops; the seating offset may be too large"
                )

    # --- reach ------------------------------------------------------------------
    end_mm = float(c_depth[-1])
    shifted = f" after the seating correction of {offset:.3f} mm" if applied else ""
    if end_mm < d1 - 1e-9:
        raise ValueError(
            f"the curve ends at {format_number(end_mm)} mm{shifted}; CBR needs at least {format_number(d1)} mm"
        )
    reaches_second = end_mm >= d2 - 1e-9
    n_readings = int(np.count_nonzero(depth <= d2 + 1e-9))
    if n_readings < MIN_READINGS_TO_SECOND_DEPTH:
        shown = ", ".join(format_number(d) for d in depth[:n_readings])
        raise ValueError(
            f"only {n_readings} readings up to {format_number(d2)} mm (at {shown} mm): a CBR needs at least "
            f"{MIN_READINGS_TO_SECOND_DEPTH} (the standards read every 0.5 mm), else it is a straight line "
            "drawn between them; give the readings in between"
        )

    # --- values -------------------------------------------------------------------
    area_m2 = std.piston_area_m2
    f1 = float(np.interp(d1, c_depth, c_force))
    p1 = f1 / area_m2
    cbr1 = p1 / p1_std * 100.0
    if reaches_second:
        f2 = float(np.interp(d2, c_depth, c_force))
        p2 = f2 / area_m2
        cbr2 = p2 / p2_std * 100.0
    else:
        f2 = p2 = cbr2 = None
        notes.append(
            f"the curve ends at {format_number(end_mm)} mm{shifted}, before {format_number(d2)} mm: CBR at {format_number(d2)} mm "
            f"not computed; the {format_number(d1)} mm value is reported"
        )

    for label, value in ((f"CBR at {format_number(d1)} mm", cbr1), (f"CBR at {format_number(d2)} mm", cbr2)):
        if value is not None and not math.isfinite(value):
            raise ValueError(
                f"the {label} is not a finite number ({value} %): forces up to {float(np.max(c_force)):.4g} kN "
                "are too large to compute a CBR; check the force column and its unit"
            )

    if cbr2 is not None and cbr2 > cbr1:
        cbr, governing = cbr2, d2
    else:
        cbr, governing = cbr1, d1
    if cbr2 is not None and round(cbr2, 1) > round(cbr1, 1):  # as reported, to 0.1 %: never "0.0 % exceeds 0.0 %"
        notes.append(
            f"CBR at {format_number(d2)} mm ({cbr2:.1f} %) exceeds CBR at {format_number(d1)} mm ({cbr1:.1f} %): "
            f"{std.name} asks for the test to be repeated; if the repeat agrees, "
            f"the {format_number(d2)} mm value is the CBR"
        )

    return CBRResult(
        cbr_percent=float(cbr),
        cbr_2_5_percent=float(cbr1),
        cbr_5_0_percent=None if cbr2 is None else float(cbr2),
        governing_depth_mm=float(governing),
        seating_offset_mm=float(offset),
        seating_applied=bool(applied),
        force_2_5_kN=f1,
        force_5_0_kN=f2,
        pressure_2_5_kPa=float(p1),
        pressure_5_0_kPa=None if p2 is None else float(p2),
        standard=std.name,
        depths_mm=tuple(float(d) for d in std.depths_mm),
        standard_pressures_kPa=tuple(float(p) for p in std.standard_pressures_kPa),
        corrected_depth_mm=_readonly(c_depth),
        corrected_force_kN=_readonly(c_force),
        notes=tuple(notes),
        piston_diameter_mm=float(std.piston_diameter_mm),
        piston_area_mm2=float(area_m2 * 1e6),
    )
