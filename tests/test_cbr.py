"""CBR arithmetic (GB/T 50123-2019, ASTM D1883) on hand-made force–depth curves.

Hand numbers: GB/T 50123 piston area A = pi * 0.025^2 = 1.963495e-3 m^2; ASTM D1883 piston
3 in^2 = 1.93548e-3 m^2.
Linear curve F = 5 kN/mm * depth:
  GB/T 50123  F(2.5) = 12.5 kN -> 6366.20 kPa -> 90.946 %;  F(5.0) = 25 kN -> 12732.40 kPa -> 121.261 %
  ASTM D1883  F(2.54) = 12.7 kN -> 6561.68 kPa -> 95.097 %; F(5.08) = 25.4 kN -> 13123.36 kPa -> 127.411 %
  (on a 50 mm piston the ASTM values would be 93.740 % and 125.593 %, 1.45 % lower)
"""

import json
import math

import numpy as np
import pytest

from taichi_cbr.lab.cbr import STANDARDS, CBRStandard, compute_cbr, seating_correction, validate_curve

AREA_M2 = math.pi * 0.025**2
ASTM_AREA_M2 = 3 * 0.0254**2


def linear_curve(step_mm=0.5, end_mm=8.0, slope_kN_per_mm=5.0):
    depth = np.arange(0.0, end_mm + 1e-9, step_mm)
    return depth, slope_kN_per_mm * depth


def toe_curve(depth, toe_mm=1.2, slope_kN_per_mm=5.0):
    """Quadratic toe F = a d^2 up to toe_mm, joined tangentially to a straight line.

    The line is F = slope * (d - toe_mm / 2): its depth-axis intercept, the seating
    offset, is toe_mm / 2 = 0.6 mm.
    """
    a = slope_kN_per_mm / (2 * toe_mm)
    return np.where(depth < toe_mm, a * depth**2, a * toe_mm**2 + slope_kN_per_mm * (depth - toe_mm))


# --- standards ----------------------------------------------------------------


def test_standards_numbers():
    gb, astm = STANDARDS["gbt50123"], STANDARDS["astm-d1883"]
    assert gb.depths_mm == (2.5, 5.0)
    assert gb.standard_pressures_kPa == (7000.0, 10500.0)
    assert astm.depths_mm == (2.54, 5.08)
    assert astm.standard_pressures_kPa == (6900.0, 10300.0)
    assert gb.piston_area_m2 == pytest.approx(1.963495e-3, rel=1e-6)
    assert gb.standard_forces_kN[0] == pytest.approx(13.74, abs=0.005)
    assert gb.standard_forces_kN[1] == pytest.approx(20.62, abs=0.005)


# --- linear curve -------------------------------------------------------------


def test_linear_curve_gbt50123():
    depth, force = linear_curve()
    r = compute_cbr(depth, force)
    assert r.standard == "GB/T 50123-2019"
    assert r.force_2_5_kN == pytest.approx(12.5)
    assert r.force_5_0_kN == pytest.approx(25.0)
    assert r.pressure_2_5_kPa == pytest.approx(6366.198, rel=1e-6)
    assert r.pressure_5_0_kPa == pytest.approx(12732.395, rel=1e-6)
    assert r.cbr_2_5_percent == pytest.approx(90.9457, rel=1e-5)
    assert r.cbr_5_0_percent == pytest.approx(121.2609, rel=1e-5)
    # the 5.0 mm value is larger, so it governs (and a retest note is given)
    assert r.cbr_percent == pytest.approx(121.2609, rel=1e-5)
    assert r.governing_depth_mm == 5.0
    assert any("repeated" in n for n in r.notes)
    assert r.seating_applied is False and r.seating_offset_mm == 0.0


