"""The parameter registry: every micro-parameter and switch of a run, declared once.

Each entry comes from a declared field (:func:`taichi_cbr.core.declarations.declared`) of one of
the run's parameter objects, with its unit, allowed values, default and the stage it acts in:

* ``micro``: :class:`~taichi_cbr.lab.params.MicroParameters` (ball and wall stiffness and
  friction, density, the contact model);
* ``contact:<law>``: the parameters of one contact law of the catalogue
  (:mod:`taichi_cbr.core.catalogue`; ``rolling_friction``, ...), used when the run's
  ``contact_model`` is made of that law (``rolling``, ``hertz+rolling``, ...);
* ``forming``: the declared options of :class:`~taichi_cbr.lab.specimen.FormingProtocol`
  (``forming_friction``, ``compaction``);
* ``crushing``: :class:`~taichi_cbr.engine.crushing.CrushingConfig` (``sigma0_Pa``, ...): any of
  them set turns particle crushing on;
* further groups registered by the modules that own them (:func:`register_group`).

The CLI's ``--set NAME=VALUE``, calibration, sweeps and the diagnosis read names from here;
``result.json`` records the whole set (:func:`parameter_table`). A parameter has one name; the
other names of its declaration (``aliases``: ``ball_stiffness`` and the flag ``--stiffness`` for
``ball_stiffness_N_per_m``) are read as it, and say so on stderr (:func:`canonical`).
"""

from __future__ import annotations

import dataclasses
import difflib
import sys
from collections.abc import Iterable, Mapping

from taichi_cbr.core import catalogue
from taichi_cbr.core.declarations import Declaration, declarations


@dataclasses.dataclass(frozen=True)
class Entry:
    """One registered parameter: ``name`` (what a user types), the ``group`` it belongs to,
    its :class:`~taichi_cbr.core.declarations.Declaration` and its default."""

    name: str
    group: str
    declaration: Declaration
    default: object

    def describe(self) -> str:
        d = self.declaration
        text = f"{self.name} = {self.default!r} ({d.allowed()}; {d.stage}): {d.doc}"
        if d.aliases:
            text += f" [also: {', '.join(d.aliases)}]"
        if d.scale is not None:
            text += f" [calibration: {d.scale} scale, coarse {', '.join(f'{v:g}' for v in d.coarse)}]"
        if d.candidate is not None:
            c = d.candidate
            text += (f" [diagnosis candidate {c.name}: {c.low:g}-{c.high:g}, grid {', '.join(f'{v:g}' for v in c.grid)}, "
                     f"{c.stage}{', default' if c.default else ''}]")
        return text


_GROUPS: dict[str, object] = {}  # group name -> dataclass (or a callable returning it)


def register_group(group: str, cls) -> None:
    """Register the declared fields of dataclass ``cls`` (or a zero-argument callable returning
    it, imported on first use) under ``group``."""
    _GROUPS[group] = cls


def _contact_law_parameters(name: str):
    from taichi_cbr.contact import law_class

    return law_class(name).Parameters


def _groups() -> dict:
    """The registered groups, with a ``contact:<law>`` group for every law of the catalogue that
    has parameters (asked each time: a law registered later is found too)."""
    out = {}
    for group, cls in _GROUPS.items():
        out[group] = cls
        if group == "micro":
            for name in catalogue.laws():
                params = _contact_law_parameters(name)
                if dataclasses.fields(params):
                    out[f"contact:{name}"] = params
    return out


def _micro():
    from taichi_cbr.lab.params import MicroParameters

    return MicroParameters


def _forming():
    from taichi_cbr.lab.specimen import FormingProtocol

    return FormingProtocol


register_group("micro", _micro)


def _crushing():
    from taichi_cbr.engine.crushing import CrushingConfig

    return CrushingConfig


register_group("forming", _forming)
register_group("crushing", _crushing)


def entries() -> dict[str, Entry]:
    """Every registered parameter by name."""
    out: dict[str, Entry] = {}
    for group, cls in _groups().items():
        cls = cls if dataclasses.is_dataclass(cls) else cls()
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        for name, decl in declarations(cls).items():
            if name in out:
                raise RuntimeError(f"parameter {name!r} is declared by {out[name].group} and {group}")
            out[name] = Entry(name, group, decl, defaults[name])
    return out


def aliases() -> dict[str, str]:
    """Every other name of a registered parameter -> its name (its declaration's ``aliases``)."""
    out = {}
    for name, e in entries().items():
        for alias in e.declaration.aliases:
            out[alias] = name
    return out


_ALIASES_USED: dict = {}  # alias -> parameter, not said yet


def say_alias(alias: str, name: str) -> None:
    """Note that ``alias`` was read as the parameter ``name`` (:func:`say_aliases` tells the user)."""
    _ALIASES_USED.setdefault(alias, name)


def say_aliases(quiet: bool = False) -> None:
    """Tell the user (stderr) the name of each alias read since the last call, and forget them
    (``quiet``: forget only). The CLI calls it when a command is done; after a refused one quietly,
    its one error line naming the parameter itself."""
    if not quiet:
        for alias, name in _ALIASES_USED.items():
            print(f"taichi-cbr: {alias} is the parameter {name}", file=sys.stderr)
    _ALIASES_USED.clear()


