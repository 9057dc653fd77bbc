"""Diagnosis of a mismatch (taichi_cbr/studies/diagnosis.py): pure features and statistics on synthetic
curves; then planted effects on tiny specimens (rolling resistance, seating, none)."""

import json
import math

import numpy as np
import pytest

from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.lab.recording import RecordingError, write_curve_csv
from taichi_cbr.lab.transforms import Seating
from taichi_cbr.studies import explanations as expl
from taichi_cbr.studies import signatures as sig
from taichi_cbr.studies.lab_curve import LabCurveError, lab_like_recording
from taichi_cbr.studies.candidates import CANDIDATES, BaseSetup, get_candidates
from taichi_cbr.studies.diagnosis import (
    DiagnosisConfig,
    DiagnosisError,
    diagnose,
    rmse_percent,
    simulated_curves,
)
from taichi_cbr.studies.executor import SerialExecutor

DEPTHS = np.arange(0.0, 8.001, 0.5)


def write(path, depth, force):
    write_curve_csv(path, np.asarray(depth, float), np.asarray(force, float))
    return str(path)


# --------------------------------------------------------------------------- pure functions
def test_seed_envelope_separates_a_common_level_from_per_depth_jitter():
    rng = np.random.default_rng(0)
    d = np.arange(1.0, 8.01, 0.5)
    m = 0.1 * d
    levels = np.array([-0.3, 0.0, 0.3])
    seeds = np.array([(1 + o) * m + rng.normal(0, 0.002, d.size) for o in levels])
    env = sig.seed_envelope(d, seeds)
    assert env.level_sd == pytest.approx(0.3 * 1.0, rel=0.15)  # sd of -0.3, 0, 0.3 is 0.3
    assert np.all(env.jitter_sd_kN < 0.01)
    with pytest.raises(ValueError, match="at least 2 seeds"):
        sig.seed_envelope(d, seeds[:1])
    # three seeds that happen to agree, and null seeds that do not: the scatter is all six's
    agree = np.array([(1 + o) * m for o in (-0.01, 0.0, 0.01)])
    nulls = np.array([(1 + o) * m for o in (-0.3, 0.25, 0.05)])
    narrow, wide = sig.seed_envelope(d, agree), sig.seed_envelope(d, agree, null_kN=nulls)
    assert narrow.level_sd < 0.02 and wide.level_sd > 0.15
    np.testing.assert_array_equal(wide.mean_kN, narrow.mean_kN)  # the model is still the seeds' mean
    assert wide.n_seeds == 3 and wide.n_specimens == 6


def test_recording_noise_from_the_high_frequency_residual_or_the_default():
    rng = np.random.default_rng(1)
    d = np.arange(0.5, 8.01, 0.5)
    smooth = 2.0 * d ** 0.8
    noisy = smooth * (1 + rng.normal(0, 0.06, d.size))
    _, info = sig.recording_noise(d, noisy)
    assert 0.03 < info["fraction"] < 0.12 and "residual" in info["method"]
    _, info = sig.recording_noise(d, smooth)
    assert info["fraction"] == sig.DEFAULT_NOISE_FRACTION and "default" in info["method"]
    noise, info = sig.recording_noise(d, smooth, replicate_sd_kN=0.1 * smooth)
    assert info["method"] == "replicate recordings" and noise[-1] == pytest.approx(0.1 * smooth[-1])


def test_features_see_a_seating_shift_a_toe_softening_and_drops():
    d = np.linspace(0, 8, 801)
    straight = 0.5 * d
    f0 = sig.curve_features(DEPTHS, np.interp(DEPTHS, d, straight))
    assert f0["zero_offset_mm"] == pytest.approx(0.0, abs=1e-6) and abs(f0["initial_curvature"]) < 1e-6
    x, f = Seating(0.6, 0.4).apply(d, straight)
    seated = np.interp(DEPTHS, x, f, left=0.0)
    f1 = sig.curve_features(DEPTHS, seated)
    assert f1["zero_offset_mm"] == pytest.approx(0.6 + 0.2, abs=0.05)  # d0 + L/2
    assert f1["initial_curvature"] > 0.1
    soft = sig.curve_features(DEPTHS, 3.0 * (1 - np.exp(-DEPTHS / 2.0)))
    assert soft["late_curvature"] < -0.1 and soft["ratio_5_2.5"] < 2.0
    jag = np.interp(DEPTHS, d, straight)
    jag[[6, 10]] *= 0.7
    assert sig.curve_features(DEPTHS, jag)["load_drops"] == 2


def test_chi2_with_a_free_force_factor_and_the_located_range():
    d = np.arange(1.0, 8.01, 0.5)
    m = 0.1 * d
    env = sig.seed_envelope(d, np.array([0.9 * m, 1.1 * m]) + np.array([[0.001], [-0.001]]))
    noise = 0.02 * m
    chi, a = sig.chi2_with_scale(1.7 * m, m, sig.covariance(env, noise, level_ratio=1.7))
    assert a == pytest.approx(1.7, rel=1e-6) and chi == pytest.approx(0.0, abs=1e-9)
    lab = m.copy()
    lab[(d >= 4) & (d <= 6)] *= 2.0  # a bump far outside the 10 % level scatter
    ranges = sig.locate_ranges(d, lab, env, noise)
    assert len(ranges) == 1 and ranges[0]["from_mm"] == 4.0 and ranges[0]["to_mm"] == 6.0
    assert ranges[0]["side"] == "above"
    assert sig.chi2_tail(15.0, 15) == pytest.approx(0.45, abs=0.05) and sig.chi2_tail(60.0, 15) < 1e-5
    assert rmse_percent([1, 1], [1.1, 0.9]) == pytest.approx(10.0)


def test_signature_match_signs_and_two_sided_effects():
    bands = {"ratio_5_2.5": {"z": 3.0}, "late_curvature": {"z": 1.5}, "log_level": {"z": -3.0}}
    rolling = get_candidates(["rolling"])[0]
    crushing = get_candidates(["crushing"])[0]
    assert sig.signature_match(bands, rolling.signature) > sig.signature_match(bands, crushing.signature)
    assert sig.signature_match(bands, {"log_level": 1}, two_sided=True) == pytest.approx(1.0)


def test_held_out_seeds_measure_what_a_candidate_buys_without_an_effect():
    """Each seed in turn as an effect-free recording: a candidate whose curves only change the shape
    gains little there; the same candidate fitted to a recording with that shape gains a lot."""
    from taichi_cbr.studies.diagnosis import _fit_grid, _held_out_seeds, _Model, _Scorer

    rng = np.random.default_rng(3)
    d = np.arange(0.5, 8.01, 0.5)
    m = 0.2 * d
    base = np.array([(1 + o) * m * (1 + rng.normal(0, 0.03, d.size)) for o in (-0.2, 0.0, 0.25)])
    rolling = get_candidates(["rolling"])[0]

    def model(per_seed):
        return _Model(per_seed, [(d, f) for f in per_seed])

    nodes = [(v, model(base * (1 + 4 * v * d / 8))) for v in (0.03, 0.2, 0.5)]  # stiffening with depth
    held = _held_out_seeds({"rolling": (rolling, "simulated", nodes)}, model(base), d, 0.02)
    assert len(held["baseline_chi2"]) == 3 and len(held["delta_bic"]["rolling"]) == 3
    assert max(held["delta_bic"]["rolling"]) < 6.0
    lab = m * (1 + 4 * 0.2 * d / 8)
    env = sig.seed_envelope(d, base)
    scorer = _Scorer(lab, env, 0.02 * lab + 1e-3)
    fit = _fit_grid(rolling, nodes, scorer)
    gain = scorer.misfit(env.mean_kN, False)[0] - fit["chi2"] - rolling.k * np.log(d.size)
    assert gain > max(6.0, max(held["delta_bic"]["rolling"])) and 0.1 < fit["value"] < 0.4


def test_null_seeds_meet_the_recordings_envelope_where_one_held_out_seed_sets_the_threshold():
    """Null seeds are diagnosed against all S seeds, as the recording is: a diagnosis seed far from
    the other two, held out against their narrow band, lets a force factor buy far more than it
    buys on effect-free null seeds of the same population."""
    from taichi_cbr.studies.diagnosis import DiagnosisConfig, DiagnosisError, _held_out_seeds, _Model

    rng = np.random.default_rng(5)
    d = np.arange(0.5, 8.01, 0.5)
    m = 0.2 * d

    def curves(levels):
        return np.array([(1 + o) * m * (1 + rng.normal(0, 0.03, d.size)) for o in levels])

    def model(per_seed):
        return _Model(per_seed, [(d, f) for f in per_seed])

    base = curves((0.0, 0.05, 0.6))  # the third seed far from the other two
    null = curves((0.1, 0.2, 0.3))
    rolling = get_candidates(["rolling"])[0]
    nodes = [(v, model(base * (1 + 4 * v * d / 8))) for v in (0.03, 0.2, 0.5)]
    fits = {"rolling": (rolling, "simulated", nodes)}
    loo = _held_out_seeds(fits, model(base), d, 0.02)
    held = _held_out_seeds(fits, model(base), d, 0.02, null_model=model(null))
    assert loo["kind"] == "leave-one-seed-out" and held["kind"] == "null seeds"
    assert len(held["delta_bic"]["rolling"]) == 3 and len(held["baseline_rmse_percent"]) == 3
    assert max(held["delta_bic"]["rolling"]) < max(loo["delta_bic"]["rolling"]) / 3
    assert DiagnosisConfig(seeds=(1, 2, 3), null_seeds=[4, 5]).null_seeds == (4, 5)
    for bad in ((3, 4), (4, 4)):
        with pytest.raises(DiagnosisError, match="null seeds must be distinct and not among the seeds"):
            DiagnosisConfig(seeds=(1, 2, 3), null_seeds=bad)


