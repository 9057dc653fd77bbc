"""Tests for taichi_cbr.lab.gradation: eq. 11-17 counts, Table 1/3 data, validation, files."""

import json
import math
import sys

import numpy as np
import pytest

from taichi_cbr.lab.gradation import (
    DEFAULT_POROSITY,
    GRADATION_ONE,
    GRADATION_THREE,
    GRADATION_TWO,
    NAMED_SPECIMENS,
    SINGLE_SIZE_GRADATIONS,
    TABLE3_STIFFNESS_N_PER_M,
    Gradation,
    GradationFileError,
    SizeClass,
    SpecimenSpec,
    gradation_from_mapping,
    layer_split,
    load_gradation,
    named_specimen,
    particle_counts,
    sample_radii,
    table3_stiffness,
)

# --------------------------------------------------------------------------- #
# Eq. 17 by hand
# --------------------------------------------------------------------------- #
# N_i = V0 (1 - poros) alpha_i / (4/3 pi R_ave^3),
#   V0 = pi D^2/4 H = pi * 0.15^2 / 4 * 0.12 = 2.12058e-3 m^3,
#   at poros 0.40: V = 1.27235e-3 m^3 (eq. 11),
#   R_ave = (d_i + d_{i+1}) / 4 (eq. 16).
V_SOLID = math.pi * 0.15**2 / 4.0 * 0.12 * (1.0 - 0.40)


def hand_count(d_lo_mm, d_hi_mm, alpha):
    r_ave = (d_lo_mm + d_hi_mm) / 4.0 / 1000.0
    return V_SOLID * alpha / (4.0 / 3.0 * math.pi * r_ave**3)


# Single sizes (alpha = 1), unrounded:
#   4.75-9.5 : R_ave 3.5625 mm -> 6718.18  -> 6718
#   9.5-13.2 : R_ave 5.675  mm -> 1661.95  -> 1662
#   13.2-16  : R_ave 7.3    mm ->  780.81  ->  781
#   16-19    : R_ave 8.75   mm ->  453.41  ->  453
#   19-26.5  : R_ave 11.375 mm ->  206.38  ->  206
SINGLE_COUNTS_040 = {"4.75": 6718, "9.5": 1662, "13.2": 781, "16": 453, "19": 206}

# Gradation one (alpha = 0.40, 0.20, 0.10, 0.12, 0.18):
#   2687.27, 332.39, 78.08, 54.41, 37.15 -> 2687, 332, 78, 54, 37 = 3188
#   (the unrounded sum is 3189.30, which rounds to 3189)
GRADATION_ONE_COUNTS_040 = (2687, 332, 78, 54, 37)
# Gradation two (0.34, 0.18, 0.11, 0.12, 0.25): 2284.18, 299.15, 85.89, 54.41, 51.59
GRADATION_TWO_COUNTS_040 = (2284, 299, 86, 54, 52)  # = 2775
# Gradation three (0.27, 0.17, 0.13, 0.13, 0.30): 1813.91, 282.53, 101.51, 58.94, 61.91
GRADATION_THREE_COUNTS_040 = (1814, 283, 102, 59, 62)  # = 2320 (unrounded sum 2318.80)


def test_hand_formula_matches_the_numbers_written_above():
    assert round(hand_count(4.75, 9.5, 1.0)) == 6718
    assert hand_count(4.75, 9.5, 0.40) == pytest.approx(2687.27, abs=0.01)
    assert hand_count(19, 26.5, 0.18) == pytest.approx(37.15, abs=0.01)


@pytest.mark.parametrize("key, expected", sorted(SINGLE_COUNTS_040.items()))
def test_single_size_counts_eq17(key, expected):
    spec = SpecimenSpec(f"single-{key}", SINGLE_SIZE_GRADATIONS[key], porosity=0.40)
    lo, hi = SINGLE_SIZE_GRADATIONS[key].sieve_mm
    assert particle_counts(spec) == (expected,)
    assert expected == round(hand_count(lo, hi, 1.0))


def test_gradation_one_counts_per_class_eq17():
    spec = SpecimenSpec("g1", GRADATION_ONE, porosity=0.40)
    counts = particle_counts(spec)
    assert counts == GRADATION_ONE_COUNTS_040
    s = (4.75, 9.5, 13.2, 16, 19, 26.5)
    p = (0, 40, 60, 70, 82, 100)
    by_hand = tuple(round(hand_count(s[i], s[i + 1], (p[i + 1] - p[i]) / 100)) for i in range(5))
    assert counts == by_hand
    assert sum(counts) == 3188
    # 3189 is the rounded unrounded sum
    assert round(sum(hand_count(s[i], s[i + 1], (p[i + 1] - p[i]) / 100) for i in range(5))) == 3189


