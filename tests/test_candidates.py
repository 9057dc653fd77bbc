"""The diagnosis' candidates: the registry's (a Candidacy in a parameter's declaration) and the rows.

No simulation: the candidates' grids, ranges and RunSetups are compared against values written here.
"""

from __future__ import annotations

import pytest

from taichi_cbr.core.declarations import Candidacy
from taichi_cbr.engine.crushing import CrushingConfig
from taichi_cbr.lab import registry
from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.lab.specimen import get_protocol
from taichi_cbr.studies.candidates import (CANDIDATES, BaseSetup, candidate_names, get_candidates, parameter_value,
                                           registry_candidates, with_parameter)

SPEC = named_specimen("single-9.5", porosity=0.61)
TINY = get_protocol("tiny")


def _base(model="rolling", crushing=None, **micro):
    return BaseSetup(SPEC, TINY, MicroParameters(contact_model=model, **micro), PenetrationConfig(), crushing)


def _declared():
    return {name: e for name, e in registry.entries().items() if e.declaration.candidate is not None}


def test_every_parameter_declared_a_candidate_is_one_with_its_declared_range_grid_and_stage():
    declared = _declared()
    assert {e.declaration.candidate.name for e in declared.values()} == {
        "crushing", "crushing_m", "wall_friction", "ball_friction", "shear_ratio", "particle_density",
        "twisting_friction"}
    cands = {c.name: c for c in get_candidates(["all"])}
    assert [c.name for c in CANDIDATES] == list(cands)
    for name, e in declared.items():
        d = e.declaration.candidate
        c = cands[d.name]
        assert c.parameter == name and c.unit == e.declaration.unit
        assert (c.low, c.high, c.log, c.stage, c.grid) == (d.low, d.high, d.log, d.stage, d.grid)
        assert c.signature == dict(d.signature) and c.default == d.default
        assert c.values(_base()) == tuple(sorted(d.grid))
        assert c.setup(d.grid[0], _base()).reuse == (d.stage == "penetration")
    assert {c.name for c in registry_candidates()} == {e.declaration.candidate.name for e in declared.values()}


def test_the_new_candidates_declare_these_grids():
    cands = {c.name: c for c in get_candidates(["all"])}
    expected = {"ball_friction": ((0.1, 1.0), (0.25, 0.9), "penetration"),
                "twisting_friction": ((0.0, 0.3), (0.1, 0.3), "penetration"),
                "shear_ratio": ((0.1, 1.0), (0.25, 0.5), "penetration"),
                "particle_density": ((2000.0, 3200.0), (2300.0, 3100.0), "forming"),
                "crushing_m": ((1.0, 12.0), (1.5, 6.0), "penetration"),
                "grading_shift": ((0.7, 1.4), (0.8, 1.25), "forming")}
    for name, (rng, grid, stage) in expected.items():
        c = cands[name]
        assert ((c.low, c.high), c.values(_base()), c.stage, c.default) == (rng, grid, stage, False), name


def test_the_setups_set_the_named_parameter():
    base = _base(wall_friction=0.4)
    cands = {c.name: c for c in get_candidates(["all"])}
    s = cands["ball_friction"].setup(0.9, base)
    assert s.params == base.params.with_values({"ball_friction": 0.9}) and s.reuse and s.spec == base.spec
    assert cands["shear_ratio"].setup(0.25, base).params.ball_shear_ratio == 0.25
    s = cands["particle_density"].setup(2300.0, base)
    assert s.params.density_kg_m3 == 2300.0 and not s.reuse
    s = cands["twisting_friction"].setup(0.3, base)
    assert s.params.contact_model == "rolling" and s.params.contact["twisting_friction"] == 0.3
    assert s.params.contact["rolling_friction"] == base.params.contact["rolling_friction"]
    # crushing_m turns crushing on (the defaults for the rest) on a baseline without it
    s = cands["crushing_m"].setup(1.5, base)
    assert s.crushing == CrushingConfig(weibull_modulus=1.5) and s.reuse
    crushed = _base(crushing=CrushingConfig(sigma0_Pa=5e6))
    assert cands["crushing_m"].setup(6.0, crushed).crushing == CrushingConfig(sigma0_Pa=5e6, weibull_modulus=6.0)
    assert cands["crushing_m"].baseline_value(crushed) == 3.0 and cands["crushing_m"].baseline_value(base) is None
    assert cands["ball_friction"].baseline_value(base) == 0.5
    assert cands["twisting_friction"].baseline_value(base) == 0.0


