"""Contact physics: the contact laws (one file each: :mod:`~taichi_cbr.contact.linear`,
:mod:`~taichi_cbr.contact.hertz` normal laws, the :mod:`~taichi_cbr.contact.rolling` law), the
contact model that composes them (:mod:`~taichi_cbr.contact.base`), the pieces they share
(:mod:`~taichi_cbr.contact.common`), closest-point geometry of triangle facets
(:mod:`~taichi_cbr.contact.geometry`) and the servo law of a loading wall
(:mod:`~taichi_cbr.contact.servo_law`).

The laws and their compositions are listed in the catalogue (:mod:`taichi_cbr.core.catalogue`);
:func:`make_model` builds the model an :class:`~taichi_cbr.engine.EngineConfig` names.
"""

import importlib

from taichi_cbr.contact.common import (  # noqa: F401  (the laws' public names)
    coulomb_limit,
    incremental_shear_force,
    pair_friction,
    rotate_shear_history,
    series_stiffness,
    viscous_damping_coefficient,
)
from taichi_cbr.contact.geometry import closest_point_on_triangle  # noqa: F401
from taichi_cbr.contact.hertz import HertzNormal, HertzParameters
from taichi_cbr.contact.linear import LinearNormal, linear_normal_force, linear_slip_contact  # noqa: F401
from taichi_cbr.contact.rolling import RollingParameters, TypeCRolling
from taichi_cbr.contact.servo_law import servo_wall_speed  # noqa: F401
from taichi_cbr.core import catalogue


def law_class(name: str):
    """The class implementing contact law ``name`` (its catalogue line's ``implementation``)."""
    module, _, cls = catalogue.law(name).implementation.partition(":")
    return getattr(importlib.import_module(module), cls)


def model_law_classes(name: str) -> list:
    """The law classes of contact model ``name`` (normal first; ValueError naming the choices)."""
    return [law_class(n) for n in catalogue.model_laws(name)]


def parameters_class(name: str):
    """The ``Parameters`` class of contact model ``name`` (see :func:`taichi_cbr.contact.base.composed_parameters`)."""
    from taichi_cbr.contact.base import composed_parameters

    return composed_parameters(model_law_classes(name))


def default_parameters(name: str):
    """The default parameters of model ``name``."""
    return parameters_class(name)()


def make_model(name: str, parameters=None):
    """A model object for a :class:`~taichi_cbr.engine.state.DemState` (Taichi must be initialised)."""
    from taichi_cbr.contact.base import ContactModel

    normal, rolling = catalogue.composition(name)
    model = ContactModel(name, law_class(normal)(), None if rolling is None else law_class(rolling)())
    model.set_parameters(parameters if parameters is not None else model.Parameters())
    return model


def critical_timestep(name: str, parameters, mass, inertia, kn, ks, radius, damping_ratio: float) -> float:
    """The critical step [s] of contact model ``name`` with ``parameters`` over balls with these
    arrays (host side: no Taichi field is allocated; see ContactModel.critical_timestep)."""
    from taichi_cbr.contact.base import critical_timestep_of

    classes = model_law_classes(name)
    return critical_timestep_of(classes[0], classes[1] if len(classes) > 1 else None, parameters, mass, inertia,
                                kn, ks, radius, damping_ratio)


__all__ = ["law_class", "model_law_classes", "parameters_class", "default_parameters", "make_model",
           "critical_timestep", "LinearNormal", "HertzNormal", "TypeCRolling", "RollingParameters",
           "HertzParameters"]
