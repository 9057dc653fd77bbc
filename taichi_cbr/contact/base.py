"""What a contact law and a contact model provide, and the host-side rules they share.

A contact model (:class:`ContactModel`, built by :func:`taichi_cbr.contact.make_model`) is a
composition of laws named in the catalogue (:mod:`taichi_cbr.core.catalogue`): a normal law
(:class:`NormalLaw`), the tangential law every composition shares (an incremental shear spring
with the Coulomb limit) and optionally a rolling law (:class:`RollingLaw`). It is chosen once,
when a :class:`~taichi_cbr.engine.Simulation` is created (``EngineConfig.contact_model``); the
engine's kernels are compiled for that composition only (``ti.static`` branches) and call its
:meth:`ContactModel.contact` for every ball-ball and ball-wall contact. A model bundles:

* ``Parameters``: a frozen, validated dataclass of its laws' parameters (units in the names);
* ``history_size``: how many f64 values of history a contact keeps (the first three are
  always the shear force on ball i [N], then the rolling law's);
* ``has_couple``: whether :meth:`contact` can return a moment besides the one of the
  contact force (rolling and twisting resistance);
* :meth:`contact`, one pure ``@ti.func`` (see its docstring for the arguments);
* :meth:`critical_timestep`, the host-side stable-step rule (its normal law's);
* :meth:`report_history`, the names of its history values, for snapshots and exports.

A law declares ``kernel_names``, the numbers its ``@ti.func`` reads, and computes them on the host
from its parameters (``kernel_values``); the model keeps them in a small Taichi field
(:attr:`ContactModel.values`) and a law reads them by name, ``model.value("e_star_wall")`` (the
slot is resolved at compile time): a simulation with other parameter values of the same model
reuses the compiled kernels.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from taichi_cbr.contact.common import coulomb_limit, incremental_shear_force

vec3 = ti.types.vector(3, ti.f64)


@dataclass(frozen=True)
class NoParameters:
    """A law (or model) without parameters of its own."""

    def to_dict(self) -> dict:
        return {}


def base_critical_timestep(mass, inertia, kn, ks, radius, damping_ratio: float, rotational_factor: float = 0.0):
    """Critical time-step estimate [s] of linear springs over balls with these arrays (kg, kg m^2, N/m, N/m, m).

    dt_crit = min_i min( sqrt(m_i / kn_i), sqrt(I_i / ((1 + f) ks_i r_i^2)) ) x (sqrt(1 + b^2) - b)
    for the translational and rotational springs of a ball on a rigid support (a ball-ball
    contact in series is softer, so this is conservative), with f the extra rotational stiffness
    of a rolling law (``rotational_factor``), reduced for a viscous damping ratio b. Central
    differences are stable up to about 2 x this for one contact.
    """
    t_trans = np.sqrt(mass / kn)
    t_rot = np.sqrt(inertia / ((1.0 + rotational_factor) * ks * radius * radius))
    b = damping_ratio
    return float(min(t_trans.min(), t_rot.min()) * (math.sqrt(1.0 + b * b) - b))


class Law:
    """Base of the contact laws (``@ti.data_oriented`` subclasses, one file each).

    ``name``: the law's name in the catalogue; ``Parameters``: its frozen, declared dataclass;
    ``kernel_names``: the numbers its ``@ti.func`` reads by name (:meth:`kernel_values` computes
    them from the parameters, on the host).
    """

    name = "base"
    Parameters = NoParameters
    kernel_names = ()

    def kernel_values(self, parameters) -> dict[str, float]:
        """``{name: value}`` for every name of :attr:`kernel_names`."""
        return {}


class NormalLaw(Law):
    """A normal law: the normal force and the contact's normal and tangential stiffnesses.

    Its ``@ti.func normal_force(model, overlap, vn, r_eff, m_eff, kn, ks, damping_ratio, wall)``
    returns ``(fn [N], k_n [N/m], k_t [N/m])``: the magnitude of the repulsive normal force
    (never tensile), the normal stiffness the wall servo sums and the tangential stiffness of the
    shear spring; ``vn`` is the relative normal velocity (negative while the bodies approach)
    [m/s], ``model`` the contact model (read a number with ``model.value(NAME)``), the other
    arguments as :meth:`ContactModel.contact`'s.
    """

    @staticmethod
    def critical_timestep(parameters, mass, inertia, kn, ks, radius, damping_ratio: float,
                          rotational_factor: float = 0.0) -> float:
        """The stable-step rule of the law [s] (default: linear springs, :func:`base_critical_timestep`)."""
        return base_critical_timestep(mass, inertia, kn, ks, radius, damping_ratio, rotational_factor)


class RollingLaw(Law):
    """A rolling law: a couple on ball i from the relative rotation of the contact.

    ``history_names``: the history values it keeps (after the shear force's three). Its
    ``@ti.func moment(model, history, base, normal, wrel, r_eff, k_t, fn, dt)`` returns
    ``(couple_on_i [N m], new_values)``, its own history values being ``history[base + c]``.
    """

    history_names = ()

    @staticmethod
    def rotational_stiffness_factor(parameters) -> float:
        """Extra rotational stiffness of a contact as a multiple of k_t r^2 (rolling springs)."""
        return 0.0


SHEAR_HISTORY = ("shear_x", "shear_y", "shear_z")


def _law_fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


_COMPOSED_PARAMETERS: dict[tuple, type] = {}


def composed_parameters(law_classes) -> type:
    """The ``Parameters`` class of a composition of laws: the one law's own when only one has
    parameters (e.g. RollingParameters for ``rolling``), else a frozen dataclass with every law's
    declared fields (validated by each law's class)."""
    with_fields = [c for c in law_classes if dataclasses.fields(c.Parameters)]
    if not with_fields:
        return NoParameters
    if len(with_fields) == 1:
        return with_fields[0].Parameters
    key = tuple(c.Parameters for c in with_fields)
    if key not in _COMPOSED_PARAMETERS:
        fields = []
        for part in key:
            for f in dataclasses.fields(part):
                fields.append((f.name, f.type, dataclasses.field(default=f.default, metadata=f.metadata)))

        def __post_init__(self):
            for part in key:  # each law validates its own, and the converted values are kept
                checked = part(**{n: getattr(self, n) for n in _law_fields(part)})
                for n in _law_fields(part):
                    object.__setattr__(self, n, getattr(checked, n))

        name = "".join(p.__name__.replace("Parameters", "") for p in key) + "Parameters"
        _COMPOSED_PARAMETERS[key] = dataclasses.make_dataclass(
            name, fields, frozen=True, namespace={"__post_init__": __post_init__,
                                                  "__doc__": f"Parameters of {' + '.join(p.__name__ for p in key)}."})
    return _COMPOSED_PARAMETERS[key]


def split_parameters(parameters, law_classes) -> list:
    """Each law's own parameter object out of a composition's ``parameters``."""
    out = []
    for c in law_classes:
        if isinstance(parameters, c.Parameters):
            out.append(parameters)
        else:
            out.append(c.Parameters(**{n: getattr(parameters, n) for n in _law_fields(c.Parameters)}))
    return out


@ti.data_oriented
class ContactModel:
    """A composition of a normal law and an optional rolling law (see the module docstring)."""

    def __init__(self, name: str, normal: NormalLaw, rolling=None):
        self.name = name
        self.normal = normal
        self.rolling = rolling
        self.laws = (normal,) if rolling is None else (normal, rolling)
        self.Parameters = composed_parameters([type(law) for law in self.laws])
        self.has_couple = rolling is not None
        self.history_names = SHEAR_HISTORY + (rolling.history_names if rolling is not None else ())
        self.history_size = len(self.history_names)
        names = [n for law in self.laws for n in law.kernel_names]
        if len(set(names)) != len(names):
            raise ValueError(f"the laws of contact model {name!r} read the same number twice: {names}")
        self.slots = {n: i for i, n in enumerate(names)}
        self.values = ti.field(ti.f64, max(1, len(names)))
        self.parameters = self.Parameters()

    # ------------------------------------------------------------------ host side
    def set_parameters(self, parameters) -> None:
        """Use ``parameters`` (an instance of :attr:`Parameters`) from the next step on."""
        if not isinstance(parameters, self.Parameters):
            raise TypeError(f"contact model {self.name!r} takes {self.Parameters.__name__}, "
                            f"got {type(parameters).__name__}")
        self.parameters = parameters
        data = np.zeros(self.values.shape[0])
        for law, p in zip(self.laws, split_parameters(parameters, [type(law) for law in self.laws])):
            values = law.kernel_values(p)
            for n in law.kernel_names:
                data[self.slots[n]] = values[n]
        self.values.from_numpy(data)

    def law_parameters(self) -> list:
        """The parameter object of each law (normal first)."""
        return split_parameters(self.parameters, [type(law) for law in self.laws])

    def rotational_stiffness_factor(self) -> float:
        """Extra rotational stiffness of a contact as a multiple of k_t r^2 (the rolling law's)."""
        if self.rolling is None:
            return 0.0
        return self.rolling.rotational_stiffness_factor(self.law_parameters()[1])

    def critical_timestep(self, mass, inertia, kn, ks, radius, damping_ratio: float) -> float:
        """Critical time-step estimate [s] over balls with these arrays (kg, kg m^2, N/m, N/m, m):
        the normal law's rule (:meth:`NormalLaw.critical_timestep`) with the rolling law's extra
        rotational stiffness."""
        return critical_timestep_of(type(self.normal), None if self.rolling is None else type(self.rolling),
                                    self.parameters, mass, inertia, kn, ks, radius, damping_ratio)

    def report_history(self) -> tuple[str, ...]:
        """Names of the history values of a contact (snapshot key ``contact_history``)."""
        return self.history_names

    # ------------------------------------------------------------------ Taichi side
    @ti.func
    def value(self, name: ti.template()):
        """The number ``name`` of one of the model's laws (its slot chosen at compile time)."""
        return self.values[ti.static(self.slots[name])]

    @ti.func
    def contact(self, overlap, normal, vrel, wrel, r_eff, m_eff, kn, ks, mu, damping_ratio, history, dt,
                wall: ti.template()):
        """One contact, the same signature for every model.

        Arguments: overlap [m] (> 0), unit ``normal`` from ball i towards the other body,
        ``vrel`` velocity of the other body's contact point minus ball i's [m/s], ``wrel``
        angular velocity of ball i minus the other body's [rad/s], effective radius ``r_eff``
        [m] (r_i r_j / (r_i + r_j); r_i for a wall), effective mass ``m_eff`` [kg] (0 when no
        dashpot is asked for), the pair's (or ball-wall) series stiffnesses ``kn``, ``ks``
        [N/m] and friction ``mu`` [-], the dashpot's ``damping_ratio`` [-], the contact's
        ``history`` (``history_size`` values), the step ``dt`` [s]; ``wall`` (compile-time)
        whether the other body is a wall.

        The normal law gives Fn, k_n and k_t; the shear force is Fs += k_t Vs dt (history turned
        into the tangent plane), |Fs| <= mu Fn (paper eq. 2-4, 10); the rolling law, if any, the
        couple. Returns ``(force_on_i [N], couple_on_i [N m], normal_force [N], new_history,
        normal_stiffness [N/m])``; the couple acts on ball i and its opposite on the other body
        (zero without a rolling law); the normal stiffness is what the wall servo's gain sums.
        """
        vn = vrel.dot(normal)
        fn, k_n, k_t = self.normal.normal_force(self, overlap, vn, r_eff, m_eff, kn, ks, damping_ratio, wall)
        vt = vrel - vn * normal
        shear_old = vec3(history[0], history[1], history[2])
        shear = coulomb_limit(incremental_shear_force(shear_old, normal, vt, k_t, dt), mu, fn)
        fc = -fn * normal + shear
        if ti.static(not self.has_couple):
            return fc, vec3(0.0), fn, shear, k_n
        else:
            couple, extra = self.rolling.moment(self, history, 3, normal, wrel, r_eff, k_t, fn, dt)
            new_history = ti.Vector([shear[c] for c in ti.static(range(3))]
                                    + [extra[c] for c in ti.static(range(self.history_size - 3))], dt=ti.f64)
            return fc, couple, fn, new_history, k_n


def critical_timestep_of(normal_cls, rolling_cls, parameters, mass, inertia, kn, ks, radius,
                         damping_ratio: float) -> float:
    """The critical step [s] of a composition of these law classes with ``parameters`` (host side
    only: nothing is allocated)."""
    classes = [normal_cls] if rolling_cls is None else [normal_cls, rolling_cls]
    parts = split_parameters(parameters, classes)
    factor = 0.0 if rolling_cls is None else rolling_cls.rotational_stiffness_factor(parts[1])
    arrays = (np.asarray(a, dtype=float) for a in (mass, inertia, kn, ks, radius))
    return float(normal_cls.critical_timestep(parts[0], *arrays, damping_ratio, factor))