def canonical(name: str, quiet: bool = False) -> str:
    """The name of the parameter ``name`` stands for: itself, or the parameter an alias names
    (noted for :func:`say_aliases` unless ``quiet``); unknown names are returned as they are."""
    if name in entries():
        return name
    target = aliases().get(name)
    if target is None:
        return name
    if not quiet:
        say_alias(name, target)
    return target


def entry(name: str) -> Entry:
    """The entry ``name`` (or an alias of it, quietly); ValueError naming the closest known names otherwise."""
    known = entries()
    name = canonical(name, quiet=True)
    if name not in known:
        close = difflib.get_close_matches(name, known, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; known: {', '.join(sorted(known))}"
        raise ValueError(f"unknown parameter {name!r}{hint} (taichi-cbr parameters lists them)")
    return known[name]


def parse_value(name: str, text: str):
    """The value of ``NAME=VALUE`` text for parameter ``name``, converted and range-checked."""
    decl = entry(name).declaration
    raw = text.strip()
    if decl.optional and raw.lower() in ("none", "default", ""):
        return None
    if decl.choices is not None:
        return decl.check(name, raw)
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{name} must be a number in {decl.allowed()}, got {raw!r}") from None
    return decl.check(name, value)


def parse_settings(pairs: Iterable[str]) -> dict:
    """``["rolling_friction=0.2", ...]`` -> ``{"rolling_friction": 0.2, ...}`` (each checked)."""
    out = {}
    for pair in pairs or ():
        name, sep, value = pair.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--set takes NAME=VALUE, got {pair!r}")
        name = canonical(name)
        if name in out:
            raise ValueError(f"parameter {name} is set twice")
        out[name] = parse_value(name, value)
    return out


def split_by_group(settings: Mapping) -> dict[str, dict]:
    """Settings grouped by the group of each name: ``{"micro": {...}, "contact:rolling": {...}}``."""
    out: dict[str, dict] = {}
    for name, value in settings.items():
        out.setdefault(entry(name).group, {})[name] = value
    return out


def micro_parameters(settings: Mapping, base=None):
    """``base`` (default MicroParameters()) with the ``micro`` and ``contact:*`` settings applied.

    A contact parameter of another model than the run's is refused with both names.
    """
    from taichi_cbr.lab.params import MicroParameters

    params = base if base is not None else MicroParameters()
    groups = split_by_group(settings)
    micro = groups.pop("micro", {})
    if micro:
        params = params.with_values(micro)
    contact = {}
    for group, values in groups.items():
        if not group.startswith("contact:"):
            continue
        law = group.split(":", 1)[1]
        if law not in catalogue.model_laws(params.contact_model):
            name = next(iter(values))
            raise ValueError(f"{name} is a parameter of contact model {law!r}, but the run's contact_model is "
                             f"{params.contact_model!r} (set contact_model={law})")
        contact.update(values)
    return params.with_values(contact) if contact else params


def forming_protocol(settings: Mapping, protocol):
    """``protocol`` (a FormingProtocol or a preset name) with the ``forming`` settings applied."""
    from taichi_cbr.lab.specimen import get_protocol

    forming = split_by_group(settings).get("forming", {})
    if isinstance(protocol, str):
        return get_protocol(protocol, **forming)
    return dataclasses.replace(protocol, **forming) if forming else protocol


def crushing_config(settings: Mapping, base=None, seed: int | None = None):
    """The CrushingConfig of the ``crushing`` settings over ``base`` (None: off unless a crushing
    setting is given, then the defaults with them); ``seed`` draws the strengths when given."""
    crushing = split_by_group(settings).get("crushing", {})
    if not crushing and base is None:
        return None
    from taichi_cbr.engine.crushing import CrushingConfig

    extra = {} if seed is None or "seed" in crushing else {"seed": seed}
    return dataclasses.replace(base if base is not None else CrushingConfig(), **crushing, **extra)


def parameter_table(params, extra: Mapping | None = None, sources: Mapping | None = None) -> dict:
    """The whole set of a run for result files: ``{name: {"value", "unit", "stage", "source"}}``.

    ``params``: the run's MicroParameters; ``extra``: values of other groups by name (e.g. the
    forming protocol's, :func:`declared_values`);
    ``sources``: name -> "user" / "specimen file" / ... (default "default" where the value is
    the declared default, else "set").
    """
    table = {}
    values = {**params.to_dict(), **params.to_dict()["contact_parameters"], **(extra or {})}
    laws = catalogue.model_laws(params.contact_model)
    for name, e in entries().items():
        if e.group.startswith("contact:") and e.group.split(":", 1)[1] not in laws:
            continue
        if name not in values:
            continue
        value = values[name]
        source = (sources or {}).get(name) or ("default" if value == e.default else "set")
        table[name] = {"value": value, "unit": e.declaration.unit, "stage": e.declaration.stage, "source": source}
    return table


def declared_values(obj) -> dict:
    """The declared fields of a parameter object (e.g. a FormingProtocol) by name."""
    return {name: getattr(obj, name) for name in declarations(obj)}


def listing() -> str:
    """Every registered parameter, a line each, grouped (``taichi-cbr parameters``)."""
    lines = []
    current = None
    for name, e in entries().items():
        if e.group != current:
            current = e.group
            lines.append(f"[{current}]")
        lines.append("  " + e.describe())
    return "\n".join(lines)