def test_candidate_table_declares_parameter_range_stage_signature_and_fit():
    from taichi_cbr.lab import registry
    from taichi_cbr.lab.specimen import get_protocol

    fast = get_protocol("fast")
    base = BaseSetup(named_specimen("single-9.5", porosity=0.61), fast, MicroParameters(), PenetrationConfig())
    names = [c.name for c in CANDIDATES]
    assert {"ball_stiffness", "rolling", "hertz", "crushing", "wall_friction", "density", "speed", "seating",
            "frame_compliance"} <= set(names)
    for c in CANDIDATES:
        # a registry candidate may declare no signature where none is known (it ranks as matching 0)
        assert c.stage in ("penetration", "forming", "post-processing") and c.fitting
        assert c.signature or not c.default
        if c.simulated:
            vals = c.values(base)
            assert all(c.low <= v <= c.high for v in vals) and len(vals) >= 2
    for name in ("rolling_friction", "shear_modulus_Pa", "sigma0_Pa", "wall_friction"):
        assert name in registry.entries()
    rolling = get_candidates(["rolling"])[0]
    if MicroParameters().contact_model == "rolling":  # re-fit around the default's value
        mu = MicroParameters().contact["rolling_friction"]
        assert rolling.baseline_value(base) == mu
    else:
        setup = rolling.setup(0.1, base)
        assert setup.params.contact_model == "rolling" and setup.params.contact["rolling_friction"] == 0.1
        assert setup.reuse and rolling.baseline_value(base) is None
    rolled = BaseSetup(base.spec, None, MicroParameters(contact_model="rolling", contact={"rolling_friction": 0.1}), None)
    assert rolling.baseline_value(rolled) == 0.1 and 0.1 not in rolling.values(rolled)
    assert get_candidates(["density"])[0].setup(0.02, base).reuse is False
    # speed: a quasi-static baseline is the slow end (its own curves the node), the grid lies above it;
    # a set speed is re-fitted on both sides
    speed = get_candidates(["speed"])[0]
    v0 = PenetrationConfig().speed_for_density(MicroParameters().density_kg_m3 * fast.density_scaling)
    assert speed.baseline_value(base) == pytest.approx(v0)
    assert speed.values(base) == pytest.approx((3 * v0, 10 * v0))
    set_speed = BaseSetup(base.spec, fast, MicroParameters(), PenetrationConfig(speed_m_s=0.05))
    assert speed.baseline_value(set_speed) == 0.05 and speed.values(set_speed) == pytest.approx((0.0125, 0.2))
    with pytest.raises(ValueError, match="unknown candidate 'rolls'"):
        get_candidates(["rolls"])


def test_a_specimen_that_cannot_be_formed_is_recorded_and_not_formed_again(tmp_path, monkeypatch):
    """A forming that fails for its inputs and seed (FormingError) is a file in the cache: a rerun
    (every further recording of a suite) gets the failure at once instead of forming it again."""
    from taichi_cbr.lab.specimen import FormingError, get_protocol
    from taichi_cbr.studies import tasks
    from taichi_cbr.studies.candidates import RunSetup
    from taichi_cbr.studies.diagnosis_runs import Runs

    tried = []

    def cannot_form(spec, protocol, params, seed):
        tried.append(seed)
        raise FormingError(f"{spec.name}, layer 3: porosity out of reach")

    monkeypatch.setattr(tasks, "form_specimen_task", cannot_form)
    protocol = get_protocol("tiny")
    base = BaseSetup(SPEC, protocol, BASELINE, TEST_PENETRATION)
    denser = RunSetup(SPEC, protocol, BASELINE, TEST_PENETRATION, None, False)
    for attempt in range(2):
        runs = Runs(base, SerialExecutor(), tmp_path, lambda _m: None)
        res = runs.run([("denser", denser, 1), ("denser", denser, 2)])
        assert all(isinstance(res[("denser", s)], FormingError) for s in (1, 2))
        assert "layer 3" in str(res[("denser", 1)])
        assert runs.form("denser", denser, [1])[1].__class__ is FormingError
    assert tried == [1, 2]  # formed once per seed, on the first attempt only
    assert len(list((tmp_path / "specimens").glob("*.failed.json"))) == 2
    # another kind of failure (a worker that died) is not a property of the specimen: tried again
    monkeypatch.setattr(tasks, "form_specimen_task", lambda *a: (_ for _ in ()).throw(OSError("worker lost")))
    res = Runs(base, SerialExecutor(), tmp_path, lambda _m: None).run([("denser", denser, 3)])
    assert isinstance(res[("denser", 3)], OSError)
    assert len(list((tmp_path / "specimens").glob("*.failed.json"))) == 2


def test_bad_settings_and_recordings_give_clear_errors(tmp_path):
    spec = named_specimen("single-9.5", porosity=0.61)
    with pytest.raises(DiagnosisError, match="at least 2 distinct seeds"):
        DiagnosisConfig(seeds=(1,))
    with pytest.raises(DiagnosisError, match="unknown candidate"):
        DiagnosisConfig(candidates=("nothing",))
    with pytest.raises(DiagnosisError, match=r"recorded_porosity must be in \(0.2, 0.8\).*got 40"):
        DiagnosisConfig(recorded_porosity=40)
    run = dict(preset="tiny", executor=SerialExecutor(), progress=False, config=DiagnosisConfig(seeds=(1, 2)))
    with pytest.raises(RecordingError, match="missing.csv: file not found"):
        diagnose(str(tmp_path / "missing.csv"), spec, **run)
    short = write(tmp_path / "short.csv", [0, 0.1, 0.2, 0.3], [0, 0.1, 0.2, 0.3])
    with pytest.raises(LabCurveError, match=r"0 recorded depth\(s\) between 0.5 and 8 mm"):
        diagnose(short, spec, **run)
    zero = write(tmp_path / "zero.csv", DEPTHS, np.zeros(DEPTHS.size))
    with pytest.raises(LabCurveError, match="<= 0 kN at every counted depth"):
        diagnose(zero, spec, **run)


# --------------------------------------------------------------------------- planted effects (tiny preset)
# single-4.75 (the smallest balls: the smoothest tiny curves; single-9.5 on tiny often carries no force at all
# over 8 mm). The penetration runs at 50 mm/s (the quasi-static default is about 15 times the steps): these
# tests check the diagnosis, not quasi-static physics.
SPEC = named_specimen("single-4.75", porosity=0.56)
TEST_PENETRATION = PenetrationConfig(speed_m_s=0.05)
SEEDS = (1, 2)           # the diagnosis' seeds
RECORDING_SEED = 3       # the 'lab' specimen: a seed the diagnosis does not use
# the baseline is the paper's linear model (the loose tiny specimens barely tell mu_r 0.15 from 0.45, so a
# rolling baseline would leave a planted change of mu_r within the scatter); the planted effect is the
# rolling resistance it leaves out
BASELINE = MicroParameters(contact_model="linear")
PLANTED_MU_R = 0.15      # between the rolling grid's values 0.08 and 0.2
PLANTED_SEATING = (1.5, 1.0)  # shift d0, toe L (mm): the tangent meets zero at d0 + L/2 = 2.0 mm
# one simulated candidate (rolling's grid: 8 runs) and two post-processing ones (no run) against the
# baseline and the discrepancy; the other candidates' grids are the suites' (benchmarks/)
CANDIDATES_TESTED = ("rolling", "seating", "frame_compliance")