def test_linear_curve_astm():
    depth, force = linear_curve(step_mm=0.01)
    r = compute_cbr(depth, force, standard="astm-d1883")
    assert r.standard == "ASTM D1883"
    assert r.depths_mm == (2.54, 5.08)
    assert r.force_2_5_kN == pytest.approx(12.7)
    assert r.force_5_0_kN == pytest.approx(25.4)
    assert r.cbr_2_5_percent == pytest.approx(12.7 / ASTM_AREA_M2 / 6900 * 100, rel=1e-9)
    assert r.cbr_2_5_percent == pytest.approx(95.0968, rel=1e-5)
    assert r.cbr_5_0_percent == pytest.approx(127.4113, rel=1e-5)
    assert r.cbr_percent == pytest.approx(127.4113, rel=1e-5)
    assert r.governing_depth_mm == 5.08
    assert r.piston_area_mm2 == pytest.approx(1935.48, rel=1e-9)
    assert r.piston_diameter_mm == pytest.approx(49.642, abs=1e-3)


def test_a_laboratory_piston_of_its_own():
    depth, force = linear_curve(step_mm=0.01)
    r = compute_cbr(depth, force, standard="astm-d1883", piston_diameter_mm=50.0)
    assert r.cbr_2_5_percent == pytest.approx(93.7400, rel=1e-5)  # the 50 mm piston
    assert r.piston_area_mm2 == pytest.approx(AREA_M2 * 1e6)
    r = compute_cbr(depth, force, piston_diameter_mm=100.0)
    assert r.pressure_2_5_kPa == pytest.approx(12.5 / (math.pi * 0.05**2))
    for bad in (0.0, -50.0, 5.0, 500.0, float("nan")):
        with pytest.raises(ValueError, match=r"piston diameter must be in \[10, 200\] mm"):
            compute_cbr(depth, force, piston_diameter_mm=bad)


def test_custom_standard_object():
    std = CBRStandard("test", depths_mm=(2.5, 5.0), standard_pressures_kPa=(1000.0, 2000.0))
    depth, force = linear_curve()
    r = compute_cbr(depth, force, standard=std)
    assert r.cbr_2_5_percent == pytest.approx(12.5 / AREA_M2 / 1000 * 100)
    assert r.cbr_5_0_percent == pytest.approx(25.0 / AREA_M2 / 2000 * 100)


def test_first_depth_governs_on_flattening_curve():
    # 4 kN/mm to 2.5 mm (10 kN), then 1.6 kN/mm (14 kN at 5.0 mm)
    depth = np.arange(0.0, 8.0 + 1e-9, 0.5)
    force = np.where(depth <= 2.5, 4.0 * depth, 10.0 + 1.6 * (depth - 2.5))
    r = compute_cbr(depth, force)
    assert r.seating_applied is False
    assert r.cbr_2_5_percent == pytest.approx(10.0 / AREA_M2 / 7000 * 100)  # 72.757 %
    assert r.cbr_2_5_percent == pytest.approx(72.757, rel=1e-4)
    assert r.cbr_5_0_percent == pytest.approx(67.906, rel=1e-4)
    assert r.cbr_percent == r.cbr_2_5_percent
    assert r.governing_depth_mm == 2.5
    assert not any("repeated" in n for n in r.notes)


def test_interpolation_between_readings():
    depth = np.array([0.0, 2.0, 3.0, 4.0, 6.0])
    force = np.array([0.0, 8.0, 12.0, 14.0, 18.0])
    r = compute_cbr(depth, force, seating="off")
    assert r.force_2_5_kN == pytest.approx(10.0)  # halfway between 8 and 12
    assert r.force_5_0_kN == pytest.approx(16.0)  # halfway between 14 and 18


# --- seating correction -------------------------------------------------------


@pytest.mark.parametrize("step_mm", [0.5, 0.25, 0.1, 0.01])
def test_seating_offset_of_quadratic_toe(step_mm):
    depth = np.arange(0.0, 8.0 + 1e-9, step_mm)
    force = toe_curve(depth)
    c_depth, c_force, offset, applied = seating_correction(depth, force)
    assert applied is True
    assert offset == pytest.approx(0.6, abs=0.05)
    assert c_depth[0] == 0.0 and c_force[0] == 0.0
    assert np.all(c_depth[1:] > 0) and np.all(np.diff(c_depth) > 0)
    # the points after the offset keep their forces, shifted by the offset
    keep = depth > offset
    np.testing.assert_allclose(c_depth[1:], depth[keep] - offset)
    np.testing.assert_allclose(c_force[1:], force[keep])


