"""Contact physics: the contact models (one file each: :mod:`~taichi_cbr.contact.linear`,
:mod:`~taichi_cbr.contact.rolling`, :mod:`~taichi_cbr.contact.hertz`), the pieces they share
(:mod:`~taichi_cbr.contact.common`), closest-point geometry of triangle facets
(:mod:`~taichi_cbr.contact.geometry`) and the servo law of a loading wall
(:mod:`~taichi_cbr.contact.servo_law`). :mod:`~taichi_cbr.contact.base` says what a model is.

:func:`make_model` builds the model an :class:`~taichi_cbr.engine.EngineConfig` names.
"""

from taichi_cbr.contact.common import (  # noqa: F401  (the laws' public names)
    coulomb_limit,
    incremental_shear_force,
    pair_friction,
    rotate_shear_history,
    series_stiffness,
    viscous_damping_coefficient,
)
from taichi_cbr.contact.geometry import closest_point_on_triangle  # noqa: F401
from taichi_cbr.contact.hertz import HertzModel, HertzParameters
from taichi_cbr.contact.linear import LinearModel, linear_normal_force, linear_slip_contact  # noqa: F401
from taichi_cbr.contact.rolling import RollingModel, RollingParameters
from taichi_cbr.contact.servo_law import servo_wall_speed  # noqa: F401

MODELS = {"linear": LinearModel, "rolling": RollingModel, "hertz": HertzModel}


def model_class(name: str):
    """The model class called ``name`` (ValueError naming the choices otherwise)."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"contact_model must be one of {tuple(MODELS)}, got {name!r}") from None


def default_parameters(name: str):
    """The default parameters of model ``name``."""
    return model_class(name).Parameters()


def make_model(name: str, parameters=None):
    """A model object for a :class:`~taichi_cbr.engine.state.DemState` (Taichi must be initialised)."""
    model = model_class(name)()
    model.set_parameters(parameters if parameters is not None else model.Parameters())
    return model


__all__ = ["MODELS", "model_class", "default_parameters", "make_model", "LinearModel", "RollingModel",
           "HertzModel", "RollingParameters", "HertzParameters"]