def _recording(path, curves, rng, transform=None):
    d = np.mean([np.interp(np.linspace(0, 8, 401), c[0], c[1]) for c in curves], axis=0)
    x = np.linspace(0, 8, 401)
    if transform is not None:
        x, d = transform.apply(x, d)
        x, d = np.concatenate([[0.0], x]), np.concatenate([[0.0], d])
    depth, force = lab_like_recording(x, d)
    force = np.maximum(force * (1 + rng.normal(0, 0.02, force.size)), 0.0)
    force[0] = 0.0
    return write(path, depth, force)


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """Three recordings sharing one cache of runs with the diagnoses.

    none: the baseline on a seed the diagnosis does not use (a specimen of the model's population).
    rolling, seating: the effect planted in the diagnosis' own specimens (the mean of their curves),
    as the calibration test plants a stiffness: with another seed the tiny preset's seed scatter
    (the force level differs by a factor of about 2 between seeds) decides how well an effect can
    be told from another specimen; benchmarks/diagnosis_suite.py measures that, out of sample.
    """
    from taichi_cbr.lab.specimen import get_protocol
    from taichi_cbr.studies.candidates import RunSetup

    root = tmp_path_factory.mktemp("diagnose")
    cache = root / "cache"
    rng = np.random.default_rng(7)
    ex = SerialExecutor()
    protocol, params, pen = get_protocol("tiny"), BASELINE, TEST_PENETRATION
    base = BaseSetup(SPEC, protocol, params, pen)
    baseline = RunSetup(SPEC, protocol, params, pen, None, True)
    other = simulated_curves(SPEC, baseline, [RECORDING_SEED], executor=ex, store_dir=cache)
    own = simulated_curves(SPEC, baseline, SEEDS, executor=ex, store_dir=cache)
    rolled = simulated_curves(SPEC, get_candidates(["rolling"])[0].setup(PLANTED_MU_R, base), SEEDS,
                              executor=ex, store_dir=cache)
    recs = {"none": _recording(root / "none.csv", other, rng),
            "rolling": _recording(root / "rolling.csv", rolled, rng),
            "seating": _recording(root / "seating.csv", own, rng, Seating(*PLANTED_SEATING))}
    return root, cache, recs, ex


def _diagnose(planted, what):
    root, cache, recs, ex = planted
    lines = []
    res = diagnose(recs[what], SPEC, preset="tiny", params=BASELINE,
                   config=DiagnosisConfig(seeds=SEEDS, candidates=CANDIDATES_TESTED),
                   penetration=TEST_PENETRATION, executor=ex, out_dir=root / what, store_dir=cache, progress=lines.append)
    return res, lines


def test_a_planted_rolling_resistance_is_diagnosed_as_rolling(planted):
    res, lines = _diagnose(planted, "rolling")
    assert res.verdict == "explained", res.message
    assert res.best["name"] == "rolling"
    mu = res.best["fitted"]["rolling_friction"]
    assert PLANTED_MU_R / 2 <= mu <= PLANTED_MU_R * 2
    assert res.data["rmse_after_percent"] < res.data["rmse_before_percent"]
    data = json.loads((planted[0] / "rolling" / "diagnosis.json").read_text())
    assert data["verdict"] == "explained" and data["seeds"] == list(SEEDS)
    # the verdict as a set: the fields an outside reader takes
    assert [h["name"] for h in data["explanations"]] == ["rolling"] and data["explanations"][0]["probability"] >= 0.9
    top = data["explanations"][0]
    assert top["fitted"]["rolling_friction"] == pytest.approx(mu)
    lo, hi = top["intervals"]["rolling_friction"]
    assert lo <= mu <= hi
    assert sum(h["probability"] for h in data["posterior"]) == pytest.approx(1.0)
    assert {h["name"] for h in data["posterior"]} == set(CANDIDATES_TESTED) | {"baseline", "discrepancy"}
    assert data["band_check"]["counted_depths"] == data["summary"]["counted_depths"]
    assert data["threshold_verdict"] in ("explained", "within_scatter", "unexplained")
    assert {c["name"] for c in data["candidates"]} == set(CANDIDATES_TESTED)
    # the seeds' formed specimens, for a recording of known density to be compared with
    assert len(data["baseline"]["porosity_per_seed"]) == len(SEEDS)
    assert all(0.3 < p < 0.7 for p in data["baseline"]["porosity_per_seed"])
    assert (planted[0] / "rolling" / "diagnosis.png").stat().st_size > 10_000
    # every simulation is charged to its candidate (the grids run as one batch) or to the baseline
    counts = data["counts"]
    charged = sum(c["cost"]["simulations_run"] + c["cost"]["simulations_from_disk"] for c in data["candidates"]
                  if c["status"] == "fitted")
    confirming = data["confirmation"]["cost"]
    assert charged + len(SEEDS) + confirming["simulations_run"] + confirming["simulations_from_disk"] == (
        counts["simulations_run"] + counts["simulations_from_disk"])
    # the explanation simulated at its fitted value on the same seeds: it fits as the interpolation said
    rolled = data["confirmation"]["members"]["rolling"]
    assert rolled["simulated"] and rolled["seeds"] == len(SEEDS) and rolled["value"] == pytest.approx(mu)
    assert rolled["improved"] and rolled["rmse_percent"] < data["rmse_before_percent"]
    assert confirming["simulations_run"] + confirming["simulations_from_disk"] == len(SEEDS)
    assert (planted[0] / "rolling" / "confirmation.png").stat().st_size > 10_000
    for c in data["candidates"]:
        if c["status"] == "fitted" and c["stage"] == "post-processing":
            assert c["cost"]["simulations_run"] + c["cost"]["simulations_from_disk"] == 0
    assert any("candidate rolling" in ln for ln in lines)


def test_an_effect_free_recording_is_within_the_scatter_and_reruns_from_disk(planted):
    res, _ = _diagnose(planted, "none")
    assert res.verdict == "within", res.message
    assert res.best is None and "within the simulation's scatter" in res.message
    assert "baseline" in [h["name"] for h in res.data["explanations"]]
    # every simulation of this diagnosis is on disk from the one before: a rerun runs none
    again, _ = _diagnose(planted, "none")
    assert again.data["counts"]["simulations_run"] == 0 and again.data["counts"]["specimens_formed"] == 0
    assert again.verdict == res.verdict


def assert_seating_is_found(data: dict) -> None:
    """The seating candidate recovers the planted offset and fits the recording several times better
    than the baseline and than any other candidate (RMSE); the verdict names no other effect.

    Whether the verdict also says "explained" depends on how the two tiny seeds' curves differ in
    shape (the paired per-seed test): measured on three trajectories of the same seeds (another CPU,
    another engine arithmetic), the same planted seating was "explained" on one and "within the
    scatter" on two, and planting more did not make it reliable (a 2 mm shift with a 1 mm toe:
    explained, a 2 mm shift alone: within or unexplained). The recording is the seating-transformed
    mean of the diagnosis' own seeds, so the fit and the ranking hold on any trajectory (measured on
    two: RMSE 2.8-2.9 % for seating, 22.7 % and 31.0 % for the next candidate; the BIC ranking, whose
    penalty weighs the seating's two extra parameters against chi2 values the two seeds' wide band
    keeps small, had seating first by 0.7 only)."""
    fitted = {c["name"]: c for c in data["candidates"] if c["status"] == "fitted"}
    seating = fitted["seating"]
    shift = seating["fitted"]["shift_mm"] + seating["fitted"]["toe_mm"] / 2
    assert shift == pytest.approx(PLANTED_SEATING[0] + PLANTED_SEATING[1] / 2, abs=0.3)
    assert seating["misfit_cut"] > 5.0 and seating["rmse_percent"] < 10.0
    others = [c["rmse_percent"] for name, c in fitted.items() if name != "seating"]
    assert 3.0 * seating["rmse_percent"] < min(others)
    assert data["verdict"] in ("explained", "within") and (
        data["verdict"] != "explained" or data["best"]["name"] == "seating"), data["message"]


def test_a_seating_offset_is_found_as_seating(planted):
    res, _ = _diagnose(planted, "seating")
    assert_seating_is_found(res.data)
    # post-processing: nothing new to simulate but the confirmation of a simulated member of the set
    assert res.data["counts"]["simulations_run"] == res.data["confirmation"]["cost"]["simulations_run"]
    if "seating" in res.data["confirmation"]["members"]:
        assert not res.data["confirmation"]["members"]["seating"]["simulated"]


def test_replicate_recordings_are_diagnosed_as_their_mean(planted, tmp_path):
    """Two replicate recordings (the seating recording read twice, another noise each): their mean is
    diagnosed, with their spread (at least 2 %) as its noise; still seating."""
    from taichi_cbr.lab.recording import read_recording

    root, cache, recs, ex = planted
    rec = read_recording(recs["seating"])
    rng = np.random.default_rng(11)
    second = write(tmp_path / "seating-2.csv", rec.depth_mm,
                   np.maximum(np.asarray(rec.force_kN) * (1 + rng.normal(0, 0.02, len(rec.force_kN))), 0.0))
    res = diagnose([recs["seating"], second], SPEC, preset="tiny", params=BASELINE,
                   config=DiagnosisConfig(seeds=SEEDS, candidates=CANDIDATES_TESTED), penetration=TEST_PENETRATION,
                   executor=ex, out_dir=tmp_path / "out", store_dir=cache, progress=False, plot=False)
    assert res.data["recording"]["noise"]["method"] == "replicate recordings"
    assert res.data["recording"]["paths"] == [recs["seating"], second]
    assert res.data["counts"]["simulations_run"] == res.data["confirmation"]["cost"]["simulations_run"]
    assert_seating_is_found(res.data)


