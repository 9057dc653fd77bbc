"""Micro-parameters of the virtual specimen (paper Table 2-3), frozen and validated."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field


def _positive(name: str, value) -> float:
    if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class MicroParameters:
    """Contact micro-parameters.

    ball_stiffness_N_per_m: ball kn = ks [N/m]: None = the paper's Table 3 value per size class;
        one number for every class; or a mapping lower sieve size (mm) -> value.
    ball_shear_ratio: ks / kn of the balls (paper: 1).
    ball_friction: ball friction coefficient (paper 0.5).
    wall_stiffness_N_per_m: wall kn = ks (paper 1e10 N/m).
    wall_friction: wall friction coefficient (paper 0.7).
    density_kg_m3: particle density (limestone 2700).
    """

    ball_stiffness_N_per_m: float | Mapping | None = None
    ball_shear_ratio: float = 1.0
    ball_friction: float = 0.5
    wall_stiffness_N_per_m: float = 1e10
    wall_friction: float = 0.7
    density_kg_m3: float = 2700.0
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        k = self.ball_stiffness_N_per_m
        if isinstance(k, Mapping):
            for size, value in k.items():
                _positive(f"ball_stiffness_N_per_m[{size}]", value)
        elif k is not None:
            _positive("ball_stiffness_N_per_m", k)
        _positive("ball_shear_ratio", self.ball_shear_ratio)
        if not (isinstance(self.ball_friction, (int, float)) and self.ball_friction >= 0):
            raise ValueError(f"ball_friction must be >= 0, got {self.ball_friction!r}")
        _positive("wall_stiffness_N_per_m", self.wall_stiffness_N_per_m)
        if not (isinstance(self.wall_friction, (int, float)) and self.wall_friction >= 0):
            raise ValueError(f"wall_friction must be >= 0, got {self.wall_friction!r}")
        _positive("density_kg_m3", self.density_kg_m3)

    def to_dict(self) -> dict:
        k = self.ball_stiffness_N_per_m
        return {
            "ball_stiffness_N_per_m": dict(k) if isinstance(k, Mapping) else k,
            "ball_shear_ratio": self.ball_shear_ratio,
            "ball_friction": self.ball_friction,
            "wall_stiffness_N_per_m": self.wall_stiffness_N_per_m,
            "wall_friction": self.wall_friction,
            "density_kg_m3": self.density_kg_m3,
        }