def test_gradation_two_and_three_counts():
    assert particle_counts(SpecimenSpec("g2", GRADATION_TWO, 0.40)) == GRADATION_TWO_COUNTS_040
    assert sum(GRADATION_TWO_COUNTS_040) == 2775
    assert particle_counts(SpecimenSpec("g3", GRADATION_THREE, 0.40)) == GRADATION_THREE_COUNTS_040
    assert sum(GRADATION_THREE_COUNTS_040) == 2320


def test_counts_scale_with_solid_fraction_and_volume():
    a = particle_counts(SpecimenSpec("a", SINGLE_SIZE_GRADATIONS["4.75"], 0.40))[0]
    b = particle_counts(SpecimenSpec("b", SINGLE_SIZE_GRADATIONS["4.75"], 0.70))[0]
    assert b == round(6718.18 * 0.30 / 0.60)
    c = particle_counts(SpecimenSpec("c", SINGLE_SIZE_GRADATIONS["4.75"], 0.40, height_m=0.24))[0]
    assert c == round(2 * 6718.18)
    assert a == 6718


# --------------------------------------------------------------------------- #
# Size classes and Table 3
# --------------------------------------------------------------------------- #


def test_size_classes_of_gradation_one():
    classes = GRADATION_ONE.size_classes()
    assert [(c.d_min_mm, c.d_max_mm) for c in classes] == [
        (4.75, 9.5), (9.5, 13.2), (13.2, 16), (16, 19), (19, 26.5)
    ]
    assert [c.volume_fraction for c in classes] == pytest.approx([0.40, 0.20, 0.10, 0.12, 0.18])
    assert sum(c.volume_fraction for c in classes) == pytest.approx(1.0)
    assert all(c.friction == 0.5 for c in classes)


@pytest.mark.parametrize(
    "lo, k", [(4.75, 0.88e7), (9.5, 0.98e7), (13.2, 1.10e7), (16, 1.25e7), (19, 2.05e7)]
)
def test_table3_default_stiffness_per_class(lo, k):
    (cls,) = SINGLE_SIZE_GRADATIONS[f"{lo:g}"].size_classes()
    assert cls.kn_N_per_m == k and cls.ks_N_per_m == k
    by_lower = {c.d_min_mm: c.kn_N_per_m for c in GRADATION_TWO.size_classes()}
    assert by_lower[lo] == k


def test_table3_nearest_size_for_unlisted_lower_sizes():
    assert table3_stiffness(2.36) == TABLE3_STIFFNESS_N_PER_M[4.75]
    assert table3_stiffness(31.5) == TABLE3_STIFFNESS_N_PER_M[19.0]
    assert table3_stiffness(12.0) == TABLE3_STIFFNESS_N_PER_M[13.2]
    g = Gradation("coarse", (2.36, 4.75, 31.5, 37.5), (0, 50, 60, 100))
    assert [c.kn_N_per_m for c in g.size_classes()] == [0.88e7, 0.88e7, 2.05e7]


def test_zero_retained_interval_is_skipped():
    g = Gradation("gap", (4.75, 9.5, 13.2, 16), (0, 50, 50, 100))
    classes = g.size_classes()
    assert [(c.d_min_mm, c.d_max_mm) for c in classes] == [(4.75, 9.5), (13.2, 16)]
    assert len(particle_counts(SpecimenSpec("gap", g, 0.4))) == 2


def test_stiffness_override_number_and_mapping():
    assert {c.kn_N_per_m for c in GRADATION_ONE.size_classes(stiffness=2e7)} == {2e7}
    classes = GRADATION_ONE.size_classes(stiffness={9.5: 3e7, 19: 4e7}, friction=0.3)
    assert [c.kn_N_per_m for c in classes] == [0.88e7, 3e7, 1.10e7, 1.25e7, 4e7]
    assert [c.ks_N_per_m for c in classes] == [0.88e7, 3e7, 1.10e7, 1.25e7, 4e7]
    assert all(c.friction == 0.3 for c in classes)
    # a Table 3 size not in this gradation is accepted (one mapping for all specimens)
    assert SINGLE_SIZE_GRADATIONS["16"].size_classes(stiffness={4.75: 1e7, 16: 5e6})[0].kn_N_per_m == 5e6


def test_stiffness_override_errors():
    with pytest.raises(ValueError, match="stiffness.*7 mm"):
        GRADATION_ONE.size_classes(stiffness={7.0: 1e7})
    with pytest.raises(ValueError, match="stiffness"):
        GRADATION_ONE.size_classes(stiffness=-1.0)
    with pytest.raises(ValueError, match="friction"):
        GRADATION_ONE.size_classes(friction=-0.1)