def test_cli_diagnose_reads_the_cache_and_prints_the_verdict(planted, tmp_path, capsys):
    from taichi_cbr.cli import main

    _, cache, recs, _ = planted
    args = ["diagnose", "--recording", recs["seating"], "--specimen", "single-4.75", "--porosity", "0.56", "--preset",
            "tiny", "--contact-model", "linear", "--seeds", *map(str, SEEDS), "--speed", "50", "--workers", "0",
            "--null-seeds", "--cache", str(cache), "--out",
            str(tmp_path / "cli"), "--quiet"]
    for name in CANDIDATES_TESTED:
        args += ["--candidate", name]
    assert main(args) == 0
    out = capsys.readouterr().out
    data = json.loads((tmp_path / "cli" / "diagnosis.json").read_text())
    assert out.startswith(f"{data['verdict']}: ") and "0 simulations run" in out
    assert_seating_is_found(data)
    assert (tmp_path / "cli" / "report.html").exists()


def test_cli_diagnose_with_a_null_seed_and_the_median_cut_rule(planted, tmp_path, capsys):
    """--null-seeds: the effect-free specimen of another seed sets the thresholds (with two seeds,
    where no seed can be held out); --held-out-rule reaches the criterion; both are recorded."""
    from taichi_cbr.cli import main

    _, cache, recs, _ = planted
    args = ["diagnose", "--recording", recs["seating"], "--specimen", "single-4.75", "--porosity", "0.56", "--preset",
            "tiny", "--contact-model", "linear", "--seeds", *map(str, SEEDS), "--speed", "50", "--workers", "0",
            "--null-seeds", str(RECORDING_SEED), "--held-out-rule", "median_cut", "--cache", str(cache),
            "--out", str(tmp_path / "cli"), "--quiet"]
    for name in CANDIDATES_TESTED:
        args += ["--candidate", name]
    assert main(args) == 0
    out = capsys.readouterr().out
    data = json.loads((tmp_path / "cli" / "diagnosis.json").read_text())
    assert out.startswith(f"{data['verdict']}: ")
    assert_seating_is_found(data)
    held = data["held_out_seeds"]
    assert held["kind"] == "null seeds" and len(held["baseline_chi2"]) == 1
    assert data["parameters"]["config"]["held_out_rule"] == "median_cut"
    assert data["parameters"]["config"]["null_seeds"] == [RECORDING_SEED]


def test_cli_diagnose_forms_the_baseline_to_the_recorded_porosity(planted, tmp_path, capsys):
    """--recorded-porosity: the seeds formed at the specimen's target (the baseline of the tests
    above, from disk) show how far forming lands from it; the baseline is re-formed at the target
    that brings their mean to the lab's porosity, and density is no candidate."""
    from taichi_cbr.cli import main

    _, cache, recs, _ = planted
    recorded = 0.51  # the two seeds reach about 0.52 at the target 0.56
    args = ["diagnose", "--recording", recs["none"], "--specimen", "single-4.75", "--porosity", "0.56", "--preset",
            "tiny", "--contact-model", "linear", "--seeds", *map(str, SEEDS), "--speed", "50", "--workers", "0",
            "--recorded-porosity", str(recorded), "--candidate", "seating", "--candidate", "density",
            "--null-seeds", "--cache", str(cache), "--out", str(tmp_path / "cli"), "--quiet"]
    assert main(args) in (0, 1)
    assert f"for the recorded {recorded:.3f}" in capsys.readouterr().out
    data = json.loads((tmp_path / "cli" / "diagnosis.json").read_text())
    match = data["baseline"]["recorded_porosity"]
    assert match["recorded"] == recorded and match["probe_target"] == 0.56
    assert match["target"] == pytest.approx(0.56 + recorded - np.mean(match["probe_porosity_per_seed"]))
    assert data["parameters"]["specimen"]["porosity"] == pytest.approx(match["target"])
    assert match["formed_mean"] == pytest.approx(recorded, abs=0.008)
    assert data["baseline"]["porosity_per_seed"] != match["probe_porosity_per_seed"]
    assert [c["name"] for c in data["candidates"]] == ["seating"]
    # the probe forms (here: reads) the specimens and penetrates none: the only runs are the new baseline's
    counts, confirming = data["counts"], data["confirmation"]["cost"]
    assert counts["simulations_run"] + counts["simulations_from_disk"] == len(SEEDS) + (
        confirming["simulations_run"] + confirming["simulations_from_disk"])
    assert counts["specimens_formed"] == len(SEEDS) and counts["specimens_from_disk"] >= len(SEEDS)


def test_the_command_line_runs_six_null_seeds_unless_told_otherwise(tmp_path):
    from taichi_cbr.cli import _library_defaults, build_parser

    def parsed(*extra):
        args = build_parser().parse_args(["diagnose", "--recording", str(tmp_path / "lab.csv"), *extra])
        _library_defaults(args)
        return args

    assert parsed().seeds == [1, 2, 3] and parsed().null_seeds == [4, 5, 6, 7, 8, 9]
    assert parsed("--seeds", "3", "7").null_seeds == [8, 9, 10, 11, 12, 13]
    assert parsed("--null-seeds").null_seeds == [] and parsed("--null-seeds", "20").null_seeds == [20]


def test_cli_diagnose_bad_input_exits_2(tmp_path, capsys):
    from taichi_cbr.cli import main

    short = write(tmp_path / "short.csv", [0, 0.1, 0.2], [0, 0.1, 0.2])
    assert main(["diagnose", "--recording", short, "--specimen", "single-4.75", "--preset", "tiny", "--workers", "0",
                 "--out", str(tmp_path / "o")]) == 2
    assert "between 0.5 and 8 mm" in capsys.readouterr().err
    assert main(["diagnose", "--recording", short, "--preset", "tiny", "--out", str(tmp_path / "o")]) == 2
    assert "give --specimen or --gradation-file" in capsys.readouterr().err
    assert main(["diagnose", "--recording", short, "--specimen", "single-4.75", "--seeds", "1", "--out",
                 str(tmp_path / "o")]) == 2
    assert "at least 2 distinct seeds" in capsys.readouterr().err
    assert main(["diagnose", "--recording", short, "--specimen", "single-4.75", "--seeds", "1", "2", "3",
                 "--null-seeds", "3", "4", "--out", str(tmp_path / "o")]) == 2
    assert "null seeds must be distinct and not among the seeds [1, 2, 3]" in capsys.readouterr().err


# --------------------------------------------------------------------------- the verdict as a set (synthetic)
def _hyp(name, bic, **kw):
    return {"name": name, "label": name, "log_evidence": -bic / 2.0, "fitted": {}, "intervals": {}, **kw}


def test_posterior_probabilities_sum_to_one_and_the_set_is_the_smallest_holding_90_percent():
    from taichi_cbr.studies import explanations as expl

    ranked = expl.posterior([_hyp("baseline", 30.0), _hyp("rolling", 10.0), _hyp("speed", 11.0),
                             _hyp("hertz", 14.0), _hyp("discrepancy", 16.0)])
    p = [h["probability"] for h in ranked]
    assert sum(p) == pytest.approx(1.0, abs=1e-12) and p == sorted(p, reverse=True)
    assert [h["name"] for h in ranked[:2]] == ["rolling", "speed"]
    assert p[0] / p[1] == pytest.approx(np.exp(0.5))  # exp(-dBIC / 2)
    members = expl.explanation_set(ranked)
    held = sum(h["probability"] for h in members)
    assert held >= 0.9 and held - members[-1]["probability"] < 0.9  # the smallest such set
    assert [h["name"] for h in members] == ["rolling", "speed", "hertz"]
    assert expl.verdict_of(members) == "ambiguous"
    # one name only when it alone holds >= 0.9
    alone = expl.explanation_set(expl.posterior([_hyp("baseline", 30.0), _hyp("rolling", 10.0),
                                                 _hyp("discrepancy", 20.0)]))
    assert [h["name"] for h in alone] == ["rolling"] and alone[0]["probability"] >= 0.9
    assert expl.verdict_of(alone) == "explained"
    # an excluded hypothesis gets nothing, the others share all
    ex = expl.posterior([_hyp("baseline", 0.0, excluded=True), _hyp("rolling", 10.0), _hyp("speed", 10.0)])
    assert {h["name"]: h["probability"] for h in ex} == pytest.approx({"rolling": 0.5, "speed": 0.5, "baseline": 0.0})
    with pytest.raises(ValueError, match="every hypothesis is excluded"):
        expl.posterior([_hyp("baseline", 0.0, excluded=True)])