def test_a_contact_law_parameter_on_a_baseline_without_the_law_changes_the_composition():
    linear, hertz = _base("linear"), _base("hertz", contact={"shear_modulus_Pa": 5e9})
    twisting = get_candidates(["twisting_friction"])[0]
    s = twisting.setup(0.1, linear)
    assert s.params.contact_model == "rolling" and s.reuse
    # the law's other friction is off: the effect is the twisting alone
    assert s.params.contact == {"rolling_friction": 0.0, "rolling_stiffness_factor": 1.0, "twisting_friction": 0.1}
    s = twisting.setup(0.1, hertz)
    assert s.params.contact_model == "hertz+rolling" and s.params.contact["shear_modulus_Pa"] == 5e9
    assert s.params.contact["rolling_friction"] == 0.0
    assert twisting.baseline_value(linear) is None and twisting.baseline_value(hertz) is None
    rolling = get_candidates(["rolling"])[0]
    assert rolling.setup(0.2, hertz).params.contact_model == "hertz+rolling"
    assert rolling.setup(0.2, linear).params == MicroParameters(contact_model="rolling",
                                                                contact={"rolling_friction": 0.2})
    with pytest.raises(ValueError, match="unknown parameter"):
        with_parameter(linear, "no_such_parameter", 1.0, True)
    assert parameter_value(linear, "rolling_friction") is None


def test_the_first_candidates_keep_their_grids_and_setups():
    rolled = _base("rolling", contact={"rolling_friction": 0.1})
    linear = _base("linear", wall_friction=0.4)
    cands = {c.name: c for c in get_candidates()}
    assert list(cands) == ["ball_stiffness", "rolling", "hertz", "crushing", "wall_friction", "density", "speed",
                           "seating", "frame_compliance"]
    assert all(c.default for c in cands.values())
    grids = {"ball_stiffness": (0.2, 5.0), "rolling": (0.02, 0.08, 0.2, 0.5), "hertz": (2e9, 2e10),
             "crushing": (1e6, 3e6, 1e7), "wall_friction": (0.1, 1.0), "density": (-0.03, 0.03)}
    for name, grid in grids.items():
        assert cands[name].values(linear) == grid, name
    assert cands["rolling"].values(rolled) == pytest.approx((0.1 / 3, 0.3))
    ranges = {"ball_stiffness": (0.1, 10.0), "rolling": (0.02, 0.5), "hertz": (1e9, 2e10), "crushing": (5e5, 2e7),
              "wall_friction": (0.1, 1.0), "density": (-0.03, 0.03), "speed": (0.002, 0.5)}
    for name, rng in ranges.items():
        assert (cands[name].low, cands[name].high) == rng, name
    assert [cands[n].stage for n in ("crushing", "wall_friction", "density")] == ["penetration", "penetration",
                                                                                 "forming"]
    assert cands["crushing"].signature == {"late_curvature": -1, "load_drops": 1, "ratio_5_2.5": -1}
    assert cands["wall_friction"].signature == {"late_curvature": 1, "log_level": 1}
    assert (cands["crushing"].two_sided, cands["wall_friction"].two_sided) == (False, True)
    # the setups: what the table gave before the registry's candidates joined it
    s = cands["crushing"].setup(3e6, linear)
    assert (s.params, s.crushing, s.reuse) == (linear.params, CrushingConfig(sigma0_Pa=3e6), True)
    assert cands["crushing"].baseline_value(linear) is None
    s = cands["wall_friction"].setup(1.0, linear)
    assert (s.params, s.crushing, s.reuse) == (MicroParameters(contact_model="linear", wall_friction=1.0), None, True)
    assert cands["wall_friction"].baseline_value(linear) == 0.4
    s = cands["rolling"].setup(0.08, linear)
    assert s.params == MicroParameters(contact_model="rolling", wall_friction=0.4, contact={"rolling_friction": 0.08})
    assert cands["rolling"].baseline_value(rolled) == 0.1 and cands["rolling"].baseline_value(linear) is None
    assert cands["hertz"].setup(2e9, rolled).params.contact_model == "hertz"


