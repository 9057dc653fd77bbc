"""The surcharge ring is a dead weight: its stress, averaged over every millimetre of penetration
and over the hold, stays within the stated tolerance (5 %) of the load blocks' 3.15 kPa."""

import numpy as np
import pytest

from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.penetration import SURCHARGE_TOLERANCE, PenetrationConfig, check_surcharge, run_penetration
from taichi_cbr.lab.specimen import form_specimen
from taichi_cbr.lab.virtual_test import surcharge_notes


def test_surcharge_held_on_tiny_at_the_default_speed():
    """Measured (single-9.5, porosity 0.55, seed 1): a stress servo on the ring gave 5.71 kPa on
    average at this speed, one millimetre 419 % off; the dead weight holds its stress in every
    millimetre and the hold (worst 0.75 % with the blocks' inertia)."""
    spec = named_specimen("single-9.5", porosity=0.55)
    sim, res = form_specimen(spec, "tiny", seed=1, progress=False)
    cfg = PenetrationConfig(scale=0.5)
    pen = run_penetration(sim, cfg, mould_radius_m=res.mould_radius_m,
                          wall_params=dict(kn=1e10, ks=1e10, friction=0.7), progress=False)
    assert pen.speed_m_s == pytest.approx(0.006)  # the quasi-static default of tiny
    surcharge = pen.stages[0]
    assert surcharge["stage"] == "surcharge" and surcharge["held"] is True
    check = pen.surcharge_check
    target = cfg.surcharge_stress_Pa
    assert check["target_Pa"] == pytest.approx(target) and target == pytest.approx(3154.8, abs=0.1)
    # it settled with the load blocks' mass and pressed with a light one (surcharge_inertia)
    blocks_kg = target * cfg.surcharge_area_m2 / 9.81
    assert surcharge["ring_mass_settling_kg"] == pytest.approx(blocks_kg)
    assert surcharge["ring_mass_kg"] <= blocks_kg
    assert check["held"] is True and check["worst_error"] <= SURCHARGE_TOLERANCE
    assert len(check["windows"]) == 9 and check["windows"][-1]["hold"] is True  # 8 mm and the hold
    for w in check["windows"]:
        assert abs(w["mean_Pa"] - target) <= SURCHARGE_TOLERANCE * target, w
    # the record holds the per-step stress: its mean is the check's, and the flags say held
    stress = pen.table["surcharge_stress_kPa"] * 1e3
    assert np.mean(stress) == pytest.approx(check["mean_Pa"]) and abs(np.mean(stress) - target) < 0.01 * target
    assert np.all(pen.table["servo_held"] == 1)
    assert np.isfinite(pen.table["servo_velocity_mm_s"]).all()
    assert surcharge_notes(check) == []


def test_check_surcharge_finds_a_window_that_was_not_held_and_the_run_says_so():
    depth = np.linspace(0.0, 8.0, 801)
    stress = np.full(801, 3000.0)
    stress[(depth >= 4.0) & (depth < 5.0)] = 2000.0  # one millimetre at two thirds of the load
    stress = np.concatenate([stress, np.full(50, 3000.0)])  # the hold
    depth = np.concatenate([depth, np.full(50, 8.0)])
    check = check_surcharge(depth, stress, 3000.0, n_curve=801)
    assert not check["held"] and check["worst_error"] == pytest.approx(1 / 3, rel=0.05)
    assert check["worst_window"]["from_mm"] == pytest.approx(4.0)
    assert len(check["windows"]) == 9
    (note,) = surcharge_notes(check)
    assert "the surcharge was not held" in note and "over 4.0-5.0 mm" in note and "tolerance 5%" in note
    assert check_surcharge(depth, np.full(len(depth), 3100.0), 3000.0, n_curve=801)["held"]  # 3.3 % off


def test_a_surcharge_stage_that_did_not_settle_gets_a_note():
    from taichi_cbr.lab.virtual_test import surcharge_stage_notes

    settled = [{"stage": "surcharge", "sim_time_s": 0.036, "stress_Pa": 3059.0, "stress_averaged_over_s": 0.01,
                "held": True}, {"stage": "approach", "sim_time_s": 0.01}]
    assert surcharge_stage_notes(settled) == []
    unsettled = [{"stage": "surcharge", "sim_time_s": 0.05, "stress_Pa": 0.0, "stress_averaged_over_s": 0.01,
                  "held": False}]
    (note,) = surcharge_stage_notes(unsettled)
    assert "had not settled" in note and "0.000 kPa after 50 ms" in note


def test_the_ring_inertia_is_a_fraction_of_the_blocks_mass():
    assert PenetrationConfig().surcharge_inertia == pytest.approx(0.01)
    assert PenetrationConfig(surcharge_inertia=1.0).surcharge_inertia == 1.0
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"surcharge_inertia must be in \(0, 1\]"):
            PenetrationConfig(surcharge_inertia=bad)


def test_the_lightest_stable_ring_counts_its_contacts():
    from taichi_cbr.lab.penetration import _stable_ring_mass

    kn, dt = 1e8, 3e-6
    assert _stable_ring_mass(kn, dt, 0) == pytest.approx(10 * kn * (2 * dt) ** 2)  # at least ten contacts
    heavy = _stable_ring_mass(kn, dt, 40)
    assert heavy == pytest.approx(80 * kn * (2 * dt) ** 2)
    # omega dt on those contacts at that mass: 0.35, inside the 2 of the explicit scheme's stability
    assert (40 * kn / heavy) ** 0.5 * dt == pytest.approx(0.5 ** 1.5, rel=1e-9)


def test_the_light_ring_is_heavier_than_the_balls_under_it_lighter_than_the_blocks_and_stable():
    from taichi_cbr.lab.penetration import light_ring_mass

    # gradation one fast (measured): 5 kg blocks, stable floor 0.075 kg, balls of 6.6 g under it
    assert light_ring_mass(0.01, 5.0, 0.075, 0.0066) == pytest.approx(0.075)
    assert light_ring_mass(0.01, 5.0, 0.01, 0.0066) == pytest.approx(0.05)  # the inertia fraction
    # tiny single-9.5: balls of 0.23 kg under a 0.74 kg ring: 3 x 0.23 = 0.69 kg, not the 0.088 kg floor
    assert light_ring_mass(0.01, 0.74, 0.088, 0.23) == pytest.approx(0.69)
    assert light_ring_mass(0.01, 0.74, 0.088, 0.30) == pytest.approx(0.74)  # capped at the blocks' mass
    assert light_ring_mass(1.0, 5.0, 0.075, 0.0066) == pytest.approx(5.0)
    assert light_ring_mass(0.01, 0.5, 0.8, 0.3) == pytest.approx(0.8)  # stiff contacts: the stable floor wins


def test_the_surcharge_mode_is_one_of_the_known():
    from taichi_cbr.lab.penetration import PenetrationConfig

    assert PenetrationConfig().surcharge_mode == "weight"
    assert PenetrationConfig(surcharge_mode="servo").surcharge_mode == "servo"
    with pytest.raises(ValueError, match="surcharge_mode must be one of weight, servo"):
        PenetrationConfig(surcharge_mode="spring")
