"""The candidate table of the diagnosis: physics (or lab effects) the baseline model may leave out.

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

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

__all__ = ["Candidate", "BaseSetup", "RunSetup", "CANDIDATES", "candidate_table", "get_candidates"]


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
    that returns ``[(values dict, transform)]`` (a :mod:`taichi_cbr.lab.transforms` transform).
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

    @property
    def fitted_name(self) -> str:
        return self.fitted_as or self.parameter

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
                "k": self.k, "fitting": self.fitting, "fitted_as": self.fitted_name,
                "grid": list(self.values(base)) if base is not None and self.simulated else None}


# ----------------------------------------------------------------------------- setups
def _stiffness_mapping(base: BaseSetup, factor: float) -> dict:
    classes = base.spec.size_classes(stiffness=base.params.ball_stiffness_N_per_m)
    return {c.d_min_mm: factor * c.kn_N_per_m for c in classes}


def _stiffness(value, base):
    return RunSetup(base.spec, base.protocol, base.params.with_values(
        {"ball_stiffness_N_per_m": _stiffness_mapping(base, value)}), base.penetration, base.crushing, True)


def _rolling(value, base):
    if base.params.contact_model == "rolling":
        params = base.params.with_values({"rolling_friction": value})
    else:
        params = base.params.with_values({"contact_model": "rolling", "rolling_friction": value})
    return RunSetup(base.spec, base.protocol, params, base.penetration, base.crushing, True)


def _rolling_grid(base):
    if base.params.contact_model == "rolling":  # re-fit around the baseline's value
        mu = float(base.params.contact["rolling_friction"])
        return tuple(sorted({min(max(mu * f, 0.02), 0.5) for f in (1 / 3, 3)} - {mu}))
    return (0.02, 0.08, 0.2, 0.5)


def _rolling_base(base):
    return float(base.params.contact["rolling_friction"]) if base.params.contact_model == "rolling" else None


def _hertz(value, base):
    if base.params.contact_model == "hertz":
        params = base.params.with_values({"shear_modulus_Pa": value})
    else:
        params = base.params.with_values({"contact_model": "hertz", "shear_modulus_Pa": value})
    return RunSetup(base.spec, base.protocol, params, base.penetration, base.crushing, True)


def _hertz_base(base):
    return float(base.params.contact["shear_modulus_Pa"]) if base.params.contact_model == "hertz" else None


def _crushing(value, base):
    from taichi_cbr.engine.crushing import CrushingConfig

    crushing = replace(base.crushing or CrushingConfig(), sigma0_Pa=value)
    return RunSetup(base.spec, base.protocol, base.params, base.penetration, crushing, True)


def _wall_friction(value, base):
    return RunSetup(base.spec, base.protocol, base.params.with_values({"wall_friction": value}), base.penetration,
                    base.crushing, True)


def _density(value, base):
    spec = replace(base.spec, porosity=float(base.spec.porosity) + value)
    return RunSetup(spec, base.protocol, base.params, base.penetration, base.crushing, False)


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


CANDIDATES: tuple[Candidate, ...] = (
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
    Candidate("crushing", "particle crushing", "sigma0_Pa", "Pa", 5e5, 2e7, True, "penetration",
              {"late_curvature": -1, "load_drops": 1, "ratio_5_2.5": -1}, False, True,
              "CrushingConfig sigma0 1e6, 3e6, 1e7 Pa (Weibull m as the baseline's) on the baseline's specimens "
              "+ force factor", grid=(1e6, 3e6, 1e7), setup=_crushing,
              baseline_of=lambda base: None if base.crushing is None else float(base.crushing.sigma0_Pa)),
    Candidate("wall_friction", "mould-wall friction", "wall_friction", "-", 0.1, 1.0, False, "penetration",
              {"late_curvature": 1, "log_level": 1}, True, True,
              "wall friction during surcharge and penetration 0.1, baseline, 1.0 on the baseline's specimens "
              "+ force factor", grid=(0.1, 1.0), setup=_wall_friction,
              baseline_of=lambda base: float(base.params.wall_friction)),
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
)


def get_candidates(names=None) -> tuple[Candidate, ...]:
    """The candidates named (all when None); an unknown name is a ValueError listing the known ones."""
    if names is None:
        return CANDIDATES
    known = {c.name: c for c in CANDIDATES}
    out = []
    for n in names:
        if n not in known:
            raise ValueError(f"unknown candidate {n!r}; choose from {', '.join(known)}")
        out.append(known[n])
    return tuple(out)


def candidate_table(base: BaseSetup | None = None) -> list[dict]:
    """Every candidate as a plain dict (for diagnosis.json and the docs)."""
    return [c.row(base) for c in CANDIDATES]
