"""Parameters declared once: a dataclass field that carries its unit, allowed range or
choices, the stage of the test it acts in and a one-line description.

Every parameter object of a run (:class:`~taichi_cbr.lab.params.MicroParameters`, the contact
models' parameters, the forming and penetration options) declares its fields with
:func:`declared`; :func:`check_declared` validates an instance from those declarations, and
the parameter registry (:mod:`taichi_cbr.lab.registry`) lists them for the CLI (``--set``),
calibration, sweeps and the diagnosis.

Stages: ``"forming"`` (acts while the specimen is made), ``"penetration"`` (surcharge and
indenter), ``"both"``, ``"post-processing"`` (applied to the force-depth curve, no simulation).
"""

from __future__ import annotations

import dataclasses
import math

STAGES = ("forming", "penetration", "both", "post-processing")


@dataclasses.dataclass(frozen=True)
class Declaration:
    """What a parameter is: unit, allowed values, stage, description (see :func:`declared`)."""

    unit: str
    stage: str
    doc: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    optional: bool = False  # None is allowed (meaning given in ``doc``)

    def allowed(self) -> str:
        """The allowed values as text, e.g. ``[0, 1]``, ``(0, 1e12] Pa`` or ``one of linear, rolling``."""
        if self.choices is not None:
            text = "one of " + ", ".join(str(c) for c in self.choices)
        else:
            lo = "-inf" if self.low is None else f"{self.low:g}"
            hi = "inf" if self.high is None else f"{self.high:g}"
            text = f"{'(' if self.low_open or self.low is None else '['}{lo}, {hi}{')' if self.high_open or self.high is None else ']'}"
            if self.unit and self.unit != "-":
                text += f" {self.unit}"
        return text + (" or None" if self.optional else "")

    def check(self, name: str, value):
        """``value`` converted (float, or the choice) if allowed, else ValueError naming ``name`` and the range."""
        if value is None and self.optional:
            return None
        if self.choices is not None:
            if value not in self.choices:
                raise ValueError(f"{name} must be {self.allowed()}, got {value!r}")
            return value
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if ok and self.low is not None:
            ok = value > self.low if self.low_open else value >= self.low
        if ok and self.high is not None:
            ok = value < self.high if self.high_open else value <= self.high
        if not ok:
            raise ValueError(f"{name} must be a number in {self.allowed()}, got {value!r}")
        return float(value)


def declared(default, *, unit: str, stage: str, doc: str, low=None, high=None, low_open=False, high_open=False,
             choices=None, optional=False):
    """A dataclass field with its :class:`Declaration` in the field's metadata."""
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    decl = Declaration(unit, stage, doc, low, high, low_open, high_open,
                       tuple(choices) if choices is not None else None, optional)
    return dataclasses.field(default=default, metadata={"declaration": decl})


def declarations(cls_or_obj) -> dict[str, Declaration]:
    """Field name -> :class:`Declaration` of the declared fields of a dataclass (class or instance)."""
    return {f.name: f.metadata["declaration"] for f in dataclasses.fields(cls_or_obj) if "declaration" in f.metadata}


def check_declared(obj) -> None:
    """Validate every declared field of the frozen dataclass ``obj`` (and store the converted value)."""
    for name, decl in declarations(obj).items():
        object.__setattr__(obj, name, decl.check(name, getattr(obj, name)))
