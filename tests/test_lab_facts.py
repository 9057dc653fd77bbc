"""What the lab knows: facts in a recording's '# key: value' lines or a sidecar file (lab/lab_facts.py)."""

import json

import numpy as np
import pytest

from conftest import cli_error_line
from taichi_cbr.lab.lab_facts import LabFactsError, combined_porosity, read_lab_facts


def recording(tmp_path, name="lab.csv", header=()):
    d = np.arange(0.0, 8.01, 0.5)
    lines = [f"# {h}" for h in header] + ["depth_mm,force_kN"] + [f"{a:g},{2.0 * a:.3f}" for a in d]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_facts_in_the_header_are_read_and_checked(tmp_path):
    path = recording(tmp_path, header=("standard: GBT50123", "rate_mm_per_min: 1", "dry_density_g_cm3: 2.25",
                                       "grain_density_g_cm3: 2.70", "lubricated: no", "specimen: 2 of 3",
                                       "operator: K. Li"))
    facts = read_lab_facts(path)
    assert facts.get("standard") == "gbt50123" and facts.get("rate_mm_per_min") == 1.0
    assert facts.get("lubricated") is False and facts.get("specimen") == "2 of 3"
    assert facts.porosity == pytest.approx(1 - 2.25 / 2.70)
    assert facts.other == {"operator": "K. Li"}  # unknown keys are kept as comments
    assert "# standard" in facts.source["standard"]


def test_a_sidecar_file_wins_over_the_header(tmp_path):
    path = recording(tmp_path, header=("porosity: 0.30",))
    (tmp_path / "lab.csv.json").write_text(json.dumps({"porosity": 0.35, "soaked": True}))
    facts = read_lab_facts(path)
    assert facts.porosity == 0.35 and facts.get("soaked") is True and facts.source["porosity"].endswith("(porosity)")
    toml_path = recording(tmp_path, "b.csv")
    (tmp_path / "b.csv.toml").write_text('porosity = 0.32\ncompaction = "98 blows x 3 layers"\n')
    assert read_lab_facts(toml_path).porosity == 0.32


@pytest.mark.parametrize("line, expected", [
    ("porosity: 35", "porosity = '35' must be a number in (0, 1]"),
    ("rate_mm_per_min: fast", "rate_mm_per_min = 'fast' must be a number in (0, 100] mm/min"),
    ("standard: bs1377", "standard = 'bs1377' must be one of gbt50123, astm-d1883"),
    ("soaked: maybe", "soaked = 'maybe' must be yes or no"),
])
def test_a_fact_out_of_range_names_the_file_the_key_and_the_range(tmp_path, line, expected):
    with pytest.raises(LabFactsError, match="lab.csv") as info:
        read_lab_facts(recording(tmp_path, header=(line,)))
    assert expected in str(info.value)


def test_a_porosity_that_contradicts_the_densities_is_an_error(tmp_path):
    path = recording(tmp_path, header=("porosity: 0.30", "dry_density_g_cm3: 2.0", "grain_density_g_cm3: 2.7"))
    with pytest.raises(LabFactsError, match="disagree by more than 0.01"):
        read_lab_facts(path)


def test_parallel_specimens_share_a_porosity_only_when_every_one_states_it(tmp_path):
    a = read_lab_facts(recording(tmp_path, "a.csv", ("porosity: 0.30",)))
    b = read_lab_facts(recording(tmp_path, "b.csv", ("porosity: 0.34",)))
    c = read_lab_facts(recording(tmp_path, "c.csv"))
    assert combined_porosity([a, b]) == pytest.approx(0.32) and combined_porosity([a, c]) is None


def test_diagnose_refuses_a_bad_fact_before_any_simulation(tmp_path, capsys):
    path = recording(tmp_path, header=("porosity: 1.5",))
    line = cli_error_line(capsys, ["diagnose", "--recording", str(path), "--specimen", "single-9.5", "--preset",
                                   "tiny", "--workers", "0", "--out", str(tmp_path / "o")])
    assert "porosity = '1.5'" in line