def test_seating_corrected_cbr_of_quadratic_toe():
    depth = np.arange(0.0, 8.0 + 1e-9, 0.5)
    force = toe_curve(depth)
    r = compute_cbr(depth, force)
    assert r.seating_applied is True
    assert r.seating_offset_mm == pytest.approx(0.6, abs=0.05)
    # after the shift the curve is F = 5 kN/mm * depth: same numbers as the linear curve
    assert r.force_2_5_kN == pytest.approx(12.5, abs=0.01)
    assert r.cbr_2_5_percent == pytest.approx(90.9457, rel=1e-3)
    assert r.cbr_5_0_percent == pytest.approx(121.2609, rel=1e-3)
    assert r.corrected_depth_mm[0] == 0.0
    assert any("seating correction" in n for n in r.notes)
    # without the correction: F(2.5) = 3 + 5 * 1.3 = 9.5 kN, F(5.0) = 22 kN
    off = compute_cbr(depth, force, seating="off")
    assert off.seating_applied is False and off.seating_offset_mm == 0.0
    assert off.force_2_5_kN == pytest.approx(9.5)
    assert off.cbr_2_5_percent == pytest.approx(9.5 / AREA_M2 / 7000 * 100)  # 69.12 %
    assert off.cbr_5_0_percent == pytest.approx(22.0 / AREA_M2 / 10500 * 100)  # 106.71 %


def test_seating_offset_robust_to_noise():
    rng = np.random.default_rng(12345)
    depth = np.arange(0.0, 8.0 + 1e-9, 0.01)
    offsets = []
    for _ in range(10):
        # noise 0.1 kN, 0.8 % of the force at 2.5 mm
        force = np.clip(toe_curve(depth) + rng.normal(0.0, 0.1, depth.size), 0.0, None)
        _, _, offset, applied = seating_correction(depth, force)
        assert applied is True
        offsets.append(offset)
    assert np.max(np.abs(np.array(offsets) - 0.6)) < 0.05


def test_straight_curve_gets_no_correction():
    depth, force = linear_curve(step_mm=0.1)
    c_depth, c_force, offset, applied = seating_correction(depth, force)
    assert applied is False and offset == 0.0
    np.testing.assert_array_equal(c_depth, depth)
    np.testing.assert_array_equal(c_force, force)
    r = compute_cbr(depth, force, seating="auto")
    assert r.seating_applied is False
    assert r.cbr_2_5_percent == pytest.approx(90.9457, rel=1e-5)


def test_noisy_straight_curve_gets_no_correction():
    rng = np.random.default_rng(7)
    depth = np.arange(0.0, 8.0 + 1e-9, 0.01)
    for _ in range(10):
        force = np.clip(5.0 * depth + rng.normal(0.0, 0.05, depth.size), 0.0, None)
        assert seating_correction(depth, force)[3] is False


def test_concave_down_curve_gets_no_correction():
    depth = np.arange(0.0, 8.0 + 1e-9, 0.5)
    force = 20.0 * (1.0 - np.exp(-depth / 3.0))
    _, _, offset, applied = seating_correction(depth, force)
    assert applied is False and offset == 0.0
    r = compute_cbr(depth, force, seating="on")  # the tangent at the start cuts at 0 mm
    assert r.seating_applied is False and r.seating_offset_mm == 0.0


def test_never_negative_offset():
    # a preloaded straight curve: its tangent cuts the depth axis at -0.2 mm
    depth, force = linear_curve()
    force = force + 1.0
    for mode in ("auto", "on"):
        r = compute_cbr(depth, force, seating=mode)
        assert r.seating_applied is False
        assert r.seating_offset_mm == 0.0
        assert r.force_2_5_kN == pytest.approx(13.5)


