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