# --------------------------------------------------------------------------- what the facts change
def test_the_stated_piston_and_surcharge_set_the_virtual_test_up():
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.studies.lab_knowledge import LabFactsConflict, penetration_from_facts

    pen = PenetrationConfig()
    facts = [read_lab_facts_of({"piston_diameter_mm": "49.64", "surcharge_mass_kg": "4.5"})]
    lab, notes = penetration_from_facts(pen, facts)
    assert lab.indenter_diameter_m == pytest.approx(0.04964) and lab.surcharge_mass_kg == 4.5
    assert len(notes) == 2 and "49.64 mm piston" in notes[0] and "4.5 kg" in notes[1]
    same, none = penetration_from_facts(pen, [read_lab_facts_of({"piston_diameter_mm": "50", "surcharge_mass_kg": "5"})])
    assert same == pen and none == []  # the simulator's own piston and surcharge change nothing
    with pytest.raises(LabFactsConflict, match="must pass the surcharge ring's 52 mm hole"):
        penetration_from_facts(pen, [read_lab_facts_of({"piston_diameter_mm": "60"})])
    with pytest.raises(LabFactsConflict, match="different surcharge_mass_kg"):
        penetration_from_facts(pen, [read_lab_facts_of({"surcharge_mass_kg": "4.5"}),
                                     read_lab_facts_of({"surcharge_mass_kg": "5.5"})])


def read_lab_facts_of(values: dict):
    from taichi_cbr.lab.lab_facts import LabFacts, parse_fact

    return LabFacts({k: parse_fact(k, v, "test") for k, v in values.items()}, {k: "test" for k in values})


def test_a_lubricated_mould_narrows_the_wall_friction_prior_and_not_the_others():
    from taichi_cbr.studies.candidates import get_candidates
    from taichi_cbr.studies.evidence import FACT_PRIOR_MASS
    from taichi_cbr.studies.lab_knowledge import LUBRICATED_WALL_FRICTION, candidates_from_facts

    table = get_candidates(("wall_friction", "rolling"))
    greased, notes = candidates_from_facts(table, [read_lab_facts_of({"lubricated": "yes"})])
    wall = next(c for c in greased if c.name == "wall_friction")
    assert wall.prior_favoured == LUBRICATED_WALL_FRICTION and "was lubricated" in notes[0]
    assert next(c for c in greased if c.name == "rolling").prior_favoured is None
    values = np.linspace(wall.low, wall.high, 61)
    w = wall.prior_weights(values)
    inside = (values >= LUBRICATED_WALL_FRICTION[0]) & (values <= LUBRICATED_WALL_FRICTION[1])
    assert w.sum() == pytest.approx(1.0) and w[inside].sum() == pytest.approx(FACT_PRIOR_MASS, abs=0.02)
    plain = next(c for c in table if c.name == "wall_friction").prior_weights(values)
    assert plain[inside].sum() == pytest.approx((0.3 - 0.1) / (1.0 - 0.1), abs=0.02)  # uniform without the fact
    dry, _ = candidates_from_facts(table, [read_lab_facts_of({"lubricated": "no"})])
    assert next(c for c in dry if c.name == "wall_friction").prior_favoured == (0.3, 1.0)
    split, notes = candidates_from_facts(table, [read_lab_facts_of({"lubricated": "yes"}),
                                                 read_lab_facts_of({"lubricated": "no"})])
    assert all(c.prior_favoured is None for c in split) and "no prior from it" in notes[0]


def test_a_favoured_range_moves_the_evidence_of_a_family_that_fits_outside_it():
    """Two families that fit a recording equally well at opposite ends of the range: the fact makes
    the one inside its favoured range more probable, by about the prior's ratio."""
    from taichi_cbr.studies import evidence as ev

    d = np.linspace(0.5, 8, 16)
    y = 2.0 * d
    scatter = ev.Scatter(np.diag((0.05 * y) ** 2), dof=5)
    values = np.linspace(0.1, 1.0, 61)
    means = np.array([y * (1 + 0.5 * (v - 0.2) ** 2 / 0.01 * 0.01) for v in values])  # best at 0.2
    uniform = ev.family_evidence(scatter, y, means, ev.grid_prior_weights(values, (0.1, 1.0)))
    favoured = ev.family_evidence(scatter, y, means, ev.grid_prior_weights(values, (0.1, 1.0), (0.1, 0.3)))
    assert favoured["log_evidence"] > uniform["log_evidence"]
    disfavoured = ev.family_evidence(scatter, y, means, ev.grid_prior_weights(values, (0.1, 1.0), (0.5, 1.0)))
    assert disfavoured["log_evidence"] < uniform["log_evidence"]


def test_diagnose_refuses_a_piston_the_virtual_test_cannot_hold_before_any_simulation(tmp_path, capsys):
    path = recording(tmp_path, header=("piston_diameter_mm: 60",))
    line = cli_error_line(capsys, ["diagnose", "--recording", str(path), "--specimen", "single-9.5", "--preset",
                                   "tiny", "--workers", "0", "--out", str(tmp_path / "o")])
    assert "piston_diameter_mm = 60 mm" in line and "52 mm hole" in line
