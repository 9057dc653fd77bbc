"""The candidate table of the diagnosis: physics (or lab effects) the baseline model may leave out.

Two sources:

* the **registry** (:mod:`taichi_cbr.lab.registry`): every parameter a real stone can differ in
  carries a :class:`~taichi_cbr.core.declarations.Candidacy` in its declaration (its candidate's
  name, grid, range, stage, signature), and :func:`registry_candidates` makes the candidate of it:
  one :func:`with_parameter` sets it by name (a contact law's parameter on a baseline without
  that law adds the law to the composition), :func:`parameter_value` reads the baseline's value;
* **rows** written here for what no single parameter is: a factor on the per-class stiffness,
  the Hertz model, the specimen's porosity, a grading shifted finer or coarser, the indenter
  speed, and the lab effects (seating, frame compliance).

:func:`get_candidates` gives the default set of a diagnosis (the candidates whose ``default`` is
true: the table the benchmark suite scores) or the ones named (``"all"``: every candidate).

Each :class:`Candidate` names its parameter (a registry name, a transform's parameter, or a
factor on one), the range searched, the stage it acts in, the signature it is expected to
leave on the recording against the baseline (feature -> direction, see
:data:`taichi_cbr.studies.signatures.FEATURES`), and how it is fitted:

* ``penetration``: a grid of values, each run on every seed by penetrating the baseline's formed
  specimens (common random numbers; no forming); the fit interpolates the seed curves between
  the grid values.
* ``forming``: the same, but every grid value forms its own specimens (same seeds).
* ``post-processing``: a curve transform (:mod:`taichi_cbr.lab.transforms`) of the baseline's
  seed curves; no simulation.

``free_scale``: a common force factor is fitted with the candidate's own parameter (it stands
for the re-fitted ball stiffness, which trades off with the candidate's level: every simulated
candidate that changes the level along with the shape); the lab effects (seating, frame
compliance) fit one too: they do not trade off with a stiffness, but the recorded specimen's own
level differs from the seeds' mean by the seed scatter, and without a factor that difference
stays in their RMSE cut (docs/diagnosis.md, the `fast` suite). ``k`` counts the fitted
parameters (the factor included) for the criterion.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

__all__ = ["Candidate", "BaseSetup", "RunSetup", "CANDIDATES", "candidate_names", "candidate_table",
           "get_candidates", "registry_candidates", "with_parameter", "parameter_value"]


@dataclass(frozen=True)
class BaseSetup:
    """The baseline: specimen, FormingProtocol, MicroParameters, PenetrationConfig, crushing (None: off)."""

    spec: object
    protocol: object
    params: object
    penetration: object
    crushing: object = None


@dataclass(frozen=True)
class RunSetup:
    """What one grid value runs: the baseline with some inputs replaced; ``reuse``: penetrate
    the baseline's formed specimen (else form one with ``spec``, ``protocol``, ``params``)."""

    spec: object
    protocol: object
    params: object
    penetration: object
    crushing: object
    reuse: bool