def test_the_baselines_prior_mass_weighs_its_evidence_and_the_others_share_the_rest():
    from taichi_cbr.studies import explanations as expl

    hyps = [_hyp("baseline", 10.0), _hyp("rolling", 10.0), _hyp("speed", 10.0), _hyp("discrepancy", 10.0)]
    equal = expl.posterior(expl.with_class_priors(hyps))
    assert {h["name"]: h["probability"] for h in equal} == pytest.approx(dict.fromkeys(
        ("baseline", "rolling", "speed", "discrepancy"), 0.25))
    half = {h["name"]: h for h in expl.posterior(expl.with_class_priors(hyps, 0.5))}
    assert half["baseline"]["probability"] == pytest.approx(0.5)  # equal evidence: the prior
    assert half["rolling"]["prior"] == pytest.approx(0.5 / 3) and half["speed"]["probability"] == pytest.approx(0.5 / 3)
    # the prior odds times the evidence ratio: the baseline 1/2 against rolling 1/6, rolling 4 BIC better
    ranked = {h["name"]: h["probability"] for h in expl.posterior(expl.with_class_priors(
        [_hyp("baseline", 14.0), _hyp("rolling", 10.0), _hyp("speed", 30.0)], 0.5))}
    assert ranked["baseline"] / ranked["rolling"] == pytest.approx(0.5 / 0.25 * np.exp(-2.0))
    # the baseline ruled out by the band: the others share all, whatever its prior
    out = expl.posterior(expl.with_class_priors([_hyp("baseline", 0.0, excluded=True), _hyp("rolling", 10.0),
                                                 _hyp("speed", 10.0)], 0.9))
    assert {h["name"]: h["probability"] for h in out} == pytest.approx({"rolling": 0.5, "speed": 0.5, "baseline": 0.0})
    with pytest.raises(ValueError, match=r"baseline_mass must be in \(0, 1\)"):
        expl.with_class_priors(hyps, 1.0)
    with pytest.raises(DiagnosisError, match=r"baseline_prior must be in \(0, 1\)"):
        DiagnosisConfig(baseline_prior=0.0)


def test_the_verdict_names_the_set():
    from taichi_cbr.studies import explanations as expl

    def members(*pairs):
        return [{"name": n, "label": n, "probability": p, "fitted": {}} for n, p in pairs]

    assert expl.verdict_of(members(("rolling", 0.95))) == "explained"
    assert expl.verdict_of(members(("baseline", 0.95))) == "within"
    assert expl.verdict_of(members(("rolling", 0.6), ("baseline", 0.35))) == "within"
    assert expl.verdict_of(members(("discrepancy", 0.95))) == "unexplained"
    assert expl.verdict_of(members(("discrepancy", 0.6), ("rolling", 0.35))) == "unexplained"
    assert expl.verdict_of(members(("rolling", 0.6), ("discrepancy", 0.35))) == "ambiguous"
    said = expl.describe_set([{"name": "rolling", "label": "rolling resistance", "probability": 0.64,
                               "fitted": {"rolling_friction": 0.24, "force_factor": 0.93},
                               "intervals": {"rolling_friction": [0.21, 0.27]}},
                              {"name": "speed", "label": "penetration rate", "probability": 0.29,
                               "fitted": {"speed_m_s": 0.06}, "intervals": {"speed_m_s": None}}])
    assert said == "rolling resistance (0.64, μr 0.21–0.27, force × 0.93) or penetration rate (0.29, v 0.06 m/s)"


def _synthetic_envelope(rng, d, m, levels=(-0.15, 0.0, 0.18)):
    return np.array([(1 + o) * m * (1 + rng.normal(0, 0.03, d.size)) for o in levels])


def _synthetic_verdict(lab, base, nodes_of, inflation=1.0, names=("rolling",), nulls=None):
    """The hypotheses of a diagnosis with synthetic seed curves (no simulation): the baseline, the
    candidates ``names`` fitted on the grid ``nodes_of(name)``, the discrepancy; ``nulls``: null
    seeds' curves (the band's and the t's degrees of freedom)."""
    from taichi_cbr.studies import evidence as ev
    from taichi_cbr.studies import explanations as expl
    from taichi_cbr.studies.diagnosis import _fit_grid, _hypotheses, _Model, _Scorer

    d = DEPTHS[1:]
    env = sig.seed_envelope(d, base, null_kN=nulls)
    scorer = _Scorer(lab, env, 0.02 * lab + 1e-3)
    rows, profiles = [], {}
    for name in names:
        c = get_candidates([name])[0]
        fit = _fit_grid(c, [(v, _Model(ps, [(d, f) for f in ps])) for v, ps in nodes_of(name)], scorer)
        fitted = {c.fitted_name: fit["value"], **({"force_factor": fit["scale"]} if c.free_scale else {})}
        rows.append({"name": name, "effect": c.effect, "status": "fitted", "k": c.k, "chi2": fit["chi2"],
                     "fitted": fitted, "accepted": False,
                     "model_kN": (fit["scale"] * fit["per_seed"].mean(axis=0)).tolist()})
        profiles[name] = (c, fit)
    band = expl.band_check(d, lab, env.mean_kN, env.band_half_kN)
    scatter = ev.Scatter(scorer.cov, inflation, ev.degrees_of_freedom(env.n_seeds, env.n_specimens - env.n_seeds),
                         ev.force_factor_prior_sd(env.level_sd))
    ranked = expl.posterior(_hypotheses(rows, profiles, env, scorer, d, scatter, band))
    members = expl.explanation_set(ranked)
    return expl.verdict_of(members), members, ranked, band


def test_the_band_is_the_prediction_interval_of_one_fresh_specimen():
    d = DEPTHS[1:]
    m = 4.0 * d ** 0.8
    rng = np.random.default_rng(5)
    three = m * (1 + rng.normal(0, 0.1, (3, 1)))
    sd = three.std(axis=0, ddof=1)
    # t_{2, 0.975} = 4.303, t_{5, 0.975} = 2.571 (tables); sqrt(1 + 1/3) for the mean of three seeds
    np.testing.assert_allclose(sig.prediction_half_width(three, 3, min_fraction=0.0), 4.3027 * math.sqrt(4 / 3) * sd, rtol=1e-4)
    six = np.vstack([three, m * (1 + rng.normal(0, 0.1, (3, 1)))])
    np.testing.assert_allclose(sig.prediction_half_width(six, 3, min_fraction=0.0), 2.5706 * math.sqrt(4 / 3) * six.std(axis=0, ddof=1),
                               rtol=1e-4)
    env = sig.seed_envelope(d, three, null_kN=six[3:])
    assert env.n_specimens == 6 and np.allclose(env.band_half_kN, sig.prediction_half_width(six, 3))
    with pytest.raises(ValueError, match="at least 2 effect-free"):
        sig.prediction_half_width(three[:1], 1)
    # its coverage: a fresh specimen drawn like the K effect-free ones lies inside at a depth 95 % of
    # the time (over many draws of the K specimens, level scatter 15 %)
    inside = []
    for k in (3, 6):
        hits = 0
        for _ in range(4000):
            levels = 1 + rng.normal(0, 0.15, k + 1)
            spec = m[None, :] * levels[:k, None]
            half = sig.prediction_half_width(spec, k, min_fraction=0.0)
            hits += abs(m[0] * levels[k] - spec[:, 0].mean()) <= half[0]
        inside.append(hits / 4000)
    assert inside == pytest.approx([0.95, 0.95], abs=0.015)


def test_a_curve_at_half_the_envelope_is_never_within_the_scatter():
    """The CBR 100 % standard curve against the default lies at about half the envelope's level: the
    baseline is ruled out by the band rule (three seeds and three null seeds: the band of one fresh
    specimen) whatever the null seeds scale the scatter by."""
    rng = np.random.default_rng(21)
    d = DEPTHS[1:]
    m = 4.0 * d ** 0.8
    base = _synthetic_envelope(rng, d, m)
    nulls = _synthetic_envelope(rng, d, m, levels=(0.1, -0.08, 0.02))
    lab = 0.5 * m * (1 + rng.normal(0, 0.02, d.size))

    def stiffening(name):  # a candidate that changes the shape only (its force factor sets the level)
        return [(v, base * (1 + 2 * v * d / 8)) for v in (0.02, 0.1, 0.5)]

    for inflation in (1.0, 3.16, 30.0):
        verdict, members, ranked, band = _synthetic_verdict(lab, base, stiffening, inflation, nulls=nulls)
        assert band["baseline_excluded"] and band["outside_fraction"] > 0.5
        assert band["outside_ranges"][0]["side"] == "below"
        assert verdict != "within" and "baseline" not in [h["name"] for h in members]
        assert next(h for h in ranked if h["name"] == "baseline")["probability"] == 0.0
        assert sum(h["probability"] for h in ranked) == pytest.approx(1.0)
        rolling = next(h for h in ranked if h["name"] == "rolling")
        lo, hi = rolling["intervals"]["force_factor"]
        assert sig.FORCE_FACTOR_RANGE[0] <= lo <= rolling["fitted"]["force_factor"] <= hi <= sig.FORCE_FACTOR_RANGE[1]
        assert rolling["fitted"]["force_factor"] < 1.0  # the recording lies at half the level
    from taichi_cbr.studies.explanations import describe_band

    assert "below from" in describe_band(band) and f"at {band['outside_depths']} of {d.size} counted" in describe_band(band)