def test_the_grading_shift_scales_every_sieve_and_keeps_each_class_stiffness():
    base = _base()
    c = get_candidates(["grading_shift"])[0]
    s = c.setup(1.25, base)
    assert not s.reuse and c.baseline_value(base) == 1.0
    assert s.spec.gradation.sieve_mm == tuple(v * 1.25 for v in SPEC.gradation.sieve_mm)
    assert s.spec.gradation.passing_percent == SPEC.gradation.passing_percent
    assert s.spec.porosity == SPEC.porosity and s.spec.name == SPEC.name
    before = SPEC.size_classes(stiffness=None)
    after = s.spec.size_classes(stiffness=s.params.ball_stiffness_N_per_m)
    assert [k.kn_N_per_m for k in after] == [k.kn_N_per_m for k in before]
    assert [k.d_min_mm for k in after] == [k.d_min_mm * 1.25 for k in before]


def test_the_default_set_all_and_unknown_names():
    assert "all" in candidate_names() and "twisting_friction" in candidate_names()
    assert len(get_candidates(["all"])) == len(CANDIDATES) > len(get_candidates())
    assert [c.name for c in get_candidates(["twisting_friction", "rolling"])] == ["twisting_friction", "rolling"]
    with pytest.raises(ValueError, match=r"unknown candidate 'twist'.*\(or all\)"):
        get_candidates(["twist"])


def test_a_forming_option_cannot_be_a_candidate_of_the_penetration():
    from dataclasses import replace

    from taichi_cbr.studies.candidates import _candidate_of

    e = registry.entry("forming_friction")
    bad = replace(e, declaration=replace(e.declaration, candidate=Candidacy("ff", "x", (0.2,), 0.1, 1.0,
                                                                            "penetration")))
    with pytest.raises(ValueError, match="its stage must be forming"):
        _candidate_of(bad)
    good = replace(e, declaration=replace(e.declaration, candidate=Candidacy("ff", "x", (0.2,), 0.1, 1.0, "forming")))
    s = _candidate_of(good).setup(0.2, _base())
    assert s.protocol.forming_friction == 0.2 and not s.reuse


def test_a_candidacy_is_checked_where_it_is_declared():
    with pytest.raises(ValueError, match="stage must be one of"):
        Candidacy("x", "x", (1.0, 2.0), 0.5, 3.0, "post-processing")
    with pytest.raises(ValueError, match="the grid must be 1-3 values in 0.5-3"):
        Candidacy("x", "x", (1.0, 4.0), 0.5, 3.0, "forming")
    assert Candidacy("x", "x", (1,), 0, 2, "forming", signature={"log_level": 1}).signature == (("log_level", 1),)


def test_diagnose_accepts_a_registry_candidate(tmp_path):
    from taichi_cbr.cli import build_parser

    args = build_parser().parse_args(["diagnose", "--recording", str(tmp_path / "lab.csv"), "--candidate",
                                      "twisting_friction", "--candidate", "all"])
    assert args.candidate == ["twisting_friction", "all"]
    from taichi_cbr.studies.diagnosis import DiagnosisConfig, DiagnosisError

    assert DiagnosisConfig(candidates=("twisting_friction",)).candidates == ("twisting_friction",)
    with pytest.raises(DiagnosisError):
        DiagnosisConfig(candidates=("twist",))