@dataclass(frozen=True)
class Candidate:
    """One row of the candidate table (module docstring).

    name: identifier; effect: what it is in words; parameter: the registry name (or transform
    parameter) fitted; unit: its unit; low, high: the searched range; log: searched in log
    scale; stage: "penetration", "forming" or "post-processing"; signature: feature -> +1/-1
    (how the recording differs from the baseline when the effect is there); two_sided: the effect
    may act either way from the baseline; free_scale: a common force factor is fitted too;
    grid: the simulated values (None: from ``grid_for``); fitting: how it is fitted, in words;
    setup: the RunSetup of a simulated candidate at a value; transforms_for: the grid of a
    post-processing candidate, a function of the baseline's seed curves ``[(depth_mm, force_kN)]``
    that returns ``[(values dict, transform)]`` (a :mod:`taichi_cbr.lab.transforms` transform);
    default: in the default set of a diagnosis (:func:`get_candidates`).
    """

    name: str
    effect: str
    parameter: str
    unit: str
    low: float
    high: float
    log: bool
    stage: str
    signature: dict
    two_sided: bool
    free_scale: bool
    fitting: str
    grid: tuple | None = None
    setup: Callable | None = field(default=None, repr=False, compare=False)
    grid_for: Callable | None = field(default=None, repr=False, compare=False)
    extra_parameters: tuple = ()
    fitted_as: str | None = None  # the key of the fitted value in the results (default: parameter)
    transforms_for: Callable | None = field(default=None, repr=False, compare=False)
    default: bool = True
    # a sub-range of (low, high) a lab's fact favours (studies/lab_knowledge.py candidates_from_facts)
    prior_favoured: tuple | None = field(default=None, compare=False)

    @property
    def fitted_name(self) -> str:
        return self.fitted_as or self.parameter

    def prior_weights(self, values) -> np.ndarray:
        """The prior mass of each of the sorted ``values`` of its parameter: uniform on (low, high),
        in the log where it is searched in log scale, with :data:`~taichi_cbr.studies.evidence.FACT_PRIOR_MASS`
        on ``prior_favoured`` where a lab's fact favours a sub-range
        (:func:`~taichi_cbr.studies.evidence.grid_prior_weights`)."""
        from taichi_cbr.studies.evidence import grid_prior_weights

        to_u = (lambda v: np.log(np.asarray(v, float))) if self.log else (lambda v: np.asarray(v, float))
        favoured = None if self.prior_favoured is None else tuple(float(x) for x in to_u(self.prior_favoured))
        return grid_prior_weights(to_u(values), (float(to_u(self.low)), float(to_u(self.high))), favoured)

    def __post_init__(self):
        if self.stage not in ("penetration", "forming", "post-processing"):
            raise ValueError(f"{self.name}: stage must be penetration, forming or post-processing, got {self.stage!r}")
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"{self.name}: the range must go from a lower to a higher value, got {self.low}-{self.high}")
        if self.log and self.low <= 0:
            raise ValueError(f"{self.name}: a log range must be > 0, got {self.low}")
        for name, d in self.signature.items():
            if d not in (-1, 1):
                raise ValueError(f"{self.name}: signature direction of {name} must be +1 or -1, got {d!r}")
        if self.stage != "post-processing" and self.setup is None:
            raise ValueError(f"{self.name}: a simulated candidate needs a setup")
        if self.stage == "post-processing" and self.transforms_for is None:
            raise ValueError(f"{self.name}: a post-processing candidate needs transforms_for")

    @property
    def k(self) -> int:
        """Fitted parameters: its own (with any extra ones) and the force factor."""
        return 1 + len(self.extra_parameters) + (1 if self.free_scale else 0)

    @property
    def simulated(self) -> bool:
        return self.stage != "post-processing"

    def values(self, base: BaseSetup) -> tuple:
        """The grid values simulated for ``base``."""
        vals = self.grid_for(base) if self.grid_for is not None else self.grid
        return tuple(sorted(float(v) for v in vals))

    def baseline_value(self, base: BaseSetup):
        """The candidate's parameter in the baseline, when the baseline is a member of the family
        (its curves then serve as the grid node at that value); else None."""
        return None if self.baseline_of is None else self.baseline_of(base)

    baseline_of: Callable | None = field(default=None, repr=False, compare=False)

    def row(self, base: BaseSetup | None = None) -> dict:
        return {"name": self.name, "effect": self.effect, "parameter": self.parameter, "unit": self.unit,
                "range": [self.low, self.high], "scale": "log" if self.log else "linear", "stage": self.stage,
                "signature": dict(self.signature), "two_sided": self.two_sided, "free_force_scale": self.free_scale,
                "k": self.k, "fitting": self.fitting, "fitted_as": self.fitted_name, "default": self.default,
                "grid": list(self.values(base)) if base is not None and self.simulated else None}


# ----------------------------------------------------------------------------- a parameter by name
def _with_law_parameter(params, law: str, name: str, value):
    """``params`` with contact law ``law``'s parameter ``name`` at ``value``; a composition
    without the law gains it (a rolling law on linear: ``rolling``, on hertz: ``hertz+rolling``;
    a normal law replaces the normal one), the laws it keeps with the baseline's values, the new
    law's other parameters at their ``off`` value where they declare one (the rolling friction of
    a twisting candidate: 0), else at their defaults."""
    from taichi_cbr.core import catalogue
    from taichi_cbr.lab import registry

    normal, rolling = catalogue.composition(params.contact_model)
    if law in (normal, rolling):
        return params.with_values({name: value})
    model = catalogue.spell(law, rolling) if catalogue.law(law).kind == "normal" else catalogue.spell(normal, law)
    kept = {n: v for n, v in params.contact.items()
            if registry.entry(n).group.split(":", 1)[1] in catalogue.model_laws(model)}
    off = {n: e.declaration.off for n, e in registry.entries().items()
           if e.group == f"contact:{law}" and e.declaration.off is not None and n != name}
    return params.with_values({"contact_model": model, **kept, **off, name: value})


