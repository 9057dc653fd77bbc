"""What every contact model provides, and the host-side rules they share.

A contact model is chosen once, when a :class:`~taichi_cbr.engine.Simulation` is created
(``EngineConfig.contact_model``); the engine's kernels are compiled for that model only and
call its :meth:`ContactModel.contact` for every ball-ball and ball-wall contact. A model
bundles:

* ``Parameters``: a frozen, validated dataclass of its own parameters (units in the names);
* ``history_size``: how many f64 values of history a contact keeps (the first three are
  always the shear force on ball i [N]);
* ``has_couple``: whether :meth:`contact` can return a moment besides the one of the
  contact force (rolling and twisting resistance);
* :meth:`contact`, one pure ``@ti.func`` (see its docstring for the arguments);
* :meth:`critical_timestep`, the host-side stable-step rule;
* :meth:`report_history`, the names of its history values, for snapshots and exports.

Model parameters live in a small Taichi field (:attr:`ContactModel.values`), written on the
host: a simulation with other parameter values of the same model reuses the compiled kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

vec3 = ti.types.vector(3, ti.f64)

MAX_MODEL_VALUES = 8


@dataclass(frozen=True)
class NoParameters:
    """A model without parameters of its own."""

    def to_dict(self) -> dict:
        return {}


class ContactModel:
    """Base of the contact models (see the module docstring). Subclasses are ``@ti.data_oriented``."""

    name = "base"
    Parameters = NoParameters
    history_size = 3
    has_couple = False
    history_names = ("shear_x", "shear_y", "shear_z")

    def __init__(self):
        self.values = ti.field(ti.f64, MAX_MODEL_VALUES)
        self.parameters = self.Parameters()

    # ------------------------------------------------------------------ host side
    def set_parameters(self, parameters) -> None:
        """Use ``parameters`` (an instance of :attr:`Parameters`) from the next step on."""
        if not isinstance(parameters, self.Parameters):
            raise TypeError(f"contact model {self.name!r} takes {self.Parameters.__name__}, "
                            f"got {type(parameters).__name__}")
        self.parameters = parameters
        data = np.zeros(MAX_MODEL_VALUES)
        vals = self.kernel_values(parameters)
        data[: len(vals)] = vals
        self.values.from_numpy(data)

    def kernel_values(self, parameters) -> list[float]:
        """The numbers :meth:`contact` reads from :attr:`values` (at most MAX_MODEL_VALUES)."""
        return []

    def rotational_stiffness_factor(self) -> float:
        """Extra rotational stiffness of a contact as a multiple of ks r^2 (rolling springs)."""
        return 0.0

    def critical_timestep(self, mass, inertia, kn, ks, radius, damping_ratio: float) -> float:
        """Critical time-step estimate [s] over balls with these arrays (kg, kg m^2, N/m, N/m, m).

        dt_crit = min_i min( sqrt(m_i / kn_i), sqrt(I_i / ((1 + f) ks_i r_i^2)) ) x (sqrt(1 + b^2) - b)
        for the translational and rotational springs of a ball on a rigid support (a ball-ball
        contact in series is softer, so this is conservative), with f the model's extra
        rotational stiffness (:meth:`rotational_stiffness_factor`), reduced for a viscous
        damping ratio b. Central differences are stable up to about 2 x this for one contact.
        """
        t_trans = np.sqrt(mass / kn)
        t_rot = np.sqrt(inertia / ((1.0 + self.rotational_stiffness_factor()) * ks * radius * radius))
        b = damping_ratio
        return float(min(t_trans.min(), t_rot.min()) * (math.sqrt(1.0 + b * b) - b))

    def report_history(self) -> tuple[str, ...]:
        """Names of the history values of a contact (snapshot key ``contact_history``)."""
        return self.history_names