def test_the_discrepancy_wins_for_a_shape_no_candidate_has_and_a_candidate_for_its_own():
    rng = np.random.default_rng(22)
    d = DEPTHS[1:]
    m = 4.0 * d ** 0.8
    base = _synthetic_envelope(rng, d, m)

    def stiffening(name):
        return [(v, base * (1 + 2 * v * d / 8)) for v in (0.02, 0.2, 0.5)]

    x = (d - d[0]) / (d[-1] - d[0])
    hump = m * (1 + 0.6 * np.sin(np.pi * x) ** 2)  # rises mid-test and falls back: no candidate's shape
    verdict, members, ranked, _ = _synthetic_verdict(hump, base, stiffening)
    assert verdict == "unexplained" and members[0]["name"] == "discrepancy"
    assert members[0]["fitted"]["terms"] >= 3 and len(members[0]["intervals"]["coefficients"]) == members[0]["k"]
    # the candidate's own shape: the candidate, one name, its value inside its interval
    own = m * (1 + 2 * 0.2 * d / 8) * 1.1
    verdict, members, _, _ = _synthetic_verdict(own, base, stiffening)
    assert verdict == "explained" and [h["name"] for h in members] == ["rolling"]
    lo, hi = members[0]["intervals"]["rolling_friction"]
    assert lo <= members[0]["fitted"]["rolling_friction"] <= hi and lo <= 0.2 <= hi
    ff = members[0]["intervals"]["force_factor"]
    assert ff[0] < members[0]["fitted"]["force_factor"] < ff[1]
    # the seeds' own mean: the baseline is in the set
    verdict, members, _, band = _synthetic_verdict(base.mean(axis=0), base, stiffening)
    assert not band["baseline_excluded"] and verdict == "within" and members[0]["name"] == "baseline"


def test_a_confirmation_that_does_not_improve_the_fit_moves_the_posterior_and_the_verdict():
    """Pure: the set's member whose simulation at its fitted value fits worse than its interpolation
    loses its probability to the others, and the verdict is read again."""
    from taichi_cbr.studies import confirmation as conf

    hyps = [{"name": "baseline", "log_evidence": -40.0, "chi2": 80.0, "bic": 80.0, "k": 0, "fitted": {},
             "model_kN": [1.0]},
            {"name": "rolling", "log_evidence": -10.0, "chi2": 14.0, "bic": 20.0, "k": 2,
             "fitted": {"rolling_friction": 0.2, "force_factor": 1.0}, "model_kN": [1.0]},
            {"name": "wall_friction", "log_evidence": -14.0, "chi2": 22.0, "bic": 28.0, "k": 2,
             "fitted": {"wall_friction": 0.7, "force_factor": 1.0}, "model_kN": [1.0]}]
    ranked = expl.posterior(hyps)
    members = expl.explanation_set(ranked)
    assert [h["name"] for h in members] == ["rolling"] and expl.verdict_of(members) == "explained"
    worse = {"name": "rolling", "simulated": True, "chi2_interpolated": 14.0, "chi2": 60.0, "bic": 66.0,
             "log_evidence": -33.0, "model_kN": [0.9], "force_factor": 1.1, "improved": False}
    revised = conf.revise(ranked, {"rolling": worse})
    assert sum(h["probability"] for h in revised) == pytest.approx(1.0)
    assert revised[0]["name"] == "wall_friction"
    rolled = next(h for h in revised if h["name"] == "rolling")
    assert rolled["confirmed"] and rolled["chi2"] == 60.0 and rolled["chi2_interpolated"] == 14.0
    assert rolled["fitted"]["force_factor"] == 1.1 and rolled["model_kN"] == [0.9]
    assert expl.verdict_of(expl.explanation_set(revised)) == "explained"
    assert expl.explanation_set(revised)[0]["name"] == "wall_friction"
    # a failed confirmation keeps the interpolated evidence and says so
    failed = conf.revise(ranked, {"rolling": conf.failed_confirmation(ranked[0], RuntimeError("boom"))})
    assert failed[0]["name"] == "rolling" and failed[0]["confirmed"] is False
    assert failed[0]["probability"] == pytest.approx(ranked[0]["probability"])


def test_a_confirmation_runs_each_simulated_member_at_its_fitted_value():
    from taichi_cbr.studies import confirmation as conf
    from taichi_cbr.lab.specimen import get_protocol

    base = BaseSetup(SPEC, get_protocol("tiny"), BASELINE, TEST_PENETRATION)
    cands = {c.name: c for c in get_candidates()}
    rolling = {"name": "rolling", "fitted": {"rolling_friction": 0.12, "force_factor": 0.9}}
    label, setup, free, values = conf.plan(rolling, cands, base)
    assert label == "confirm:rolling=0.12" and free and values == {"rolling_friction": 0.12}
    assert setup.reuse and setup.params.contact_model == "rolling"
    assert setup.params.contact["rolling_friction"] == pytest.approx(0.12)
    # nothing to simulate: a transform of the baseline's curves, the baseline, the discrepancy
    for member in ({"name": "seating", "fitted": {"shift_mm": 1.0, "toe_mm": 0.5}}, {"name": "baseline", "fitted": {}},
                   {"name": "discrepancy", "fitted": {"terms": 2}}):
        assert conf.plan(member, cands, base) is None


def test_two_effects_together_are_found_as_a_pair_where_no_single_one_fits():
    """Pure, synthetic grids: the recording carries a rolling resistance's and a wall friction's
    relative effects together; each alone cannot fit it, the pair class is asked for and its best
    pair is that one, near the planted values."""
    from types import SimpleNamespace

    from taichi_cbr.studies import pairs
    from taichi_cbr.studies.diagnosis import _Scorer

    at = np.arange(0.5, 8.001, 0.5)
    rng = np.random.default_rng(3)
    base = np.stack([(0.6 + 0.05 * s) * at ** 0.8 for s in range(3)]) * (1 + rng.normal(0, 0.01, (3, at.size)))
    x = (at - at[0]) / (at[-1] - at[0])
    cands = {c.name: c for c in get_candidates(["rolling", "wall_friction", "density", "seating"])}

    def rolling_effect(mu):  # grows with depth
        return 1 + 2.0 * mu * x

    def wall_effect(w):  # a bulge in the middle of the depths
        return 1 + 0.6 * (w - 0.5) * np.sin(np.pi * x)

    nodes = {"rolling": [(v, SimpleNamespace(per_seed=base * rolling_effect(v))) for v in (0.02, 0.08, 0.2, 0.5)],
             "wall_friction": [(v, SimpleNamespace(per_seed=base * wall_effect(v))) for v in (0.1, 0.5, 1.0)],
             "density": [(v, SimpleNamespace(per_seed=base * (1 - 5 * v))) for v in (-0.03, 0.0, 0.03)]}
    fits = {name: (cands[name], "simulated", ns) for name, ns in nodes.items()}
    fits["seating"] = (cands["seating"], "post-processing", [])
    y = base.mean(axis=0) * rolling_effect(0.3) * wall_effect(0.9)
    env = sig.seed_envelope(at, base)
    scorer = _Scorer(y, env, 0.01 * y)
    singles = [{"name": "baseline", "chi2": scorer.misfit(env.mean_kN, False)[0], "k": 0}]
    for name, (c, _kind, ns) in fits.items():
        if name in nodes:
            singles.append({"name": name, "k": c.k,
                            "chi2": min(scorer.misfit(m.per_seed.mean(axis=0), c.free_scale)[0] for _v, m in ns)})
    asked = pairs.data_ask_for_pairs(singles, at.size, 1.0)
    assert asked["asked"]
    from taichi_cbr.studies import evidence as ev

    scatter = ev.Scatter(scorer.cov, 1.0, ev.degrees_of_freedom(3), ev.force_factor_prior_sd(env.level_sd))
    pair = pairs.fit_pairs(fits, base, scorer, scatter)
    # density (forming) and seating (post-processing) do not pair; one pair is left
    assert [p["name"] for p in pair["pairs"]] == ["rolling+wall_friction"]
    assert pair["name"] == "rolling+wall_friction" and pair["members"] == ["rolling", "wall_friction"]
    assert pair["fitted"]["rolling_friction"] == pytest.approx(0.3, rel=0.2)
    assert pair["fitted"]["wall_friction"] == pytest.approx(0.9, abs=0.1)
    assert pair["chi2"] < 0.1 * min(h["chi2"] for h in singles)
    lo, hi = pair["intervals"]["wall_friction"]
    assert lo <= pair["fitted"]["wall_friction"] <= hi
    # a recording one effect explains alone does not ask for a pair
    y1 = base.mean(axis=0) * rolling_effect(0.2)
    scorer1 = _Scorer(y1, env, 0.02 * y1)
    singles1 = [{"name": "rolling", "k": 2, "chi2": scorer1.misfit(nodes["rolling"][2][1].per_seed.mean(axis=0), True)[0]}]
    assert not pairs.data_ask_for_pairs(singles1, at.size, 1.0)["asked"]
    assert pairs.chi2_quantile(0.5, 100) == pytest.approx(99.33, abs=0.1)