def with_parameter(base: BaseSetup, name: str, value, reuse: bool) -> RunSetup:
    """The baseline with the registered parameter ``name`` at ``value``: a MicroParameters field, a
    contact law's parameter (:func:`_with_law_parameter`), a CrushingConfig field (crushing on,
    the defaults for the rest, when the baseline has it off) or a FormingProtocol option."""
    from taichi_cbr.lab import registry

    group = registry.entry(name).group
    params, protocol, crushing = base.params, base.protocol, base.crushing
    if group == "micro":
        params = params.with_values({name: value})
    elif group.startswith("contact:"):
        params = _with_law_parameter(params, group.split(":", 1)[1], name, value)
    elif group == "crushing":
        from taichi_cbr.engine.crushing import CrushingConfig

        crushing = replace(crushing or CrushingConfig(), **{name: value})
    elif group == "forming":
        protocol = replace(protocol, **{name: value})
    else:
        raise ValueError(f"{name} is a parameter of group {group!r}, which a candidate cannot set")
    return RunSetup(base.spec, protocol, params, base.penetration, crushing, reuse)


def parameter_value(base: BaseSetup, name: str):
    """The baseline's value of the registered parameter ``name``, or None where the baseline has
    none (a contact law its composition lacks, crushing off, a value that is not a number)."""
    from taichi_cbr.core import catalogue
    from taichi_cbr.lab import registry

    group = registry.entry(name).group
    if group == "micro":
        value = getattr(base.params, name)
    elif group.startswith("contact:"):
        in_model = group.split(":", 1)[1] in catalogue.model_laws(base.params.contact_model)
        value = base.params.contact[name] if in_model else None
    elif group == "crushing":
        value = None if base.crushing is None else getattr(base.crushing, name)
    elif group == "forming":
        value = getattr(base.protocol, name)
    else:
        value = None
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _candidate_of(entry) -> Candidate:
    """The candidate a registry entry's :class:`~taichi_cbr.core.declarations.Candidacy` declares."""
    from taichi_cbr.studies.signatures import FEATURES

    c, name = entry.declaration.candidate, entry.name
    unknown = [f for f, _ in c.signature if f not in FEATURES]
    if unknown:
        raise ValueError(f"candidate {c.name} ({name}): unknown signature feature {unknown[0]!r}; the features: "
                         f"{', '.join(FEATURES)}")
    if entry.declaration.stage == "forming" and c.stage != "forming":
        raise ValueError(f"candidate {c.name}: {name} acts while the specimen is formed; its stage must be forming")
    reuse = c.stage == "penetration"
    where = ("on the baseline's specimens" if reuse else "every value re-forms its specimens (same seeds)")
    fitting = (f"{name} at {', '.join(f'{v:g}' for v in c.grid)} (and the baseline's value where it is in the range), "
               f"{where}{' + force factor' if c.free_scale else ''}; from the parameter registry")
    return Candidate(c.name, c.effect, name, entry.declaration.unit, c.low, c.high, c.log, c.stage, dict(c.signature),
                     c.two_sided, c.free_scale, fitting, grid=c.grid, default=c.default,
                     setup=lambda value, base: with_parameter(base, name, value, reuse),
                     baseline_of=lambda base: parameter_value(base, name))


def registry_candidates() -> tuple[Candidate, ...]:
    """A candidate for every registered parameter that declares a candidacy, in the registry's order."""
    from taichi_cbr.lab import registry

    return tuple(_candidate_of(e) for e in registry.entries().values() if e.declaration.candidate is not None)


# ----------------------------------------------------------------------------- setups of the rows
def _stiffness_mapping(base: BaseSetup, factor: float) -> dict:
    classes = base.spec.size_classes(stiffness=base.params.ball_stiffness_N_per_m)
    return {c.d_min_mm: factor * c.kn_N_per_m for c in classes}


def _stiffness(value, base):
    return RunSetup(base.spec, base.protocol, base.params.with_values(
        {"ball_stiffness_N_per_m": _stiffness_mapping(base, value)}), base.penetration, base.crushing, True)


def _rolling(value, base):
    return with_parameter(base, "rolling_friction", value, True)


def _rolling_base(base):
    return parameter_value(base, "rolling_friction")


def _rolling_grid(base):
    mu = _rolling_base(base)
    if mu is not None:  # re-fit around the baseline's value
        return tuple(sorted({min(max(mu * f, 0.02), 0.5) for f in (1 / 3, 3)} - {mu}))
    return (0.02, 0.08, 0.2, 0.5)


