"""Lab-side effects on a force-depth curve as named, invertible curve transforms.

A lab recording differs from the specimen's own resistance by effects of the apparatus,
not of the material. Each effect here maps a *true* curve (penetration depth of the piston
into the specimen [mm], force [kN]) to the *recorded* one (``apply``) and back
(``invert``); both work point by point on arrays of the same shape and leave the force
unchanged. Pure numpy; no Taichi.

* :class:`Seating`: the piston travels ``shift_mm`` before it bears and then beds in over
  ``toe_mm`` (surface irregularities, loose grains under the piston): the concave-upward
  start that the seating correction of GB/T 50123-2019 / ASTM D1883 removes
  (:func:`taichi_cbr.lab.cbr.seating_correction`).
* :class:`FrameCompliance`: the load frame, proving ring and piston rod deflect under the
  force, and a dial gauge on the frame reads that deflection as penetration:
  depth_measured = depth + C F (the frame compliance C_f of instrumented indentation,
  Oliver & Pharr 1992, J. Mater. Res. 7(6), 1564-1583, eq. 1).
* :class:`Chain`: several transforms applied in order (inverted in reverse order).

``transform_from_dict`` rebuilds any of them from its ``to_dict()`` (name and parameters
with their units in the keys).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Seating", "FrameCompliance", "Chain", "TRANSFORMS", "transform_from_dict"]


def _non_negative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def _arrays(depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(depth_mm, dtype=float)
    force = np.asarray(force_kN, dtype=float)
    if depth.shape != force.shape:
        raise ValueError(f"depth_mm and force_kN must have the same shape, got {depth.shape} and {force.shape}")
    return depth, force


@dataclass(frozen=True)
class Seating:
    """Seating of the piston: no force over the first ``shift_mm``, then a quadratic toe.

    shift_mm: d0, depth the piston travels before it bears [mm], >= 0.
    toe_mm: L, length of the concave-upward transition [mm], >= 0 (0 = a pure shift).

    The recorded depth x of a point at true depth s >= 0 [mm]:

        x = d0 + sqrt(2 L s)      for s <= L/2,
        x = s + d0 + L/2          for s >= L/2;

    equivalently s(x) = 0 for x <= d0, s = (x - d0)^2 / (2 L) on the toe d0 <= x <= d0 + L,
    s = x - d0 - L/2 beyond. So the recorded curve is zero until d0 (a true curve from
    (0, 0) starts there), rises on the toe with ds/dx = (x - d0) / L growing from 0 to 1
    (concave upward for a straight or concave true curve), and from d0 + L on it is the
    true curve shifted by d0 + L/2, joined with a continuous slope. For a straight true
    curve the tangent of its straight part meets the depth axis at d0 + L/2: the offset
    the lab's seating correction takes off.

    ``invert`` maps recorded depths at or below d0 to true depth 0 (the piston not yet
    bearing): only points at recorded depth >= d0 come back unchanged by ``apply``.
    """

    shift_mm: float = 0.0
    toe_mm: float = 0.0
    name = "seating"

    def __post_init__(self):
        _non_negative("shift_mm (seating shift d0, mm)", self.shift_mm)
        _non_negative("toe_mm (seating toe length L, mm)", self.toe_mm)

    def apply(self, depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
        """True (depth [mm] >= 0, force [kN]) -> recorded (depth [mm], force [kN])."""
        s, force = _arrays(depth_mm, force_kN)
        if np.any(s < 0):
            raise ValueError(f"a true penetration depth is >= 0 mm; got {float(np.min(s))!r} mm")
        d0, toe = self.shift_mm, self.toe_mm
        on_toe = s <= toe / 2
        x = np.where(on_toe, d0 + np.sqrt(2.0 * toe * np.where(on_toe, s, 0.0)), s + d0 + toe / 2)
        return x, force.copy()

    def invert(self, depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
        """Recorded (depth [mm], force [kN]) -> true (depth [mm], force [kN]); depths <= d0 -> 0."""
        x, force = _arrays(depth_mm, force_kN)
        d0, toe = self.shift_mm, self.toe_mm
        u = np.maximum(x - d0, 0.0)
        if toe == 0.0:
            return u, force.copy()
        s = np.where(u <= toe, u * u / (2.0 * toe), u - toe / 2)
        return s, force.copy()

    def to_dict(self) -> dict:
        return {"name": self.name, "shift_mm": self.shift_mm, "toe_mm": self.toe_mm}


@dataclass(frozen=True)
class FrameCompliance:
    """Deflection of the load frame read as penetration: depth_measured = depth + C F.

    compliance_mm_per_kN: C, frame compliance [mm/kN], >= 0 (depth in mm, force in kN).
    Oliver & Pharr (1992), eq. 1: the measured displacement is the specimen's plus C_f P.
    """

    compliance_mm_per_kN: float = 0.0
    name = "frame-compliance"

    def __post_init__(self):
        _non_negative("compliance_mm_per_kN (frame compliance C, mm/kN)", self.compliance_mm_per_kN)

    def apply(self, depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
        """True (depth [mm], force [kN]) -> measured (depth + C F [mm], force [kN])."""
        depth, force = _arrays(depth_mm, force_kN)
        return depth + self.compliance_mm_per_kN * force, force.copy()

    def invert(self, depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
        """Measured (depth [mm], force [kN]) -> true (depth - C F [mm], force [kN])."""
        depth, force = _arrays(depth_mm, force_kN)
        return depth - self.compliance_mm_per_kN * force, force.copy()

    def to_dict(self) -> dict:
        return {"name": self.name, "compliance_mm_per_kN": self.compliance_mm_per_kN}


@dataclass(frozen=True)
class Chain:
    """Transforms applied in the order given (the first acts on the true curve); ``invert``
    undoes them in reverse order."""

    transforms: tuple = ()
    name = "chain"

    def __post_init__(self):
        object.__setattr__(self, "transforms", tuple(self.transforms))
        for t in self.transforms:
            if not (callable(getattr(t, "apply", None)) and callable(getattr(t, "invert", None))):
                raise ValueError(f"a chain holds transforms with apply() and invert(), got {t!r}")

    def apply(self, depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
        depth, force = _arrays(depth_mm, force_kN)
        depth, force = depth.copy(), force.copy()
        for t in self.transforms:
            depth, force = t.apply(depth, force)
        return depth, force

    def invert(self, depth_mm, force_kN) -> tuple[np.ndarray, np.ndarray]:
        depth, force = _arrays(depth_mm, force_kN)
        depth, force = depth.copy(), force.copy()
        for t in reversed(self.transforms):
            depth, force = t.invert(depth, force)
        return depth, force

    def to_dict(self) -> dict:
        return {"name": self.name, "transforms": [t.to_dict() for t in self.transforms]}


TRANSFORMS = {Seating.name: Seating, FrameCompliance.name: FrameCompliance, Chain.name: Chain}


def transform_from_dict(data: dict):
    """The transform described by ``data`` (a ``to_dict()`` result)."""
    kwargs = dict(data)
    name = kwargs.pop("name", None)
    if name not in TRANSFORMS:
        raise ValueError(f"unknown curve transform {name!r}; choose one of {', '.join(TRANSFORMS)}")
    if name == Chain.name:
        return Chain(tuple(transform_from_dict(t) for t in kwargs.get("transforms", ())))
    try:
        return TRANSFORMS[name](**kwargs)
    except TypeError as exc:
        raise ValueError(f"{name}: {exc}") from None
