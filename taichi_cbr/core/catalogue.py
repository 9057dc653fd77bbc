"""The catalogue of contact laws: every law a contact model can be composed of, a line each.

A contact model is a composition, as LAMMPS ``pair granular`` composes its sub-models:

* a **normal** law (``linear``: Fn = kn delta, the paper's; ``hertz``: Hertz with Mindlin's
  no-slip tangential stiffness), which gives the normal force and the normal and tangential
  stiffnesses of the contact;
* the **tangential** law, the same for every composition: the incremental shear spring with the
  Coulomb limit |Fs| <= mu Fn (paper eq. 2-4, 10), with the tangential stiffness of the normal law
  (ks for linear, 8 G* sqrt(R* delta) for hertz);
* optionally a **rolling** law (``rolling``: type C rolling resistance of Ai et al. 2011, with
  the twisting resistance of the same form, on when its twisting friction is > 0).

A composition is spelled ``NORMAL`` or ``NORMAL+ROLLING`` (``"hertz+rolling"``); three have names
of their own, kept from the first contact models of the program: ``linear`` (linear, no rolling),
``rolling`` (linear + rolling) and ``hertz`` (hertz, no rolling). :func:`contact_models` lists
every composition by the name it goes by, :func:`composition` reads a name back.

Each :class:`Law` names the class that implements it (``"module:Class"``, loaded by
:func:`taichi_cbr.contact.law_class` when a model is built): the class declares the law's
parameters (a frozen dataclass of :func:`~taichi_cbr.core.declarations.declared` fields, with
unit, range, stage, description and calibration scale) and its ``@ti.func``. A new law is one
file with that class plus one :class:`Law` line here (or a :func:`register` call of the module
that defines it); the engine's validation, the CLI's choices, the parameter registry, sweeps,
calibration and the cost estimate read it from here.

Nothing here imports Taichi or another layer of the package.
"""

from __future__ import annotations

from dataclasses import dataclass

KINDS = ("normal", "rolling")


@dataclass(frozen=True)
class Law:
    """One contact law: ``name`` (what a composition spells), ``kind`` (``normal`` or ``rolling``),
    ``implementation`` (``"module:Class"``), ``cost`` (CPU time of a step relative to the linear
    model: a normal law's whole step, a rolling law's addition to it; docs/performance.md, "What
    the physics options cost") and a one-line ``doc``."""

    name: str
    kind: str
    implementation: str
    cost: float
    doc: str

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind of contact law {self.name!r} must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if "+" in self.name or not self.name:
            raise ValueError(f"a contact law's name must be non-empty and without '+', got {self.name!r}")
        if not self.cost >= 0.0:
            raise ValueError(f"cost of contact law {self.name!r} must be >= 0, got {self.cost!r}")


_LAWS: dict[str, Law] = {}

#: compositions with a name of their own: name -> (normal law, rolling law or None)
NAMED_COMPOSITIONS = {"linear": ("linear", None), "rolling": ("linear", "rolling"), "hertz": ("hertz", None)}


def register(law: Law) -> Law:
    """Add ``law`` to the catalogue (a law of the same name is replaced)."""
    if law.name in NAMED_COMPOSITIONS and NAMED_COMPOSITIONS[law.name][0] != law.name and law.kind == "normal":
        raise ValueError(f"{law.name!r} is the name of a composition; choose another name for the law")
    _LAWS[law.name] = law
    return law


# measured costs: rolling 1.28-1.30 x linear, hertz 1.07-1.16 x linear (docs/performance.md)
register(Law("linear", "normal", "taichi_cbr.contact.linear:LinearNormal", 1.0,
             "linear springs, Fn = kn delta (the paper's eq. 1-4, 8-10; PFC linear)"))
register(Law("rolling", "rolling", "taichi_cbr.contact.rolling:TypeCRolling", 0.3,
             "type C rolling (and twisting) resistance, Ai et al. 2011 (PFC rrlinear)"))
register(Law("hertz", "normal", "taichi_cbr.contact.hertz:HertzNormal", 1.1,
             "Hertz-Mindlin from G and nu of balls and walls, Fn = 4/3 E* sqrt(R*) delta^1.5"))

def unregister(name: str) -> None:
    """Take law ``name`` out of the catalogue (a law a test registered)."""
    _LAWS.pop(name, None)


def laws(kind: str | None = None) -> dict[str, Law]:
    """The laws of the catalogue by name (of one ``kind`` if given), in the order registered."""
    return {n: law for n, law in _LAWS.items() if kind is None or law.kind == kind}


def law(name: str) -> Law:
    """The law called ``name`` (ValueError naming the laws otherwise)."""
    try:
        return _LAWS[name]
    except KeyError:
        raise ValueError(f"unknown contact law {name!r}; the laws: {', '.join(_LAWS)}") from None


def spell(normal: str, rolling: str | None) -> str:
    """The name a composition goes by: its own name if it has one, else ``NORMAL[+ROLLING]``."""
    for name, parts in NAMED_COMPOSITIONS.items():
        if parts == (normal, rolling):
            return name
    return normal if rolling is None else f"{normal}+{rolling}"


def contact_models() -> tuple[str, ...]:
    """Every composition of the catalogue's laws, by the name it goes by: the named ones first."""
    out = [name for name, (n, r) in NAMED_COMPOSITIONS.items() if n in _LAWS and (r is None or r in _LAWS)]
    for n in laws("normal"):
        for r in (None, *laws("rolling")):
            name = spell(n, r)
            if name not in out:
                out.append(name)
    return tuple(out)


def composition(name: str) -> tuple[str, str | None]:
    """``(normal law, rolling law or None)`` of contact model ``name``; ValueError naming the
    choices for anything that is not one of :func:`contact_models`."""
    if name in NAMED_COMPOSITIONS:
        parts = NAMED_COMPOSITIONS[name]
    elif isinstance(name, str):
        normal, _, rolling = name.partition("+")
        parts = (normal, rolling or None)
    else:
        parts = None
    if parts is None or not isinstance(name, str) or spell(*parts) != name or name not in contact_models():
        raise ValueError(f"contact_model must be one of {', '.join(contact_models())}, got {name!r}")
    return parts


def check_contact_model(name) -> str:
    """``name`` if it is a contact model of the catalogue, else ValueError naming the choices."""
    composition(name)
    return name


def model_laws(name: str) -> tuple[str, ...]:
    """The laws contact model ``name`` is made of (normal first)."""
    return tuple(n for n in composition(name) if n is not None)


def model_cost(name: str) -> float:
    """CPU time of a step of contact model ``name`` relative to the linear model: its normal
    law's cost plus its rolling law's."""
    normal, rolling = composition(name)
    return law(normal).cost + (law(rolling).cost if rolling is not None else 0.0)