def _hertz(value, base):
    if base.params.contact_model == "hertz":
        params = base.params.with_values({"shear_modulus_Pa": value})
    else:
        params = base.params.with_values({"contact_model": "hertz", "shear_modulus_Pa": value})
    return RunSetup(base.spec, base.protocol, params, base.penetration, base.crushing, True)


def _hertz_base(base):
    return float(base.params.contact["shear_modulus_Pa"]) if base.params.contact_model == "hertz" else None


def _density(value, base):
    spec = replace(base.spec, porosity=float(base.spec.porosity) + value)
    return RunSetup(spec, base.protocol, base.params, base.penetration, base.crushing, False)


def _grading_shift(value, base):
    """Every sieve of the specimen's grading times ``value`` (> 1 coarser), each class keeping the
    baseline's ball stiffness (a mapping by the shifted lower sizes); forms its own specimens."""
    from taichi_cbr.lab.gradation import Gradation

    g = base.spec.gradation
    shifted = Gradation(f"{g.name} x{value:.4g}", tuple(s * value for s in g.sieve_mm), g.passing_percent)
    classes = base.spec.size_classes(stiffness=base.params.ball_stiffness_N_per_m)
    params = base.params.with_values({"ball_stiffness_N_per_m": {c.d_min_mm * value: c.kn_N_per_m for c in classes}})
    return RunSetup(replace(base.spec, gradation=shifted), base.protocol, params, base.penetration, base.crushing,
                    False)


def _speed(value, base):
    return RunSetup(base.spec, base.protocol, base.params, replace(base.penetration, speed_m_s=value),
                    base.crushing, True)


def baseline_speed(base):
    """The baseline's indenter speed [m/s] (the preset's quasi-static speed when none is set)."""
    return base.penetration.speed_for_density(base.params.density_kg_m3 * base.protocol.density_scaling)


def _speed_grid(base):
    if base.penetration.speed_m_s is not None:
        v = float(base.penetration.speed_m_s)
        return (max(v / 4, 0.002), min(v * 4, 0.5))
    # a quasi-static baseline: a slower test gives the same curve (a third of the speed moves the CBR
    # by 2-4 %, lab.penetration), so the nodes lie above it, where a rate effect can come from
    v0 = baseline_speed(base)
    return tuple(sorted({min(3 * v0, 0.5), min(10 * v0, 0.5)}))


def _seating_grid(curves) -> list:
    from taichi_cbr.lab.transforms import Seating

    return [({"shift_mm": float(s), "toe_mm": float(t)}, Seating(float(s), float(t)))
            for s in np.round(np.arange(0.0, 2.0001, 0.1), 3) for t in (0.0, 0.5, 1.0, 2.0)]


def _frame_compliance_grid(curves) -> list:
    from taichi_cbr.lab.transforms import FrameCompliance

    fmax = max(float(np.max([np.max(f) for _, f in curves])), 1e-9)
    return [({"compliance_mm_per_kN": float(v)}, FrameCompliance(float(v))) for v in np.linspace(0.0, 2.0 / fmax, 41)]


