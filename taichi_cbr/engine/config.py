"""Frozen, validated configuration of the DEM engine (units in every field name or docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from taichi_cbr.core import catalogue


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _finite(name: str, value: float) -> None:
    _require(isinstance(value, (int, float)) and math.isfinite(value), f"{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class EngineConfig:
    """Settings of one :class:`~taichi_cbr.engine.simulation.Simulation`.

    gravity_m_s2: gravitational acceleration vector [m/s^2].
    local_damping: Cundall local (non-viscous) damping coefficient in [0, 1); 0.7 as PFC for
        quasi-static work, 0 for energy-conserving tests.
    normal_damping_ratio: optional viscous normal dashpot as a fraction of critical damping, [0, 1).
    dt_s: time step [s]; ``None`` = ``dt_safety`` x the critical step estimate. A step above the
        critical estimate is refused.
    dt_safety: fraction of the critical step used when ``dt_s`` is None, (0, 1].
    verlet_skin_m: extra search distance of the Verlet neighbour list [m], kept fixed; ``None`` =
        ``skin_fraction`` x the smallest ball radius, adapted at each rebuild if ``adaptive_skin``.
    skin_fraction: see ``verlet_skin_m``, (0, 2]: the fixed skin, or the adaptive skin's largest.
    adaptive_skin: with ``verlet_skin_m`` None, shrink the skin (down to 0.01 smallest radii) while
        neighbour lists outlive twice their wanted life, and let it grow back (up to
        ``skin_fraction``) when they go stale before half of it: a smaller skin means fewer pairs
        to test every step and more rebuilds. Cost only: results do not depend on the skin (bit
        for bit).
    list_life_steps: the wanted life of a neighbour list [steps], >= 10; ``None`` = measured:
        the life at which rebuilding takes 3 % of the time (a rebuild costs about 25 steps of
        the dense 8000-ball bed, more where steps are cheap).
    neighbours_per_ball: initial neighbour-list capacity per ball; the list grows on demand.
    grow_buffers: grow full buffers (True) or raise :class:`~taichi_cbr.engine.simulation.BufferOverflowError`.
    max_grid_cells: upper bound on the neighbour-search grid size (cells are enlarged above it).
    contact_model: the contact model of every ball-ball and ball-wall contact, chosen once per
        simulation: one of :func:`taichi_cbr.core.catalogue.contact_models`, a normal law and an
        optional rolling law, ``"linear"`` (the paper's, eq. 1-4, 8-10), ``"rolling"`` (linear +
        type C rolling resistance), ``"hertz"`` (Hertz-Mindlin), ``"hertz+rolling"``, ...
    contact_parameters: the model's own parameters, an instance of its ``Parameters`` class
        (:func:`taichi_cbr.contact.parameters_class`: :class:`~taichi_cbr.contact.RollingParameters`,
        :class:`~taichi_cbr.contact.HertzParameters`, their composition for ``hertz+rolling``);
        ``None`` = the model's defaults.
    parallel_threshold: models with fewer balls step on one thread; larger ones on a team of
        all the CPU threads (measured on 2 cores: the team is 1.6x faster from 250 balls up).
    """

    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    local_damping: float = 0.7
    normal_damping_ratio: float = 0.0
    dt_s: float | None = None
    dt_safety: float = 0.3
    verlet_skin_m: float | None = None
    skin_fraction: float = 0.3
    adaptive_skin: bool = True
    list_life_steps: int | None = None
    neighbours_per_ball: int = 16
    grow_buffers: bool = True
    max_grid_cells: int = 4_000_000
    contact_model: str = "linear"
    contact_parameters: object = None
    parallel_threshold: int = 200
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        _require(len(self.gravity_m_s2) == 3, f"gravity_m_s2 must have 3 components, got {self.gravity_m_s2!r}")
        for g in self.gravity_m_s2:
            _finite("gravity_m_s2", g)
        _finite("local_damping", self.local_damping)
        _require(0.0 <= self.local_damping < 1.0, f"local_damping must be in [0, 1), got {self.local_damping}")
        _finite("normal_damping_ratio", self.normal_damping_ratio)
        _require(0.0 <= self.normal_damping_ratio < 1.0,
                 f"normal_damping_ratio must be in [0, 1), got {self.normal_damping_ratio}")
        if self.dt_s is not None:
            _finite("dt_s", self.dt_s)
            _require(self.dt_s > 0.0, f"dt_s must be > 0 s, got {self.dt_s}")
        _finite("dt_safety", self.dt_safety)
        _require(0.0 < self.dt_safety <= 1.0, f"dt_safety must be in (0, 1], got {self.dt_safety}")
        if self.verlet_skin_m is not None:
            _finite("verlet_skin_m", self.verlet_skin_m)
            _require(self.verlet_skin_m > 0.0, f"verlet_skin_m must be > 0 m, got {self.verlet_skin_m}")
        _require(0.0 < self.skin_fraction <= 2.0, f"skin_fraction must be in (0, 2], got {self.skin_fraction}")
        _require(self.list_life_steps is None or int(self.list_life_steps) >= 10,
                 f"list_life_steps must be None or >= 10, got {self.list_life_steps}")
        _require(int(self.neighbours_per_ball) >= 1, f"neighbours_per_ball must be >= 1, got {self.neighbours_per_ball}")
        _require(int(self.max_grid_cells) >= 1000, f"max_grid_cells must be >= 1000, got {self.max_grid_cells}")
        catalogue.check_contact_model(self.contact_model)
        if self.contact_parameters is not None:
            from taichi_cbr.contact import parameters_class

            wanted = parameters_class(self.contact_model)
            _require(isinstance(self.contact_parameters, wanted),
                     f"contact_parameters of contact_model {self.contact_model!r} must be a {wanted.__name__}, "
                     f"got {type(self.contact_parameters).__name__}")

    def contact_parameter_values(self) -> dict:
        """The contact model's parameters as a dict (its defaults where none were given)."""
        from dataclasses import asdict

        from taichi_cbr.contact import default_parameters

        p = self.contact_parameters if self.contact_parameters is not None else default_parameters(self.contact_model)
        return asdict(p)

    def to_dict(self) -> dict:
        return {
            "gravity_m_s2": list(self.gravity_m_s2),
            "local_damping": self.local_damping,
            "normal_damping_ratio": self.normal_damping_ratio,
            "dt_s": self.dt_s,
            "dt_safety": self.dt_safety,
            "verlet_skin_m": self.verlet_skin_m,
            "skin_fraction": self.skin_fraction,
            "adaptive_skin": self.adaptive_skin,
            "list_life_steps": self.list_life_steps,
            "contact_model": self.contact_model,
            "contact_parameters": self.contact_parameter_values(),
        }