def test_a_pair_is_confirmed_with_both_changes_on_the_baselines_specimens():
    from taichi_cbr.lab.specimen import get_protocol
    from taichi_cbr.studies import confirmation as conf

    base = BaseSetup(SPEC, get_protocol("tiny"), BASELINE, TEST_PENETRATION)
    cands = {c.name: c for c in get_candidates()}
    member = {"name": "rolling+wall_friction", "class": "pair", "members": ["rolling", "wall_friction"],
              "free_scale": True, "fitted": {"rolling_friction": 0.1, "wall_friction": 0.8, "force_factor": 1.2}}
    label, setup, free, values = conf.plan(member, cands, base)
    assert label == "confirm:rolling=0.1+wall_friction=0.8" and free
    assert values == {"rolling_friction": 0.1, "wall_friction": 0.8}
    assert setup.reuse and setup.params.contact_model == "rolling"
    assert setup.params.contact["rolling_friction"] == pytest.approx(0.1)
    assert setup.params.wall_friction == pytest.approx(0.8)
    assert setup.penetration == base.penetration and setup.spec == base.spec
    # Hertz contacts and rolling resistance together: the composed contact model
    both = {"name": "hertz+rolling", "class": "pair", "members": ["hertz", "rolling"], "free_scale": True,
            "fitted": {"shear_modulus_Pa": 5e9, "rolling_friction": 0.1, "force_factor": 1.0}}
    setup = conf.plan(both, cands, base)[1]
    assert setup.params.contact_model == "hertz+rolling" and setup.reuse
    assert setup.params.contact["shear_modulus_Pa"] == 5e9 and setup.params.contact["rolling_friction"] == 0.1


def _seg_result(kept, rebound, stiffness, ratio):
    return {"penetration": {"segments": [
        {"segment": 1, "kind": "hold", "force_kept_percent": kept},
        {"segment": 2, "kind": "unload", "rebound_mm": rebound},
        {"segment": 3, "kind": "reload", "stiffness_kN_per_mm": stiffness, "force_ratio": ratio}]}}


def test_the_measurement_that_separates_two_explanations_is_proposed():
    """Pure: two explanations alike on the hold and the reload but apart on the unload's rebound."""
    from taichi_cbr.studies import deciding

    rolling = deciding.member_measures([_seg_result(97, 1.00, 5.0, 0.8), _seg_result(96, 1.05, 5.2, 0.82),
                                        _seg_result(98, 0.95, 4.9, 0.79)])
    wall = deciding.member_measures([_seg_result(97, 0.50, 5.1, 0.8), _seg_result(95, 0.55, 5.0, 0.81),
                                     _seg_result(98, 0.45, 5.2, 0.8)])
    assert set(rolling) == {"1:hold:force_kept_percent", "2:unload:rebound_mm", "3:reload:stiffness_kN_per_mm",
                            "3:reload:force_ratio"}
    seps = deciding.separations({"rolling": rolling, "wall_friction": wall})
    assert seps[0]["measure"] == "2:unload:rebound_mm" and seps[0]["min_z"] == pytest.approx(0.5 / math.sqrt(0.005))
    prop = deciding.proposal(seps, {"rolling": "rolling resistance", "wall_friction": "mould-wall friction"})
    assert prop["separates"] and "elastic rebound" in prop["text"] and "rolling resistance 1 ± 0.05 mm" in prop["text"]
    assert deciding.proposal([], {}) is None
    # a recorded rebound of 0.52 mm: wall friction's; the others keep their evidence relative to it
    lls = deciding.log_likelihoods({"2:unload:rebound_mm": 0.52}, {"rolling": rolling, "wall_friction": wall})
    # rolling 8 scales off: Student's t with 2 degrees of freedom, -1.5 ln(1 + z^2 / 2) = -5.3 against -0.1
    assert lls["wall_friction"]["log_likelihood"] > lls["rolling"]["log_likelihood"] + 5
    ranked = expl.posterior([{"name": "rolling", "log_evidence": -5.0}, {"name": "wall_friction", "log_evidence": -5.5},
                             {"name": "discrepancy", "log_evidence": -9.0}])
    assert expl.explanation_set(ranked)[0]["name"] == "rolling"
    after = deciding.update_posterior(ranked, lls)
    assert [h["name"] for h in expl.explanation_set(after)] == ["wall_friction"]
    assert next(h for h in after if h["name"] == "discrepancy")["segment_log_likelihood"] == 0.0


def test_the_segments_likelihood_is_the_t_of_one_more_specimen_and_kN_measures_follow_the_force_factor():
    """Pure: three seeds predict the recorded measure through Student's t with 2 degrees of freedom,
    scale sd sqrt(1 + 1/3) widened by the reading error; a reload stiffness (kN/mm) is predicted at
    the member's fitted force factor, a rebound (mm) as simulated."""
    from scipy import stats

    from taichi_cbr.studies import deciding

    key = "2:unload:rebound_mm"
    seeds = [1.00, 1.05, 0.95]
    got = deciding.log_likelihoods({key: 1.3}, {"a": {key: seeds}})["a"]
    scale = math.sqrt(0.05 ** 2 * (1 + 1 / 3) + (0.02 * 1.3) ** 2 + 0.01 ** 2)
    assert got["log_likelihood"] == pytest.approx(stats.t.logpdf(1.3, 2, 1.0, scale))
    assert got["measures"][key] == pytest.approx((1.3, 1.0, scale))
    # six sd off costs a few nats, not the normal's eighteen: three seeds' sd is itself uncertain
    assert -8.0 < got["log_likelihood"] - deciding.log_likelihoods({key: 1.0}, {"a": {key: seeds}})["a"]["log_likelihood"]
    one = deciding.log_likelihoods({key: 1.3}, {"a": {key: [1.0]}})["a"]["log_likelihood"]
    assert one == pytest.approx(stats.norm.logpdf(1.3, 1.0, math.sqrt((0.02 * 1.3) ** 2 + 0.01 ** 2)))
    measures = {"wall_friction": deciding.member_measures([_seg_result(97, 0.5, 5.0, 0.8), _seg_result(95, 0.6, 6.0, 0.8)]),
                "baseline": deciding.member_measures([_seg_result(97, 0.5, 5.0, 0.8), _seg_result(95, 0.6, 6.0, 0.8)])}
    hyps = [{"name": "wall_friction", "fitted": {"wall_friction": 0.3, "force_factor": 0.7}},
            {"name": "baseline", "fitted": {}}]
    predicted = deciding.predictions(measures, hyps)
    assert predicted["wall_friction"]["3:reload:stiffness_kN_per_mm"] == pytest.approx([3.5, 4.2])
    assert predicted["wall_friction"]["2:unload:rebound_mm"] == [0.5, 0.6]
    assert predicted["wall_friction"]["1:hold:force_kept_percent"] == [97.0, 95.0]
    assert predicted["baseline"] == measures["baseline"]


def test_a_members_segments_weigh_its_credible_interval_not_only_its_fitted_value():
    """Pure: the fitted value predicts a rebound of 0.30 mm, the recording has 0.50 mm, the high end of
    the member's interval predicts 0.50: the mixture (1/6, 2/3, 1/6) keeps the member far above its
    fitted value alone, and below a member that predicts it at its fitted value."""
    from scipy.special import logsumexp

    from taichi_cbr.studies import deciding

    key = "2:unload:rebound_mm"
    fitted = {"a": {key: [0.30, 0.31, 0.29]}, "b": {key: [0.50, 0.51, 0.49]}}
    confirmations = {"a": {"segments_at_interval_ends": [
        {"value": 0.1, "force_factor": 1.0, "measures": {key: [0.20, 0.21, 0.19]}},
        {"value": 0.4, "force_factor": 0.8, "measures": {key: [0.50, 0.51, 0.49]}}]}}
    ends = deciding.interval_end_predictions(confirmations)
    assert list(ends) == ["a"] and ends["a"][1][key] == [0.50, 0.51, 0.49]
    lls = deciding.log_likelihoods({key: 0.5}, fitted, ends)
    a, b = lls["a"], lls["b"]
    assert a["log_likelihood"] == pytest.approx(logsumexp([a["at_interval_ends"][0], a["at_fitted_value"],
                                                           a["at_interval_ends"][1]], b=deciding.INTERVAL_WEIGHTS))
    assert a["at_fitted_value"] + 3 < a["log_likelihood"] < b["log_likelihood"]
    assert b["log_likelihood"] == pytest.approx(a["at_interval_ends"][1]) and "at_fitted_value" not in b
    # a kN measure at each end's own force factor
    k = "3:reload:stiffness_kN_per_mm"
    scaled = deciding.interval_end_predictions({"a": {"segments_at_interval_ends": [
        {"value": 0.1, "force_factor": None, "measures": {k: [2.0]}},
        {"value": 0.4, "force_factor": 0.5, "measures": {k: [2.0]}}]}})
    assert scaled["a"][0][k] == [2.0] and scaled["a"][1][k] == [1.0]