def test_size_class_radii_eq16():
    c = SizeClass(4.75, 9.5, 1.0, 1e7, 1e7, 0.5)
    assert c.r_min_m == pytest.approx(2.375e-3)
    assert c.r_max_m == pytest.approx(4.75e-3)
    assert c.r_ave_m == pytest.approx(3.5625e-3)
    assert c.label == "4.75-9.5 mm"


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(d_min_mm=0), "d_min_mm"),
        (dict(d_min_mm=-1), "d_min_mm"),
        (dict(d_max_mm=4.0), "d_max_mm"),
        (dict(d_max_mm=float("nan")), "d_max_mm"),
        (dict(volume_fraction=0.0), "volume_fraction"),
        (dict(volume_fraction=1.5), "volume_fraction"),
        (dict(kn_N_per_m=0), "kn_N_per_m"),
        (dict(ks_N_per_m=-5), "ks_N_per_m"),
        (dict(friction=-0.1), "friction"),
        (dict(friction="a lot"), "friction"),
    ],
)
def test_size_class_validation(kwargs, field):
    args = dict(d_min_mm=4.75, d_max_mm=9.5, volume_fraction=1.0, kn_N_per_m=1e7, ks_N_per_m=1e7, friction=0.5)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        SizeClass(**args)


def test_size_class_range_in_message():
    with pytest.raises(ValueError, match=r"volume_fraction must be in \(0, 1\], got 1.5"):
        SizeClass(4.75, 9.5, 1.5, 1e7, 1e7, 0.5)
    with pytest.raises(ValueError, match=r"friction must be >= 0"):
        SizeClass(4.75, 9.5, 1.0, 1e7, 1e7, -1)


# --------------------------------------------------------------------------- #
# Gradation validation
# --------------------------------------------------------------------------- #


def test_paper_gradations():
    assert GRADATION_ONE.sieve_mm == (4.75, 9.5, 13.2, 16.0, 19.0, 26.5)
    assert GRADATION_ONE.passing_percent == (0, 40, 60, 70, 82, 100)
    assert GRADATION_TWO.passing_percent == (0, 34, 52, 63, 75, 100)
    assert GRADATION_THREE.passing_percent == (0, 27, 44, 57, 70, 100)
    assert {k: g.sieve_mm for k, g in SINGLE_SIZE_GRADATIONS.items()} == {
        "4.75": (4.75, 9.5), "9.5": (9.5, 13.2), "13.2": (13.2, 16.0), "16": (16.0, 19.0), "19": (19.0, 26.5)
    }
    assert all(g.passing_percent == (0, 100) for g in SINGLE_SIZE_GRADATIONS.values())


def test_gradation_accepts_lists_and_is_hashable():
    g = Gradation("g", [4.75, 9.5], [0, 100])
    assert g.sieve_mm == (4.75, 9.5) and isinstance(g.passing_percent, tuple)
    hash(g)


@pytest.mark.parametrize(
    "sieves, passing, pattern",
    [
        ((4.75,), (100,), "sieve_mm needs at least 2"),
        ((4.75, 9.5), (0, 50, 100), "passing_percent must have one value per sieve"),
        ((4.75, 13.2, 9.5), (0, 50, 100), "sieve_mm must increase strictly: 9.5 follows 13.2"),
        ((4.75, 4.75), (0, 100), "sieve_mm must increase strictly"),
        ((0, 4.75), (0, 100), r"sieve_mm\[0\]"),
        ((4.75, 9.5, 13.2), (0, 60, 50), "passing_percent must not decrease.*60 % at 9.5 mm.*50 % at 13.2 mm"),
        ((4.75, 9.5), (5, 100), "passing_percent must start at 0.*got 5"),
        ((4.75, 9.5), (0, 90), "passing_percent must end at 100.*got 90"),
        ((4.75, 9.5, 13.2), (0, 120, 100), r"passing_percent values must be within \[0, 100\], got 120"),
        ((4.75, 9.5), (-1, 100), "passing_percent values must be within"),
        ((4.75, 9.5), (0, float("nan")), "passing_percent"),
    ],
)
def test_gradation_validation(sieves, passing, pattern):
    with pytest.raises(ValueError, match=pattern):
        Gradation("bad", sieves, passing)


def test_gradation_name_validation():
    with pytest.raises(ValueError, match="name"):
        Gradation("", (4.75, 9.5), (0, 100))