_ROWS: tuple[Candidate, ...] = (
    Candidate("ball_stiffness", "ball stiffness (re-fit)", "ball_stiffness_N_per_m (x factor on the baseline's "
              "per-class values)", "-", 0.1, 10.0, True, "penetration",
              {"log_level": 1, "initial_slope_kN_per_mm": 1}, True, False,
              "factor on every class's kn = ks; grid 0.2, 1 (baseline), 5 on the baseline's specimens",
              grid=(0.2, 5.0), setup=_stiffness, baseline_of=lambda base: 1.0, fitted_as="ball_stiffness_factor"),
    Candidate("rolling", "rolling resistance", "rolling_friction", "-", 0.02, 0.5, True, "penetration",
              {"ratio_5_2.5": 1, "late_curvature": 1, "log_level": 1}, False, True,
              "contact model rolling, rolling_friction on a log grid over 0.02-0.5 on the baseline's specimens "
              "(formed with the baseline's contact model) + force factor",
              setup=_rolling, grid_for=_rolling_grid, baseline_of=_rolling_base),
    Candidate("hertz", "Hertz-Mindlin contacts", "shear_modulus_Pa", "Pa", 1e9, 2e10, True, "penetration",
              {"initial_curvature": 1, "zero_offset_mm": 1}, False, True,
              "contact model hertz, shear modulus 2e9 and 2e10 Pa on the baseline's specimens + force factor",
              grid=(2e9, 2e10), setup=_hertz, baseline_of=_hertz_base),
    Candidate("density", "specimen density", "porosity (offset from the specimen's)", "-", -0.03, 0.03, False,
              "forming", {"log_level": -1}, True, False,
              "porosity offset -0.03, 0 (baseline), +0.03; every value re-forms its specimens (same seeds)",
              grid=(-0.03, 0.03), setup=_density, baseline_of=lambda base: 0.0, fitted_as="porosity_offset"),
    Candidate("speed", "penetration rate", "speed_m_s", "m/s", 0.002, 0.5, True, "penetration",
              {"load_drops": 1, "log_level": 1}, True, True,
              "indenter speed 3 and 10 x the preset's quasi-static speed (a quasi-static baseline), or 1/4 and 4 x "
              "the baseline's speed, on the baseline's specimens + force factor", grid_for=_speed_grid, setup=_speed,
              baseline_of=baseline_speed),
    # the lab effects fit a force factor too: the recorded specimen's own level differs from the
    # seeds' mean by the seed scatter (CV about 0.2 with `fast`), and a shift of the depth alone
    # cannot follow it (the nested test against the force factor alone keeps the factor honest)
    Candidate("seating", "seating offset", "shift_mm", "mm", 0.0, 2.0, False, "post-processing",
              {"zero_offset_mm": 1, "initial_curvature": 1}, False, True,
              "lab.transforms.Seating(shift_mm 0-2 mm, toe_mm 0-2 mm) applied to the baseline's seed curves "
              "+ force factor; grid search; no simulation", extra_parameters=("toe_mm",),
              transforms_for=_seating_grid),
    Candidate("frame_compliance", "frame compliance", "compliance_mm_per_kN", "mm/kN", 0.0, 1.0, False,
              "post-processing", {"zero_offset_mm": 1, "initial_slope_kN_per_mm": -1, "late_curvature": -1}, False,
              True, "lab.transforms.FrameCompliance(C) applied to the baseline's seed curves, C from 0 to "
                    "2 mm / (the baseline's largest force), + force factor; grid search; no simulation",
              transforms_for=_frame_compliance_grid),
    # a coarser grading: fewer, larger balls under the piston (the discrete contacts drop more load)
    Candidate("grading_shift", "a grading finer or coarser than stated", "grading factor (on every sieve size)", "-",
              0.7, 1.4, True, "forming", {"load_drops": 1}, True, True,
              "every sieve of the specimen's grading x 0.8, 1 (baseline), 1.25, each class keeping its ball "
              "stiffness; every value re-forms its specimens (same seeds) + force factor",
              grid=(0.8, 1.25), setup=_grading_shift, baseline_of=lambda base: 1.0, fitted_as="grading_factor",
              default=False),
)

#: the order of the candidates that came first (a tie of the signature match keeps it); the others follow
FIRST = ("ball_stiffness", "rolling", "hertz", "crushing", "wall_friction", "density", "speed", "seating",
         "frame_compliance")


@functools.cache
def _table() -> tuple[Candidate, ...]:
    """Every candidate: the rows and the registry's, in the order :data:`FIRST`, then the rows, then
    the registry's; a name given twice is an error."""
    rows, registered = _ROWS, registry_candidates()
    twice = sorted({c.name for c in rows} & {c.name for c in registered})
    if twice:
        raise ValueError(f"candidate {twice[0]!r} is both a row of the table and a registry candidate")
    order = {n: i for i, n in enumerate(FIRST)}
    return tuple(sorted(rows + registered, key=lambda c: order.get(c.name, len(FIRST) + (c in registered))))


def __getattr__(name):
    if name == "CANDIDATES":  # every candidate (built on first use: the registry imports the contact laws)
        return _table()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")





def get_candidates(names=None) -> tuple[Candidate, ...]:
    """The candidates named, in the order named (``"all"``: every candidate; None: the default set,
    those whose ``default`` is true); an unknown name is a ValueError listing the known ones."""
    table = _table()
    if names is None:
        return tuple(c for c in table if c.default)
    known = {c.name: c for c in table}
    out = []
    for n in names:
        if n == "all":
            out.extend(c for c in table if c not in out)
            continue
        if n not in known:
            raise ValueError(f"unknown candidate {n!r}; choose from {', '.join(known)} (or all)")
        if known[n] not in out:
            out.append(known[n])
    return tuple(out)


def candidate_names() -> tuple[str, ...]:
    """Every candidate's name and ``all`` (the choices of ``--candidate``)."""
    return (*(c.name for c in _table()), "all")


def candidate_table(base: BaseSetup | None = None) -> list[dict]:
    """Every candidate as a plain dict (for diagnosis.json and the docs)."""
    return [c.row(base) for c in _table()]
