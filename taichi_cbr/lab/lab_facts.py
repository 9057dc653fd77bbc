"""What the lab knows about a recorded test: the facts a recording may carry.

A recording states its test's facts in ``# key: value`` comment lines of the CSV (read by
:func:`taichi_cbr.lab.recording.read_recording` into ``Recording.comments``) or in a sidecar
file beside it, ``<recording>.json`` or ``<recording>.toml``, with the same keys (the sidecar
wins where both give a key). Every key is optional; an unknown key is kept as a comment. Known
keys, their units and allowed ranges (:data:`FACTS`):

=====================  =========  ==============================================================
key                    unit       meaning
=====================  =========  ==============================================================
standard               -          gbt50123 or astm-d1883
piston_diameter_mm     mm         the piston's diameter, 10-100
rate_mm_per_min        mm/min     the lab's penetration rate, (0, 100]
dry_density_g_cm3      g/cm^3     the specimen's dry density, (0, 3]
grain_density_g_cm3    g/cm^3     the particle (grain) density, [1.5, 4]
porosity               -          1 - dry density / grain density, (0, 1)
surcharge_mass_kg      kg         the surcharge load blocks, [0, 50]
lubricated             yes/no     the mould's wall greased or lined
soaked                 yes/no     the specimen soaked before the test
compaction             -          e.g. "98 blows x 3 layers"
specimen               -          which parallel specimen, e.g. "2 of 3"
=====================  =========  ==============================================================

The porosity is the stated one, or 1 - dry / grain density when both densities are stated
(both given and disagreeing by more than 0.01 is an error that names the three values).

A lab's rate (1 mm/min in GB/T 50123 and ASTM D1883, 1 mm/s in the reference paper's lab) is
the rate of a quasi-static test: the simulator's default penetration speed is quasi-static
too (the same inertial number, docs/validation.md), so the stated rate does not set the
virtual speed; it is recorded with the diagnosis.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

#: key -> (kind, low, high, low_open, unit, meaning); kind: "number", "yes/no", "text", or a
#: tuple of the allowed words
FACTS = {
    "standard": (("gbt50123", "astm-d1883"), None, None, False, "", "the standard of the test"),
    "piston_diameter_mm": ("number", 10.0, 100.0, False, "mm", "the piston's diameter"),
    "rate_mm_per_min": ("number", 0.0, 100.0, True, "mm/min", "the lab's penetration rate"),
    "dry_density_g_cm3": ("number", 0.0, 3.0, True, "g/cm^3", "the specimen's dry density"),
    "grain_density_g_cm3": ("number", 1.5, 4.0, False, "g/cm^3", "the particle (grain) density"),
    "porosity": ("number", 0.0, 1.0, True, "", "1 - dry density / grain density"),
    "surcharge_mass_kg": ("number", 0.0, 50.0, False, "kg", "the surcharge load blocks"),
    "lubricated": ("yes/no", None, None, False, "", "the mould's wall greased or lined"),
    "soaked": ("yes/no", None, None, False, "", "the specimen soaked before the test"),
    "compaction": ("text", None, None, False, "", "blows x layers, or the method"),
    "specimen": ("text", None, None, False, "", "which parallel specimen"),
}
#: the stated porosity and the one of the two densities may differ by this much
POROSITY_AGREEMENT = 0.01
_YES = {"yes", "true", "1", "y"}
_NO = {"no", "false", "0", "n"}


class LabFactsError(ValueError):
    """A fact that cannot be read; names the file, the key, the value and the allowed range."""


@dataclass(frozen=True)
class LabFacts:
    """The facts of one recorded test (None where not stated); ``source``: where each came from."""

    values: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)
    other: dict = field(default_factory=dict)

    def get(self, key: str):
        return self.values.get(key)

    @property
    def porosity(self) -> float | None:
        """The stated porosity, or 1 - dry / grain density when both densities are stated."""
        if self.values.get("porosity") is not None:
            return self.values["porosity"]
        dry, grain = self.values.get("dry_density_g_cm3"), self.values.get("grain_density_g_cm3")
        return None if dry is None or grain is None else 1.0 - dry / grain

    def to_dict(self) -> dict:
        return {"values": dict(self.values), "porosity": self.porosity, "source": dict(self.source),
                "other": dict(self.other)}


def _allowed(key: str) -> str:
    kind, lo, hi, low_open, unit, _ = FACTS[key]
    if isinstance(kind, tuple):
        return "one of " + ", ".join(kind)
    if kind == "yes/no":
        return "yes or no"
    if kind == "text":
        return "one line of text"
    return f"a number in {'(' if low_open else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")


def parse_fact(key: str, value, where: str):
    """The value of fact ``key`` read from ``value`` (text or a number), checked against its range."""
    kind, lo, hi, low_open, _, _ = FACTS[key]
    text = str(value).strip()
    bad = LabFactsError(f"{where}: {key} = {text!r} must be {_allowed(key)}")
    if isinstance(kind, tuple):
        if text.lower() not in kind:
            raise bad
        return text.lower()
    if kind == "yes/no":
        if isinstance(value, bool):
            return value
        if text.lower() in _YES:
            return True
        if text.lower() in _NO:
            return False
        raise bad
    if kind == "text":
        if not text or any(not c.isprintable() for c in text):
            raise bad
        return text
    try:
        number = float(text)
    except ValueError:
        raise bad from None
    if not math.isfinite(number) or not ((lo < number) if low_open else (lo <= number)) or number > hi:
        raise bad
    return number


def _sidecar(path: Path) -> tuple[dict, str] | None:
    for suffix in (".json", ".toml"):
        side = path.with_name(path.name + suffix)
        if side.is_file():
            try:
                if suffix == ".json":
                    data = json.loads(side.read_text(encoding="utf-8"))
                else:
                    import tomllib

                    data = tomllib.loads(side.read_text(encoding="utf-8"))
            except (ValueError, OSError) as exc:
                raise LabFactsError(f"{side}: not a readable {suffix[1:].upper()} file of facts ({exc})") from None
            if not isinstance(data, dict):
                raise LabFactsError(f"{side}: the facts must be a table of key = value")
            return data, str(side)
    return None


def read_lab_facts(path, comments: dict | None = None) -> LabFacts:
    """The facts of the recording at ``path``: its ``# key: value`` comments (``comments``, as
    ``Recording.comments`` holds them; None = read the recording) and its sidecar file."""
    path = Path(path)
    if comments is None:
        from taichi_cbr.lab.recording import read_recording

        comments = read_recording(path).comments
    found: dict = {}
    for key, value in (comments or {}).items():
        found[str(key).strip().lower()] = (value, f"{path} (# {key})")
    side = _sidecar(path)
    if side is not None:
        data, where = side
        for key, value in data.items():
            found[str(key).strip().lower()] = (value, f"{where} ({key})")
    values, source, other = {}, {}, {}
    for key, (value, where) in found.items():
        if key in FACTS:
            values[key] = parse_fact(key, value, where)
            source[key] = where
        else:
            other[key] = value
    stated, dry, grain = values.get("porosity"), values.get("dry_density_g_cm3"), values.get("grain_density_g_cm3")
    if stated is not None and dry is not None and grain is not None and abs(stated - (1 - dry / grain)) > POROSITY_AGREEMENT:
        raise LabFactsError(f"{path}: porosity {stated:g} and 1 - dry_density_g_cm3 / grain_density_g_cm3 = "
                            f"1 - {dry:g} / {grain:g} = {1 - dry / grain:.3f} disagree by more than "
                            f"{POROSITY_AGREEMENT:g}: correct one of them")
    return LabFacts(values, source, other)


def combined_porosity(facts: list[LabFacts]) -> float | None:
    """The mean porosity of parallel specimens' facts; None unless every one states it."""
    values = [f.porosity for f in facts]
    if not values or any(v is None for v in values):
        return None
    return float(sum(values) / len(values))