def test_an_explanation_the_segments_bring_into_the_set_is_simulated_with_them():
    """Pure: the push leaves a and b in the set; the recording's hold fits neither, a much less
    than b, so c (just outside the push's set, no prediction of the hold) comes in with b; c is then
    simulated with the segments (a fake ``confirm``), predicts the hold, and holds the set alone."""
    from taichi_cbr.studies.diagnosis import _weigh_recorded_segments

    key = "1:hold:force_kept_percent"
    ranked = expl.posterior([_hyp("a", 0.0), _hyp("b", 0.35), _hyp("c", 3.6), _hyp("discrepancy", 20.0)])
    measures = {"a": {key: [90.0, 91.0, 89.0]}, "b": {key: [80.0, 81.0, 79.0]}}
    asked = []

    def confirm(push_ranked, members):
        asked.append([h["name"] for h in members])
        return push_ranked, members, {"c": {"simulated": True}}, {"c": {key: [70.0, 71.0, 69.5]}}

    confirmations = {}
    after, members, record = _weigh_recorded_segments(ranked, expl.explanation_set(ranked), {key: 70.2},
                                                      measures, confirmations, confirm, lambda m: None)
    assert asked and "c" in asked[0] and "c" in measures and "c" in confirmations
    assert [h["name"] for h in members] == ["c"] and record["set_before"] == ["a", "b"]
    assert record["log_likelihoods"]["c"]["log_likelihood"] > record["log_likelihoods"]["b"]["log_likelihood"]
    assert sum(h["probability"] for h in after) == pytest.approx(1.0)


def test_seating_and_frame_compliance_predict_the_segments_from_the_baselines_runs():
    from taichi_cbr.studies import deciding

    def run(force_kept, rebound, stiffness, f0):
        return {"penetration": {"segments": [
            {"segment": 1, "kind": "hold", "force_kept_percent": force_kept},
            {"segment": 2, "kind": "unload", "rebound_mm": rebound, "from_force_kN": f0, "to_force_kN": 0.0},
            {"segment": 3, "kind": "reload", "stiffness_kN_per_mm": stiffness, "force_ratio": 0.9}]}}

    runs = [run(95.0, 0.30, 20.0, 10.0), run(96.0, 0.32, 22.0, 12.0)]
    seated = deciding.post_processed_measures("seating", {"shift_mm": 1.0}, runs)
    assert seated == deciding.member_measures(runs)
    framed = deciding.post_processed_measures("frame_compliance", {"compliance_mm_per_kN": 0.05}, runs)
    # the frame's stretch C F comes back in the unload; the reload reads the specimen and frame in series
    assert framed["2:unload:rebound_mm"] == pytest.approx([0.30 + 0.5, 0.32 + 0.6])
    assert framed["3:reload:stiffness_kN_per_mm"] == pytest.approx([1 / (1 / 20.0 + 0.05), 1 / (1 / 22.0 + 0.05)])
    assert framed["1:hold:force_kept_percent"] == [95.0, 96.0] and framed["3:reload:force_ratio"] == [0.9, 0.9]
    assert deciding.post_processed_measures("rolling", {}, runs) is None


def test_a_recordings_hold_lasts_as_far_as_the_piston_would_travel_in_the_virtual_test():
    from taichi_cbr.lab.recording import RecordedSegment
    from taichi_cbr.studies import deciding

    hold = RecordedSegment("1", "hold", np.full(3, 8.0), np.array([10.0, 9.8, 9.7]), np.array([0.0, 2.5, 5.0]))
    unload = RecordedSegment("2", "unload", np.array([8.0, 7.5, 7.0]), np.array([9.0, 3.0, 0.0]))
    segs, notes = deciding.virtual_segments((hold, unload), 1.0, 0.019)
    # 5 s at 1 mm/min is 0.083 mm of travel: 4.4 ms at 19 mm/s
    assert segs[0].kind == "hold" and segs[0].time_s == pytest.approx(5.0 * (1.0 / 60.0) / 19.0, rel=1e-3)
    assert segs[1].kind == "unload" and "4.39 ms" in notes[0]
    # a recording of the probe's hold (0.02 s at 19 mm/s, read to the lab's clock) is the probe's hold to the bit
    probe = RecordedSegment("1", "hold", np.full(3, 8.0), np.array([10.0, 9.8, 9.7]),
                            np.array([0.0, 11.0, 0.02 * 19.0 * 60.0 - 1e-3]))
    assert deciding.virtual_segments((probe,), 1.0, 0.019)[0][0] == deciding.probe_segments()[0]


def test_confirmation_runs_carry_the_probe_segments_where_two_simulated_members_share_the_set():
    """The confirmation of a set of two simulated members with the baseline: every run (the
    baseline's too) goes on after the push with the probe's segments, and each member's measures
    are read per seed. A fake store answers the runs."""
    from taichi_cbr.lab.specimen import get_protocol
    from taichi_cbr.studies import deciding
    from taichi_cbr.studies.diagnosis import _confirm_members, _Scorer

    at = np.arange(0.5, 8.001, 0.5)
    base = BaseSetup(SPEC, get_protocol("tiny"), BASELINE, TEST_PENETRATION)
    env = sig.seed_envelope(at, np.stack([at, 1.1 * at]))
    y = 0.8 * at
    scorer = _Scorer(y, env, 0.02 * y)
    asked = []

    class FakeRuns:
        def run(self, jobs):
            asked.extend(jobs)
            out = {}
            for label, setup, seed in jobs:
                kept = 90.0 if "rolling" in label else 97.0
                out[(label, seed)] = {"depth_mm": np.linspace(0, 8, 81).tolist(),
                                      "force_kN": (0.8 * np.linspace(0, 8, 81)).tolist(),
                                      **_seg_result(kept + seed, 0.5, 5.0, 0.8)}
            return out

    hyps = [{"name": "rolling", "k": 2, "chi2": 5.0, "bic": 10.0, "log_evidence": -5.0, "model_kN": list(y),
             "fitted": {"rolling_friction": 0.1, "force_factor": 1.0}},
            {"name": "wall_friction", "k": 2, "chi2": 5.5, "bic": 10.5, "log_evidence": -5.25, "model_kN": list(y),
             "fitted": {"wall_friction": 0.6, "force_factor": 1.0}},
            {"name": "baseline", "k": 0, "chi2": 6.0, "bic": 6.0, "log_evidence": -5.5, "model_kN": list(y),
             "fitted": {}}]
    ranked = expl.posterior(hyps)
    members = expl.explanation_set(ranked)
    assert len(members) == 3
    cands = list(get_candidates(["rolling", "wall_friction"]))
    from taichi_cbr.studies import evidence as ev

    _r, _m, confirmations, measures = _confirm_members(
        ranked, members, cands, base, (1, 2), FakeRuns(), scorer, at, 0.5, 20.0, 30.0,
        ev.Scatter(scorer.cov, 1.0, ev.degrees_of_freedom(2), ev.force_factor_prior_sd(env.level_sd)), lambda _m: None,
        deciding.probe_segments())
    labels = {label for label, _s, _seed in asked}
    assert labels == {"confirm:baseline", "confirm:rolling=0.1", "confirm:wall_friction=0.6"}
    assert all([seg.kind for seg in setup.penetration.segments] == ["hold", "unload", "reload"]
               for _l, setup, _seed in asked)
    assert set(confirmations) == {"rolling", "wall_friction"}
    assert measures["rolling"]["1:hold:force_kept_percent"] == [91.0, 92.0]
    assert measures["baseline"]["1:hold:force_kept_percent"] == [98.0, 99.0]
    seps = deciding.separations({n: measures[n] for n in ("rolling", "wall_friction")})
    assert seps[0]["measure"] == "1:hold:force_kept_percent"
    # a recording's own segments: each simulated member also runs them at its credible interval's ends
    asked.clear()
    hyps[0]["intervals"] = {"rolling_friction": [0.05, 0.2], "force_factor": [0.9, 1.1]}
    hyps[1]["intervals"] = {"wall_friction": [0.3, 0.6]}  # fitted at its interval's high end
    ranked = expl.posterior(hyps)
    _r, _m, confirmations, _measures = _confirm_members(
        ranked, expl.explanation_set(ranked), cands, base, (1, 2), FakeRuns(), scorer, at, 0.5, 20.0, 30.0,
        ev.Scatter(scorer.cov, 1.0, ev.degrees_of_freedom(2), ev.force_factor_prior_sd(env.level_sd)), lambda _m: None,
        deciding.probe_segments(), True)
    assert {label for label, _s, _seed in asked} == labels | {"confirm:rolling=0.05", "confirm:rolling=0.2",
                                                              "confirm:wall_friction=0.3"}
    ends = confirmations["rolling"]["segments_at_interval_ends"]
    assert [e["value"] for e in ends] == [0.05, 0.2] and ends[0]["measures"]["1:hold:force_kept_percent"] == [91.0, 92.0]
    assert ends[0]["force_factor"] == pytest.approx(1.0)  # re-fitted on the end's own push (here the recording's)
    # an end at the fitted value is the fitted run itself; the other end is run
    walls = confirmations["wall_friction"]["segments_at_interval_ends"]
    assert [e["value"] for e in walls] == [0.3, 0.6] and walls[1]["is_fitted_value"]
    assert walls[1]["measures"] == _measures["wall_friction"]