# --------------------------------------------------------------------------- #
# Specimens
# --------------------------------------------------------------------------- #


def test_named_specimens_and_default_porosity():
    assert set(NAMED_SPECIMENS) == {
        "gradation-one", "gradation-two", "gradation-three",
        "single-4.75", "single-9.5", "single-13.2", "single-16", "single-19",
    }
    assert set(DEFAULT_POROSITY) == set(NAMED_SPECIMENS)
    for name in NAMED_SPECIMENS:
        spec = named_specimen(name)
        assert spec.name == name
        assert spec.porosity == DEFAULT_POROSITY[name]
        assert (spec.diameter_m, spec.height_m, spec.density_kg_m3) == (0.15, 0.12, 2700.0)
    assert named_specimen("single-19").gradation is SINGLE_SIZE_GRADATIONS["19"]
    assert named_specimen("gradation-two").gradation is GRADATION_TWO
    assert named_specimen("single-19", porosity=0.40).porosity == 0.40
    assert particle_counts(named_specimen("single-19", porosity=0.40)) == (206,)


def test_named_specimen_unknown_lists_valid_names():
    with pytest.raises(ValueError, match="gradation-four.*gradation-one.*single-19"):
        named_specimen("gradation-four")


def test_specimen_volumes():
    spec = named_specimen("gradation-one", porosity=0.40)
    assert spec.volume_m3 == pytest.approx(2.120575e-3, rel=1e-6)
    assert spec.solid_volume_m3 == pytest.approx(V_SOLID)
    assert spec.size_classes() == GRADATION_ONE.size_classes()


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(porosity=1.2), r"porosity must be in \(0, 1\), got 1.2"),
        (dict(porosity=0.0), "porosity"),
        (dict(porosity=1.0), "porosity"),
        (dict(diameter_m=0.0), "diameter_m"),
        (dict(height_m=-0.1), "height_m"),
        (dict(density_kg_m3=0), "density_kg_m3"),
        (dict(name=""), "name"),
        (dict(gradation="gradation-one"), "gradation"),
        (dict(diameter_m=0.05), "size class 19-26.5 mm.*too big for the mould"),
    ],
)
def test_specimen_validation(kwargs, pattern):
    args = dict(name="s", gradation=GRADATION_ONE, porosity=0.4)
    args.update(kwargs)
    with pytest.raises(ValueError, match=pattern):
        SpecimenSpec(**args)


def test_specimen_too_big_class_named():
    g = Gradation("boulders", (19, 26.5, 75), (0, 50, 100))
    with pytest.raises(ValueError, match="26.5-75 mm"):
        SpecimenSpec("b", g, 0.4)


# --------------------------------------------------------------------------- #
# Layers and radii
# --------------------------------------------------------------------------- #


def test_layer_split_exact_and_deterministic():
    layers = layer_split((2687, 332, 78, 54, 37))
    assert layers == [(896, 111, 26, 18, 13), (896, 111, 26, 18, 12), (895, 110, 26, 18, 12)]
    assert tuple(map(sum, zip(*layers))) == (2687, 332, 78, 54, 37)
    assert layer_split((6718,)) == [(2240,), (2239,), (2239,)]
    assert layer_split((5, 0), n_layers=2) == [(3, 0), (2, 0)]
    assert layer_split((7,), n_layers=1) == [(7,)]
    for name in NAMED_SPECIMENS:
        counts = particle_counts(named_specimen(name))
        layers = layer_split(counts)
        assert len(layers) == 3
        assert tuple(map(sum, zip(*layers))) == counts
        for c, col in zip(counts, zip(*layers)):
            assert max(col) - min(col) <= 1 and col[0] >= col[-1]


@pytest.mark.parametrize("counts, n, field", [((1, -1), 3, "counts"), ((1.5,), 3, "counts"), ((3,), 0, "n_layers")])
def test_layer_split_validation(counts, n, field):
    with pytest.raises(ValueError, match=field):
        layer_split(counts, n)


def test_sample_radii_uniform_in_class():
    (c,) = SINGLE_SIZE_GRADATIONS["4.75"].size_classes()
    r = sample_radii(c, 20000, np.random.default_rng(3))
    assert r.shape == (20000,)
    assert r.min() >= 2.375e-3 and r.max() <= 4.75e-3
    assert r.mean() == pytest.approx(3.5625e-3, rel=0.01)
    np.testing.assert_array_equal(r, sample_radii(c, 20000, np.random.default_rng(3)))
    assert sample_radii(c, 0, np.random.default_rng(0)).shape == (0,)
    with pytest.raises(ValueError, match="n must"):
        sample_radii(c, -1, np.random.default_rng(0))


