"""Parameters declared once: a dataclass field that carries its unit, allowed range or
choices, the stage of the test it acts in and a one-line description.

Every parameter object of a run (:class:`~taichi_cbr.lab.params.MicroParameters`, the contact
models' parameters, the forming and penetration options) declares its fields with
:func:`declared`; :func:`check_declared` validates an instance from those declarations, and
the parameter registry (:mod:`taichi_cbr.lab.registry`) lists them for the CLI (``--set``),
calibration, sweeps and the diagnosis.

A declaration may also say how calibration searches the parameter (``scale``: ``"log"`` or
``"linear"``, ``coarse``: the values of the coarse sweep, ``step``: the step of the ``steps``
refinement), the other names it is known by (``aliases``: older or shorter names, and CLI
flags, which are read as the parameter and say its name on stderr when used), the value at which
its effect is absent (``off``: a rolling or twisting friction of 0) and, for a property a real
stone can differ in, how the diagnosis tries it as a candidate (``candidate``: a
:class:`Candidacy`; :mod:`taichi_cbr.studies.candidates` makes the candidate of it).

Stages: ``"forming"`` (acts while the specimen is made), ``"penetration"`` (surcharge and
indenter), ``"both"``, ``"post-processing"`` (applied to the force-depth curve, no simulation).
"""

from __future__ import annotations

import dataclasses
import math

STAGES = ("forming", "penetration", "both", "post-processing")
#: the stages a candidate of the diagnosis acts in: ``penetration`` penetrates the baseline's formed
#: specimens with the changed value, ``forming`` forms new specimens with it (the same seeds)
CANDIDATE_STAGES = ("penetration", "forming")


@dataclasses.dataclass(frozen=True)
class Candidacy:
    """How the diagnosis tries a parameter as a candidate (docs/diagnosis.md, section 3).

    name: the candidate's name (``--candidate NAME``); effect: what it is, in words; grid: the
    simulated values (2-3; the baseline's own value is a node too where it lies in the range);
    low, high: the range the fit searches; stage: ``penetration`` or ``forming``
    (:data:`CANDIDATE_STAGES`); signature: feature -> +1 / -1, how the recording departs from the
    baseline when the effect is there (a two-sided one: when the value is higher;
    :data:`taichi_cbr.studies.signatures.FEATURES`; empty where nothing is known: the candidate
    is then ranked as matching 0); log: the range is searched
    in log scale; two_sided: the stone may differ either way from the baseline; free_scale: a
    common force factor is fitted with it (the re-fitted stiffness it trades off with); default:
    in the default set of a diagnosis (else tried only when named).
    """

    name: str
    effect: str
    grid: tuple
    low: float
    high: float
    stage: str
    signature: tuple = ()  # (feature, direction) pairs; a mapping is accepted
    log: bool = False
    two_sided: bool = True
    free_scale: bool = True
    default: bool = False

    def __post_init__(self):
        if self.stage not in CANDIDATE_STAGES:
            raise ValueError(f"candidate {self.name}: stage must be one of {CANDIDATE_STAGES}, got {self.stage!r}")
        grid = tuple(float(v) for v in self.grid)
        if not 1 <= len(grid) <= 3 or not all(self.low <= v <= self.high for v in grid):
            raise ValueError(f"candidate {self.name}: the grid must be 1-3 values in {self.low:g}-{self.high:g}, "
                             f"got {self.grid!r}")
        signature = self.signature.items() if hasattr(self.signature, "items") else self.signature
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "signature", tuple((str(k), int(d)) for k, d in signature))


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
    scale: str | None = None  # "log" or "linear": how calibration searches it (None: not calibrated)
    coarse: tuple = ()  # calibration's coarse sweep
    step: float | None = None  # calibration's step (the ``steps`` refinement)
    aliases: tuple = ()  # other names it is known by (the one it begins with: its name without the unit)
    off: float | None = None  # the value at which its effect is absent (None: it has none)
    candidate: Candidacy | None = None  # how the diagnosis tries it (None: it is no candidate)

    @property
    def options(self) -> tuple | None:
        """The allowed choices (a callable ``choices`` is asked each time: a catalogue that grows)."""
        return tuple(self.choices()) if callable(self.choices) else self.choices

    def allowed(self) -> str:
        """The allowed values as text, e.g. ``[0, 1]``, ``(0, 1e12] Pa`` or ``one of linear, rolling``."""
        if self.options is not None:
            text = "one of " + ", ".join(str(c) for c in self.options)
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
            if value not in self.options:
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
             choices=None, optional=False, scale=None, coarse=(), step=None, aliases=(), off=None, candidate=None):
    """A dataclass field with its :class:`Declaration` in the field's metadata (``choices``: a
    sequence, or a zero-argument callable returning one; ``candidate``: a :class:`Candidacy`)."""
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    if scale not in (None, "log", "linear"):
        raise ValueError(f"scale must be 'log', 'linear' or None, got {scale!r}")
    if candidate is not None and not isinstance(candidate, Candidacy):
        raise ValueError(f"candidate must be a Candidacy, got {candidate!r}")
    if choices is not None and not callable(choices):
        choices = tuple(choices)
    decl = Declaration(unit, stage, doc, low, high, low_open, high_open, choices, optional, scale,
                       tuple(float(v) for v in coarse), step, tuple(aliases),
                       None if off is None else float(off), candidate)
    return dataclasses.field(default=default, metadata={"declaration": decl})


def declarations(cls_or_obj) -> dict[str, Declaration]:
    """Field name -> :class:`Declaration` of the declared fields of a dataclass (class or instance)."""
    return {f.name: f.metadata["declaration"] for f in dataclasses.fields(cls_or_obj) if "declaration" in f.metadata}


def short_name(name: str, decl: Declaration) -> str:
    """The name of parameter ``name`` without its unit: its alias that ``name`` begins with
    (``ball_stiffness`` for ``ball_stiffness_N_per_m``), else ``name`` (calibration's and sweeps' name)."""
    for alias in decl.aliases:
        if name.startswith(alias + "_"):
            return alias
    return name


def check_declared(obj) -> None:
    """Validate every declared field of the frozen dataclass ``obj`` (and store the converted value)."""
    for name, decl in declarations(obj).items():
        object.__setattr__(obj, name, decl.check(name, getattr(obj, name)))
