"""What a recording's facts (:mod:`taichi_cbr.lab.lab_facts`) change in a diagnosis.

A fact either sets the virtual test up as the lab's was, or narrows a candidate's prior, or is
said and recorded; none is a hard constraint on the explanations.

* ``porosity`` (or the two densities): the baseline is formed to it and density is no candidate
  (:func:`taichi_cbr.studies.diagnosis.diagnose`, as ``--recorded-porosity``).
* ``piston_diameter_mm``: the virtual piston takes the lab's diameter (it must pass the surcharge
  ring's hole, ``PenetrationConfig.surcharge_hole_diameter_m``); ``surcharge_mass_kg``: the ring
  weighs the lab's load blocks. Both replace the penetration's setting, so every run is the lab's
  test (a library of other settings is not used).
* ``lubricated``: the mould-wall friction candidate's prior puts
  :data:`~taichi_cbr.studies.evidence.FACT_PRIOR_MASS` (0.9) on :data:`LUBRICATED_WALL_FRICTION`
  (yes: a greased or lined wall) or on :data:`DRY_WALL_FRICTION` (no), the rest on the remainder of
  its range.
* ``soaked``: said and recorded: the model holds no water, so a soaked specimen's softening can only
  show as a lower force level, a stiffness or a discrepancy.
* ``rate_mm_per_min``, ``standard``, ``compaction``, ``specimen``: recorded. A lab's rate is the
  rate of a quasi-static test, as the virtual default is (lab/lab_facts.py); the speed candidate
  stays what it is, the virtual test being too fast.

Parallel specimens must agree on a setup fact; a prior fact is used where they all state the same.
"""

from __future__ import annotations

from dataclasses import replace

from taichi_cbr.lab.lab_facts import LabFacts
from taichi_cbr.studies.evidence import FACT_PRIOR_MASS

#: wall friction coefficients of a greased or lined mould wall against crushed stone (grease or a
#: PTFE sheet on steel: 0.05-0.2, with the grains' edges cutting in) and of a dry steel wall (0.3-1:
#: the reference paper's 0.7 among them); the candidate's range is 0.1-1
LUBRICATED_WALL_FRICTION = (0.1, 0.3)
DRY_WALL_FRICTION = (0.3, 1.0)
#: a stated piston differing from the simulated one by less than this is the same piston [mm]
PISTON_TOLERANCE_MM = 0.05
#: a stated surcharge differing by less than this is the same surcharge [kg]
SURCHARGE_TOLERANCE_KG = 0.01


class LabFactsConflict(ValueError):
    """Parallel specimens state different values of a fact that sets the test up."""


def _common(facts: list[LabFacts], key: str):
    """The value every specimen that states ``key`` gives (None: none states it); several: error."""
    stated = [(f.get(key), f.source.get(key)) for f in facts if f.get(key) is not None]
    values = {v for v, _ in stated}
    if len(values) > 1:
        raise LabFactsConflict(f"the parallel specimens state different {key}: "
                               + ", ".join(f"{v:g} ({where})" if isinstance(v, float) else f"{v} ({where})"
                                           for v, where in stated))
    return stated[0][0] if stated else None


def penetration_from_facts(penetration, facts: list[LabFacts]) -> tuple[object, list[str]]:
    """The :class:`~taichi_cbr.lab.penetration.PenetrationConfig` of the lab's test: the stated piston
    diameter and surcharge mass in place of ``penetration``'s, and what changed, in words."""
    notes = []
    piston = _common(facts, "piston_diameter_mm")
    if piston is not None and abs(piston - penetration.indenter_diameter_m * 1e3) > PISTON_TOLERANCE_MM:
        hole_mm = penetration.surcharge_hole_diameter_m * 1e3
        if piston >= hole_mm:
            raise LabFactsConflict(f"piston_diameter_mm = {piston:g} mm: the virtual test's piston must pass the "
                                   f"surcharge ring's {hole_mm:g} mm hole (give a piston below {hole_mm:g} mm, or "
                                   f"leave the fact out to compare with the {penetration.indenter_diameter_m * 1e3:g} mm piston)")
        notes.append(f"the recording states a {piston:g} mm piston: the virtual piston is {piston:g} mm "
                     f"(not {penetration.indenter_diameter_m * 1e3:g} mm)")
        penetration = replace(penetration, indenter_diameter_m=piston / 1e3)
    mass = _common(facts, "surcharge_mass_kg")
    if mass is not None and abs(mass - penetration.surcharge_mass_kg) > SURCHARGE_TOLERANCE_KG:
        notes.append(f"the recording states a {mass:g} kg surcharge: the ring weighs {mass:g} kg "
                     f"(not {penetration.surcharge_mass_kg:g} kg)")
        penetration = replace(penetration, surcharge_mass_kg=float(mass))
    return penetration, notes


def candidates_from_facts(candidates, facts: list[LabFacts]) -> tuple[list, list[str]]:
    """The candidates with the priors the facts narrow (module docstring), and what was narrowed."""
    notes, out = [], []
    try:
        lubricated = _common(facts, "lubricated")
    except LabFactsConflict as exc:
        lubricated = None
        notes.append(f"{exc}: no prior from it")
    for c in candidates:
        if c.name == "wall_friction" and lubricated is not None:
            favoured = LUBRICATED_WALL_FRICTION if lubricated else DRY_WALL_FRICTION
            lo, hi = max(c.low, favoured[0]), min(c.high, favoured[1])
            if lo < hi:
                why = f"the mould {'was' if lubricated else 'was not'} lubricated"
                c = replace(c, prior_favoured=(lo, hi))
                notes.append(f"{why}: the prior of {c.effect} holds {FACT_PRIOR_MASS:g} on {lo:g}-{hi:g}")
        out.append(c)
    return out, notes


def said_facts(facts: list[LabFacts]) -> list[str]:
    """What the diagnosis says about facts it records but cannot model."""
    notes = []
    if any(f.get("soaked") for f in facts):
        notes.append("the specimen was soaked: the model holds no water, so a soaked specimen's softening shows "
                     "only as a lower force level, a stiffness or a discrepancy")
    return notes