# --------------------------------------------------------------------------- #
# Files
# --------------------------------------------------------------------------- #


def test_load_toml(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text('name = "my-grading"\nsieve_mm = [4.75, 9.5, 19]\npassing_percent = [0, 40, 100]\n')
    g = load_gradation(p)
    assert g == Gradation("my-grading", (4.75, 9.5, 19), (0, 40, 100))


def test_load_toml_without_library(tmp_path, monkeypatch):
    p = tmp_path / "g.toml"
    p.write_text("sieve_mm = [4.75, 9.5]\npassing_percent = [0, 100]\n")
    monkeypatch.setitem(sys.modules, "tomllib", None)
    monkeypatch.setitem(sys.modules, "tomli", None)
    with pytest.raises(GradationFileError, match=r"g\.toml.*tomli.*JSON"):
        load_gradation(p)


def test_load_json_name_defaults_to_stem(tmp_path):
    p = tmp_path / "upper_limit.json"
    p.write_text(json.dumps({"sieve_mm": [4.75, 9.5, 13.2], "passing_percent": [0, 30, 100]}))
    g = load_gradation(p)
    assert g.name == "upper_limit" and g.passing_percent == (0, 30, 100)


def test_load_csv_with_comments(tmp_path):
    p = tmp_path / "g1.csv"
    p.write_text(
        "# gradation one, paper Table 1\n"
        "sieve_mm,passing_percent\n"
        "4.75,0\n9.5,40  # fine part removed\n\n13.2,60\n16,70\n19,82\n26.5,100\n"
    )
    g = load_gradation(p)
    assert g.sieve_mm == GRADATION_ONE.sieve_mm and g.passing_percent == GRADATION_ONE.passing_percent
    assert g.name == "g1"
    q = tmp_path / "swapped.csv"
    q.write_text("passing_percent, sieve_mm\n0,4.75\n100,9.5\n")
    assert load_gradation(q).sieve_mm == (4.75, 9.5)


@pytest.mark.parametrize(
    "fname, text, pattern",
    [
        ("bad.json", "{not json", r"bad\.json: not valid JSON"),
        ("bad.toml", "sieve_mm = [4.75,", r"bad\.toml: not valid TOML"),
        ("desc.json", '{"sieve_mm": [9.5, 4.75], "passing_percent": [100, 0]}', r"desc\.json: sieve_mm must increase strictly: 4.75 follows 9.5"),
        ("miss.json", '{"sieve_mm": [4.75, 9.5]}', r"miss\.json: missing key 'passing_percent'"),
        ("typo.toml", 'sieve_mm = [4.75, 9.5]\npassing = [0, 100]\n', r"typo\.toml: unknown key\(s\) passing"),
        ("str.json", '{"sieve_mm": "4.75", "passing_percent": [0, 100]}', r"str\.json: sieve_mm must be a list"),
        ("hdr.csv", "size,pass\n4.75,0\n9.5,100\n", r"hdr\.csv: line 1: header must be 'sieve_mm,passing_percent'"),
        ("num.csv", "sieve_mm,passing_percent\n4.75,0\n9.5,abc\n", r"num\.csv: line 3: not a number"),
        ("cols.csv", "sieve_mm,passing_percent\n4.75,0,1\n", r"cols\.csv: line 2: expected 2 values"),
        ("empty.csv", "# nothing\n", r"empty\.csv: empty CSV"),
        ("fall.csv", "sieve_mm,passing_percent\n4.75,0\n9.5,60\n13.2,50\n16,100\n", r"fall\.csv: passing_percent must not decrease"),
        ("g.yaml", "x", r"g\.yaml: unknown gradation file type"),
    ],
)
def test_bad_files(tmp_path, fname, text, pattern):
    p = tmp_path / fname
    p.write_text(text)
    with pytest.raises(GradationFileError, match=pattern):
        load_gradation(p)


def test_gradation_from_mapping():
    g = gradation_from_mapping({"name": "m", "sieve_mm": [4.75, 9.5], "passing_percent": [0, 100]})
    assert g == SINGLE_SIZE_GRADATIONS["4.75"].__class__("m", (4.75, 9.5), (0, 100))
    assert gradation_from_mapping({"sieve_mm": [4.75, 9.5], "passing_percent": [0, 100]}).name == "custom"
    with pytest.raises(ValueError, match="passing_percent"):
        gradation_from_mapping({"sieve_mm": [4.75, 9.5], "passing_percent": [0, 90]})
    with pytest.raises(ValueError, match="mapping"):
        gradation_from_mapping([1, 2])
