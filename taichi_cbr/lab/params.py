"""Micro-parameters of the virtual specimen (paper Table 2-3) and its contact model, frozen and validated."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace

from taichi_cbr.core import catalogue
from taichi_cbr.core.declarations import Candidacy, check_declared, declared

#: gravity of the virtual test [m/s^2] (Hu et al., Materials 2023, 16(1), 363, section 3.2.2): the
#: balls fall and settle under it (the surcharge's load blocks weigh 9.81 m/s^2 x their mass,
#: lab.penetration.G)
GRAVITY_M_S2 = 9.8
#: the contact models a run can choose (the catalogue's compositions, asked each time: a law
#: registered later is a choice too)
CONTACT_MODEL_NAMES = catalogue.contact_models
#: the contact model of a run unless told otherwise: linear spheres with rolling resistance, the
#: crushed-stone default (docs/validation.md, "A virtual crushed stone"); the paper's model is "linear"
DEFAULT_CONTACT_MODEL = "rolling"
#: the contact model of a parameter file that names none (its values are the linear model's)
UNNAMED_CONTACT_MODEL = "linear"


def _positive(name: str, value) -> float:
    if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class MicroParameters:
    """Contact micro-parameters and the contact model of a run.

    ball_stiffness_N_per_m: ball kn = ks [N/m]: None = the paper's Table 3 value per size class;
        one number for every class; or a mapping lower sieve size (mm) -> value.
    ball_shear_ratio: ks / kn of the balls (paper: 1).
    ball_friction: ball friction coefficient (paper 0.5).
    wall_stiffness_N_per_m: wall kn = ks (paper 1e10 N/m).
    wall_friction: wall friction coefficient (paper 0.7).
    density_kg_m3: particle density (limestone 2700).
    contact_model: the contact model of every contact (:mod:`taichi_cbr.contact`).
    contact: values of the contact model's own parameters by name (see its ``Parameters``
        class, e.g. ``{"rolling_friction": 0.3}``); those not given take the model's defaults
        (the stored mapping holds every parameter of the model).
    """

    ball_stiffness_N_per_m: float | Mapping | None = declared(
        None, unit="N/m", stage="both", low=0.0, low_open=True, optional=True,
        doc="ball kn = ks; None: the paper's Table 3 value per size class",
        scale="log", coarse=(2e5, 2e6, 2e7, 2e8), step=0.05e7, aliases=("ball_stiffness", "stiffness"))
    # a higher ks / kn stiffens the elastic start of the curve and the level with it
    ball_shear_ratio: float = declared(1.0, unit="-", stage="both", low=0.0, low_open=True, doc="ball ks / kn",
                                       candidate=Candidacy("shear_ratio", "ball shear stiffness ratio ks / kn",
                                                           (0.25, 0.5), 0.1, 1.0, "penetration", log=True,
                                                           signature={"initial_slope_kN_per_mm": 1, "log_level": 1}))
    # more friction: a stronger packing whose force keeps rising (as wall friction, on every contact)
    ball_friction: float = declared(0.5, unit="-", stage="both", low=0.0, high=10.0, doc="ball friction coefficient",
                                    scale="linear", coarse=(0.1, 0.3, 0.5, 0.7, 0.9), step=0.05, aliases=("friction",),
                                    candidate=Candidacy("ball_friction", "ball friction", (0.25, 0.9), 0.1, 1.0,
                                                        "penetration", signature={"log_level": 1, "ratio_5_2.5": 1}))
    wall_stiffness_N_per_m: float = declared(1e10, unit="N/m", stage="both", low=0.0, low_open=True,
                                             doc="wall kn = ks", scale="log", coarse=(1e8, 1e9, 1e10, 1e11),
                                             aliases=("wall_stiffness",))
    wall_friction: float = declared(0.7, unit="-", stage="both", low=0.0, high=10.0, doc="wall friction coefficient",
                                    scale="linear", coarse=(0.1, 0.3, 0.5, 0.7, 0.9), step=0.05,
                                    candidate=Candidacy("wall_friction", "mould-wall friction", (0.1, 1.0), 0.1, 1.0,
                                                        "penetration", signature={"late_curvature": 1, "log_level": 1},
                                                        default=True))
    # the balls' mass is the formed specimen's: another density forms its own; in a quasi-static test
    # it acts through the self-weight alone, no signature is known
    density_kg_m3: float = declared(2700.0, unit="kg/m^3", stage="both", low=0.0, low_open=True,
                                    doc="particle density", aliases=("density",),
                                    candidate=Candidacy("particle_density", "particle density", (2300.0, 3100.0),
                                                        2000.0, 3200.0, "forming"))
    contact_model: str = declared(DEFAULT_CONTACT_MODEL, unit="", stage="both", choices=CONTACT_MODEL_NAMES,
                                  doc="contact model: rolling (linear + rolling resistance, the default), linear "
                                      "(the paper's), hertz, or NORMAL+ROLLING (e.g. hertz+rolling)")
    contact: Mapping = field(default_factory=dict)
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        k = self.ball_stiffness_N_per_m
        if isinstance(k, Mapping):
            for size, value in k.items():
                _positive(f"ball_stiffness_N_per_m[{size}]", value)
            object.__setattr__(self, "ball_stiffness_N_per_m", None)  # the declarations check the others
            try:
                check_declared(self)
            finally:
                object.__setattr__(self, "ball_stiffness_N_per_m", k)
        else:
            check_declared(self)
        self._check_contact()

    def _check_contact(self) -> None:
        if not isinstance(self.contact, Mapping):
            raise ValueError(f"contact must be a mapping of {self.contact_model} parameter names to values, "
                             f"got {self.contact!r}")
        # validated, and stored whole (every parameter of the model) so that equal runs compare equal
        object.__setattr__(self, "contact", asdict(self.contact_parameters()))

    def contact_parameters(self):
        """The contact model's parameter object (its defaults where :attr:`contact` is silent)."""
        from taichi_cbr.contact import parameters_class
        from taichi_cbr.core.declarations import declarations

        cls = parameters_class(self.contact_model)
        known = declarations(cls)
        unknown = [name for name in self.contact if name not in known]
        if unknown:
            raise ValueError(f"{unknown[0]} is not a parameter of contact model {self.contact_model!r}"
                             f" (its parameters: {', '.join(known) or 'none'})")
        return cls(**self.contact)

    def with_values(self, values: Mapping) -> "MicroParameters":
        """A copy with ``values`` (field names, or the contact model's parameter names) replaced."""
        fields = {k: v for k, v in values.items() if k in self.to_dict() and k not in ("contact_parameters",)}
        contact = {k: v for k, v in values.items() if k not in fields}
        if fields.get("contact_model", self.contact_model) != self.contact_model:
            return replace(self, **fields, contact=contact)  # another model: its defaults, then ``contact``
        return replace(self, **fields, contact={**self.contact, **contact})

    def to_dict(self) -> dict:
        k = self.ball_stiffness_N_per_m
        return {
            "ball_stiffness_N_per_m": dict(k) if isinstance(k, Mapping) else k,
            "ball_shear_ratio": self.ball_shear_ratio,
            "ball_friction": self.ball_friction,
            "wall_stiffness_N_per_m": self.wall_stiffness_N_per_m,
            "wall_friction": self.wall_friction,
            "density_kg_m3": self.density_kg_m3,
            "contact_model": self.contact_model,
            "contact_parameters": asdict(self.contact_parameters()),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> "MicroParameters":
        """Inverse of :meth:`to_dict`; a dict that names no contact model is read as one of
        :data:`UNNAMED_CONTACT_MODEL` (the linear model)."""
        d = dict(data)
        d.setdefault("contact_model", UNNAMED_CONTACT_MODEL)
        contact = d.pop("contact_parameters", None) or {}
        known = {k: v for k, v in d.items() if k in {f for f in cls.__dataclass_fields__} and k not in ("extra",)}
        return cls(**known, contact=contact)