def test_seating_on_applies_small_offset_that_auto_skips():
    # toe of 0.06 mm: offset 0.03 mm, below the 0.05 mm tolerance of "auto"
    depth = np.arange(0.0, 8.0 + 1e-9, 0.01)
    force = toe_curve(depth, toe_mm=0.06)
    auto = compute_cbr(depth, force, seating="auto")
    on = compute_cbr(depth, force, seating="on")
    assert auto.seating_applied is False and auto.seating_offset_mm == 0.0
    assert on.seating_applied is True
    assert on.seating_offset_mm == pytest.approx(0.03, abs=0.01)
    assert on.force_2_5_kN == pytest.approx(12.5, abs=0.01)
    assert auto.force_2_5_kN == pytest.approx(5.0 * (2.5 - 0.03), abs=0.01)


# --- short curves and result dict ---------------------------------------------


def test_curve_reaching_first_depth_only():
    depth, force = linear_curve(end_mm=4.0)
    r = compute_cbr(depth, force)
    assert r.cbr_5_0_percent is None
    assert r.force_5_0_kN is None and r.pressure_5_0_kPa is None
    assert r.governing_depth_mm == 2.5
    assert r.cbr_percent == pytest.approx(90.9457, rel=1e-5)
    assert any("ends at 4.0 mm" in n for n in r.notes)
    d = r.to_dict()
    assert d["cbr_5_0_percent"] is None
    json.dumps(d)


def test_curve_too_short():
    depth = np.array([0.0, 0.6, 1.2, 1.8])
    with pytest.raises(ValueError, match=r"the curve ends at 1\.8 mm; CBR needs at least 2\.5 mm"):
        compute_cbr(depth, 5.0 * depth, seating="off")


def test_curve_starting_after_first_depth():
    with pytest.raises(ValueError, match="starts at 3.0 mm"):
        compute_cbr([3.0, 4.0, 5.0], [1.0, 2.0, 3.0])


def test_to_dict_is_json():
    depth, force = linear_curve()
    r = compute_cbr(depth, force)
    d = json.loads(json.dumps(r.to_dict()))
    assert d["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert d["governing_depth_mm"] == 5.0
    assert d["standard"] == "GB/T 50123-2019"
    assert d["corrected_depth_mm"] == pytest.approx(list(depth))
    assert d["corrected_force_kN"] == pytest.approx(list(force))
    assert isinstance(d["notes"], list)


def test_result_arrays_are_read_only():
    depth, force = linear_curve()
    r = compute_cbr(depth, force)
    with pytest.raises(ValueError):
        r.corrected_force_kN[0] = 1.0
    assert force[0] == 0.0  # the input is untouched


# --- validation ---------------------------------------------------------------


@pytest.mark.parametrize(
    "depth, force, message",
    [
        ([0.0, 1.0, 2.0], [0.0, 1.0], "same length; got 3 depths and 2 forces"),
        ([0.0], [0.0], "at least 2 points; got 1"),
        ([0.0, np.nan, 2.0], [0.0, 1.0, 2.0], "depth_mm must be finite; row 2 has nan"),
        ([0.0, 1.0, 2.0], [0.0, np.inf, 2.0], "force_kN must be finite; row 2 has inf"),
        (
            [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.5, 3.0],
            [0.0] * 8,
            "depth_mm must increase strictly; row 8 has 3.0 after 3.5",
        ),
        ([0.0, 1.0, 1.0], [0.0, 1.0, 2.0], "row 3 has 1.0 after 1.0"),
        ([0.0, 1.0, 2.0], [0.0, -0.5, 2.0], "force_kN must not be negative; row 2 has -0.5 kN"),
    ],
)
def test_validation_errors(depth, force, message):
    with pytest.raises(ValueError) as info:
        compute_cbr(depth, force)
    assert message in str(info.value)
    with pytest.raises(ValueError):
        validate_curve(depth, force)


def test_unknown_standard_and_mode():
    depth, force = linear_curve()
    with pytest.raises(ValueError, match="unknown CBR standard 'bs1377'"):
        compute_cbr(depth, force, standard="bs1377")
    with pytest.raises(ValueError, match="seating must be"):
        compute_cbr(depth, force, seating="yes")
