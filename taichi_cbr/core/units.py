"""Units of force–depth recordings: what a column header says, what a lab may have meant.

Lab software writes penetration depth in mm or inches and force in N, kN, kgf or lbf,
sometimes with decimal commas. :func:`parse_column` reads the unit out of a header cell
(``force_N``, ``Force (kN)``, ``load [lbf]``, ``depth in``, ``Depth (mm)``);
:func:`force_factor_kN` and :func:`depth_factor_mm` convert to the package's units (kN, mm).

Plausibility bounds used when a recording names no unit (:mod:`taichi_cbr.lab.recording`):

* :data:`INCH_DEPTH_BOUND_MM`: a recording whose depths end below 0.5 is read as inches
  (in mm it would be far too short for a CBR, which needs 2.5 mm; in inches 0.5 in is the
  end of an ASTM D1883 test).
* :data:`IMPLAUSIBLE_CBR_PERCENT`: a CBR above 1000 % (about 137 kN on the 50 mm piston at
  2.5 mm) is beyond any soil or crushed stone; with forces read as kN it means newtons.
"""

from __future__ import annotations

import re

__all__ = [
    "FORCE_UNITS",
    "DEPTH_UNITS",
    "INCH_DEPTH_BOUND_MM",
    "IMPLAUSIBLE_CBR_PERCENT",
    "UnitError",
    "normalise_force_unit",
    "normalise_depth_unit",
    "force_factor_kN",
    "depth_factor_mm",
    "parse_column",
    "parse_decimal",
]

#: force unit -> kN per unit
FORCE_UNITS = {"N": 1e-3, "kN": 1.0, "kgf": 9.80665e-3, "lbf": 4.4482216152605e-3}
#: depth unit -> mm per unit
DEPTH_UNITS = {"mm": 1.0, "in": 25.4}

INCH_DEPTH_BOUND_MM = 0.5
IMPLAUSIBLE_CBR_PERCENT = 1000.0

_FORCE_SPELLINGS = {"n": "N", "newton": "N", "newtons": "N", "kn": "kN", "kilonewton": "kN", "kilonewtons": "kN",
                    "kgf": "kgf", "kg": "kgf", "kp": "kgf", "lbf": "lbf", "lb": "lbf", "lbs": "lbf"}
_DEPTH_SPELLINGS = {"mm": "mm", "millimetre": "mm", "millimetres": "mm", "millimeter": "mm", "millimeters": "mm",
                    "in": "in", "inch": "in", "inches": "in", '"': "in"}

# base names of the columns, longest first (so "penetration_force" is not read as "penetration")
_DEPTH_BASES = ("penetration_depth", "penetration", "depth")
_FORCE_BASES = ("penetration_force", "force", "load")


class UnitError(ValueError):
    """An unknown unit; the message names it and the accepted ones."""


def normalise_force_unit(text: str) -> str:
    """'N', 'kN', 'kgf' or 'lbf' for a spelling of a force unit (case-insensitive)."""
    unit = _FORCE_SPELLINGS.get(str(text).strip().lower())
    if unit is None:
        raise UnitError(f"unknown force unit {text!r}; accepted: {', '.join(FORCE_UNITS)}")
    return unit


def normalise_depth_unit(text: str) -> str:
    """'mm' or 'in' for a spelling of a depth unit (case-insensitive)."""
    unit = _DEPTH_SPELLINGS.get(str(text).strip().lower())
    if unit is None:
        raise UnitError(f"unknown depth unit {text!r}; accepted: {', '.join(DEPTH_UNITS)}")
    return unit


def force_factor_kN(unit: str) -> float:
    """kN per ``unit``."""
    return FORCE_UNITS[normalise_force_unit(unit)]


def depth_factor_mm(unit: str) -> float:
    """mm per ``unit``."""
    return DEPTH_UNITS[normalise_depth_unit(unit)]


def parse_column(cell: str):
    """What a header cell names: ``(kind, unit, unknown_unit)``.

    ``kind`` is ``"depth"``, ``"force"`` or None (another column); ``unit`` the normalised
    unit named in the cell, or None when it names none (``depth``, ``Force``);
    ``unknown_unit`` the text after a depth or force name that is no unit known here
    (then ``kind`` is None), else None. Accepted forms: ``name``, ``name_unit``,
    ``name unit``, ``name (unit)``, ``name [unit]``, ``name in unit``; names ``depth``,
    ``penetration``, ``penetration_depth``, ``force``, ``load``, ``penetration_force``
    (case-insensitive, spaces and hyphens as underscores).
    """
    text = re.sub(r"[\s\-]+", "_", str(cell).strip().lower())
    for kind, bases, spellings in (("depth", _DEPTH_BASES, _DEPTH_SPELLINGS),
                                   ("force", _FORCE_BASES, _FORCE_SPELLINGS)):
        for base in bases:
            if text == base:
                return kind, None, None
            if not text.startswith(base):
                continue
            rest = text[len(base):]
            if not rest or rest[0] not in "_([":
                continue
            rest = rest.strip("_")
            if rest.startswith("in_") and rest[3:].strip("()[]_") in spellings:  # "depth in mm"
                rest = rest[3:]
            unit_text = rest.strip("()[]_")
            if unit_text in spellings:
                unit = spellings[unit_text]
                return kind, unit, None
            if kind == "depth" and base == "penetration" and unit_text.startswith(("depth", "force")):
                continue  # "penetration_depth_xx" / "penetration_force_xx": the longer base decides
            return None, None, unit_text
    return None, None, None


_DECIMAL_COMMA = re.compile(r"^[+-]?\d*,\d+([eE][+-]?\d+)?$")


def parse_decimal(cell: str) -> tuple[float, bool]:
    """``(value, used_decimal_comma)`` of a cell: '0.5', '1e3', or with a decimal comma '0,5'.

    Raises ValueError when the cell is not a number in either form.
    """
    try:
        return float(cell), False
    except ValueError:
        if _DECIMAL_COMMA.match(cell.strip()):
            return float(cell.strip().replace(",", ".")), True
        raise
