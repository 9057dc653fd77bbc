"""Calibration against recorded curves (paper 4.2): error measure, input checks, search, resume, CLI."""

import json

import numpy as np
import pytest

from taichi_cbr.studies.calibration import CalibrationError, NoFitInRange, calibrate, load_calibrated_params, validate
from taichi_cbr.studies.lab_curve import (LabCurveError, curve_error, lab_like_recording, load_lab_curve,
                                          sample_curve)
from taichi_cbr.cli import main
from taichi_cbr.studies.executor import SerialExecutor
from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.lab.recording import RecordingError, write_curve_csv
from taichi_cbr.studies.sweep import form_specimen_task, penetrate_task

SPEC = named_specimen("single-9.5", porosity=0.61)
PLANTED = 1e5  # N/m; the tiny preset's curve responds to the stiffness around here (see the planted test)
COARSE_VALUES = (1e4, 1e5, 1e6, 1e7)  # wide enough to bracket the planted value whatever the seed scatter
# These tests check the search, its files and its cache, not quasi-static physics: they penetrate at
# 50 mm/s (the quasi-static default is 2 mm/s on the tiny preset, ~25 times the steps).
TEST_PENETRATION = PenetrationConfig(speed_m_s=0.05)


def write(path, depth, force):
    write_curve_csv(path, np.asarray(depth, float), np.asarray(force, float))
    return str(path)


# --------------------------------------------------------------------------- the error measure
def test_error_counts_every_recorded_depth_from_1_to_8_mm(tmp_path):
    depth = np.arange(0, 8.01, 0.5)
    lab = load_lab_curve(write(tmp_path / "lab.csv", depth, 2.0 * depth))
    assert lab.counted_depths_mm.tolist() == list(np.arange(1.0, 8.01, 0.5))  # 15 depths: 0 and 0.5 mm left out
    d = np.linspace(0, 8, 401)
    err = curve_error(lab, d, 2.2 * d, window_mm=0.5)  # 10 % above everywhere
    assert err.max_percent == pytest.approx(10.0, abs=1e-6)
    assert err.mean_percent == pytest.approx(10.0, abs=1e-6)
    assert err.bias_percent == pytest.approx(10.0, abs=1e-6)
    f = 2.0 * d
    f[d > 6.9] *= 0.9  # 10 % low past 6.9 mm only: max 10 %, mean smaller, bias negative
    err = curve_error(lab, d, f, window_mm=0.0)
    assert err.max_percent == pytest.approx(10.0, abs=1e-6) and err.worst_depth_mm >= 7.0
    assert 0 < err.mean_percent < 5 and err.bias_percent < 0
    # the virtual force at a depth is smoothed over the window (a jagged record)
    jag = 2.0 * d + np.where(np.arange(d.size) % 2, 0.3, -0.3)
    assert sample_curve(d, jag, [4.0], 0.5)[0] == pytest.approx(8.0, abs=0.03)
    with pytest.raises(LabCurveError, match="ends at 5.00 mm"):
        curve_error(lab, d[d <= 5], 2 * d[d <= 5])


def test_lab_like_recording_reads_every_half_millimetre():
    d = np.linspace(0, 8, 801)
    depth, force = lab_like_recording(d, 3.0 * d)
    assert depth.tolist() == list(np.arange(0, 8.01, 0.5)) and force[0] == 0.0
    assert force[4] == pytest.approx(6.0, abs=1e-9)


def test_replicate_recordings_are_averaged_with_their_spread(tmp_path):
    depth = np.arange(0, 8.01, 0.5)
    a = write(tmp_path / "a.csv", depth, 1.0 * depth)
    b = write(tmp_path / "b.csv", depth, 1.2 * depth)
    lab = load_lab_curve([a, b])
    assert lab.force_kN[4] == pytest.approx(2.2) and lab.std_kN[4] > 0
    assert lab.spread_percent == pytest.approx(np.std([1.0, 1.2], ddof=1) / 1.1 * 100)


# --------------------------------------------------------------------------- bad input: clear errors
def test_bad_recordings_give_clear_errors(tmp_path):
    run = dict(preset="tiny", executor=SerialExecutor(), progress=False, penetration=TEST_PENETRATION)
    with pytest.raises(RecordingError, match="missing.csv: file not found"):
        calibrate(str(tmp_path / "missing.csv"), SPEC, **run)
    (tmp_path / "nohdr.csv").write_text("0,0\n1,2\n")
    with pytest.raises(RecordingError, match="no header row"):
        calibrate(str(tmp_path / "nohdr.csv"), SPEC, **run)
    short = write(tmp_path / "short.csv", [0, 0.25, 0.5, 0.75], [0, 0.1, 0.2, 0.3])
    with pytest.raises(LabCurveError, match=r"0 recorded depth\(s\) between 1 and 8 mm .*needs at least 3"):
        calibrate(short, SPEC, **run)
    zero = write(tmp_path / "zero.csv", np.arange(0, 8.01, 0.5), [0, 0, 0, 0.1] + [0.2] * 13)
    with pytest.raises(LabCurveError, match="force is 0 kN at 1 mm, so the relative error is undefined"):
        calibrate(zero, SPEC, **run)
    late = write(tmp_path / "late.csv", [9, 10, 11], [1, 2, 3])
    early = write(tmp_path / "early.csv", [0, 1, 2, 3, 4], [0, 1, 2, 3, 4])
    with pytest.raises(LabCurveError, match="replicate recordings .*no common depth range"):
        calibrate([early, late], SPEC, **run)


def test_bad_search_settings_give_clear_errors(tmp_path):
    rec = write(tmp_path / "lab.csv", np.arange(0, 8.01, 0.5), np.arange(0, 8.01, 0.5) + 0.1)
    run = dict(preset="tiny", executor=SerialExecutor(), progress=False, penetration=TEST_PENETRATION)
    with pytest.raises(CalibrationError, match="from a lower to a higher value"):
        calibrate(rec, SPEC, value_range=(2e7, 2e6), **run)
    with pytest.raises(CalibrationError, match=r"range end -1.0 is out of bounds \(must be > 0 N/m\)"):
        calibrate(rec, SPEC, value_range=(-1.0, 2e6), **run)
    with pytest.raises(CalibrationError, match="lie outside the range"):
        calibrate(rec, SPEC, values=(1e5, 1e9), value_range=(1e4, 1e8), **run)
    with pytest.raises(CalibrationError, match="at least two coarse values"):
        calibrate(rec, SPEC, values=(1e5,), **run)
    with pytest.raises(CalibrationError, match="unknown parameter 'stifness'"):
        calibrate(rec, SPEC, parameters=["stifness"], **run)  # ("stiffness" is ball_stiffness's alias)
    with pytest.raises(CalibrationError, match="distinct"):
        calibrate(rec, SPEC, seeds=(1, 1), **run)


def test_cli_bad_input_exits_2_with_the_message(tmp_path, capsys):
    rec = write(tmp_path / "lab.csv", [0, 0.5], [0, 1])
    assert main(["calibrate", "--recording", rec, "--preset", "tiny", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert "between 1 and 8 mm" in capsys.readouterr().err
    rec = write(tmp_path / "lab2.csv", np.arange(0, 8.01, 0.5), np.arange(0, 8.01, 0.5) + 0.1)
    assert main(["calibrate", "--recording", rec, "--range", "2e7", "2e6", "--workers", "0", "--out",
                 str(tmp_path)]) == 2
    assert "from a lower to a higher value" in capsys.readouterr().err


def test_calibrated_parameters_merge_per_size_class(tmp_path):
    def cal(name, size, k):
        p = tmp_path / name
        p.write_text(json.dumps({"format": "taichi_cbr.calibration/1", "calibrated": {"ball_stiffness_N_per_m": k},
                                 "per_class_ball_stiffness_N_per_m": {size: k}}))
        return p

    params = load_calibrated_params([cal("a.json", "4.75", 8.8e6), cal("b.json", "9.5", 9.8e6)])
    assert params.ball_stiffness_N_per_m == {4.75: 8.8e6, 9.5: 9.8e6}
    with pytest.raises(CalibrationError, match="9.5 mm class has two calibrated stiffnesses"):
        load_calibrated_params([cal("b.json", "9.5", 9.8e6), cal("c.json", "9.5", 1e7)])
    (tmp_path / "p.json").write_text(json.dumps({"ball_friction": 0.4, "wall_friction": 0.6}))
    assert load_calibrated_params(tmp_path / "p.json").ball_friction == 0.4
    (tmp_path / "bad.json").write_text(json.dumps({"ball_frction": 0.4}))
    with pytest.raises(CalibrationError, match="unknown parameter 'ball_frction'"):
        load_calibrated_params(tmp_path / "bad.json")


# --------------------------------------------------------------------------- simulations (tiny preset)
@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """Three replicate 'lab' recordings made by the simulator at PLANTED N/m with the calibration's
    seeds 1, 2 and 3, so that the model can reproduce them (the seed scatter of the tiny preset,
    +-50 % in force, would otherwise decide the answer; see the test below).

    Made the way the calibration simulates (specimen formed at the Table 3 stiffness, switched to
    the planted one before the surcharge), read every 0.5 mm like a lab.
    """
    root = tmp_path_factory.mktemp("planted")
    paths = []
    for seed in (1, 2, 3):
        formed = form_specimen_task(SPEC, "tiny", MicroParameters(), seed)
        run = penetrate_task(formed["checkpoint"], SPEC, "tiny", MicroParameters(ball_stiffness_N_per_m=PLANTED),
                             TEST_PENETRATION)
        depth, force = lab_like_recording(run["depth_mm"], run["force_kN"])
        paths.append(write(root / f"lab-seed{seed}.csv", depth, force))
    return root, paths


@pytest.fixture(scope="module")
def planted_calibration(planted):
    root, paths = planted
    lines = []
    result = calibrate(paths, SPEC, preset="tiny", seeds=(1, 2, 3), values=COARSE_VALUES, max_trials=8,
                       penetration=TEST_PENETRATION, executor=SerialExecutor(), out_dir=root / "cal", store_dir=root / "cache", progress=lines.append)
    return result, lines


def test_calibration_recovers_a_planted_stiffness(planted_calibration, planted):
    """The recordings are the simulator's own curves at the planted stiffness for the calibration's
    seeds, so the search must come back to the planted value. With recordings from other seeds
    (11, 12) the best of a 1e4..2e6 N/m grid for a planted 1e5 N/m ranged from 1e4 to 2e6 N/m
    over 12 seed choices (the tiny preset's force level differs by about +-50 % between seeds):
    the outcome would be a matter of the seeds and would change with any change to forming;
    that scatter is what band_percent reports.
    The coarse grid (1e4 ... 1e7) holds the planted value; bracketing, bisection and steps are
    also tested on a synthetic curve below."""
    result, lines = planted_calibration
    assert PLANTED / 1.5 <= result.value <= PLANTED * 1.5
    lo, hi = result.indistinguishable_range["ball_stiffness"]
    assert lo <= PLANTED <= hi
    assert result.band_percent is not None and result.band_percent > 5.0
    phases = [t.phase for t in result.trials]
    assert phases[:4] == ["coarse"] * 4 and len([p for p in phases if p != "confirmation"]) <= 8
    assert result.status in ("fit", "no_fit") and result.stopping_reason
    assert result.counts["specimens_formed"] == 3  # one formed specimen per seed, reused by every trial
    # three simulations per trial; a confirmation that failed (soft balls at this porosity may not
    # reach the target height for every seed) leaves up to two finished runs without a trial
    confirmation_failed = any("confirmation failed" in ln for ln in lines)
    assert 3 * len(phases) <= result.counts["simulations_run"] < 3 * len(phases) + (3 if confirmation_failed else 1)
    # progress: every trial with its error and the best so far
    assert any("trial 2 (coarse)" in ln and "best so far" in ln and "max error" in ln for ln in lines)
    data = json.loads((planted[0] / "cal" / "calibration.json").read_text())
    assert data["status"] == result.status and data["stopping_reason"] == result.stopping_reason
    assert data["error_measure"]["counted_depths_mm"] == list(np.arange(1.0, 8.01, 0.5))
    assert data["calibrated"]["ball_stiffness_N_per_m"] == result.value
    assert data["per_class_ball_stiffness_N_per_m"] == {"9.5": result.value}
    assert len(data["trials"]) == len(result.trials) and all(len(t["per_seed"]) == 3 for t in data["trials"])
    assert len(data["final_error"]["relative_error_percent"]) == 15
    assert data["lab_spread_percent"] > 0  # two replicate recordings
    assert (planted[0] / "cal" / "calibration.png").stat().st_size > 10_000


def test_out_of_range_search_says_so_with_the_best_and_resumes_from_disk(planted, planted_calibration, tmp_path):
    root, paths = planted
    lab = load_lab_curve(paths)
    # a 'lab' curve twenty times stronger than anything the tiny specimen gives in this range
    strong = write(tmp_path / "strong.csv", lab.depth_mm, lab.force_kN * 20)
    args = dict(preset="tiny", seeds=(1, 2, 3), values=(1e4, 1e5), penetration=TEST_PENETRATION,
                executor=SerialExecutor(), out_dir=tmp_path / "cal",
                store_dir=root / "cache", progress=False)
    with pytest.raises(NoFitInRange, match=r"no value of ball_stiffness in 1e\+04 N/m - 1e\+05 N/m fits: every value "
                                           r"gives less force than the recording .* the best found is 1e\+05 N/m") as exc:
        calibrate(strong, SPEC, **args)
    res = exc.value.result
    assert res.status == "out_of_range" and res.best.value == 1e5
    # the simulations at 1e4 and 1e5 N/m were already on disk from the planted calibration: nothing reran
    assert res.counts["simulations_run"] == 0 and res.counts["simulations_from_disk"] == 6
    assert res.counts["specimens_formed"] == 0
    data = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    assert data["status"] == "out_of_range" and "search above this range" in data["message"]


def test_cli_calibrate_resumes_from_the_cache(planted, planted_calibration, tmp_path, capsys):
    root, paths = planted
    argv = ["calibrate", "--recording", paths[0], "--recording", paths[1], "--recording", paths[2], "--specimen",
            "single-9.5", "--preset",
            "tiny", "--porosity", "0.61", "--seeds", "1", "2", "3", "--values", "1e4", "1e5", "1e6", "1e7", "--max-trials",
            "8", "--speed", "50", "--workers", "0", "--cache", str(root / "cache"), "--out", str(tmp_path / "cli"), "--quiet"]
    code = main(argv)
    out = capsys.readouterr().out
    result, _ = planted_calibration
    assert code == (0 if result.status == "fit" else 1)
    assert "0 simulations run" in out and "outputs in" in out
    data = json.loads((tmp_path / "cli" / "calibration.json").read_text())
    assert data["calibrated"] == {"ball_stiffness_N_per_m": result.value}


def test_validate_reports_the_error_against_its_tolerance(planted, tmp_path):
    root, paths = planted
    params_file = tmp_path / "params.json"
    params_file.write_text(json.dumps({"ball_stiffness_N_per_m": {"9.5": 9.8e6}}))
    data = validate(paths, SPEC, load_calibrated_params(params_file), preset="tiny", seeds=(1,),
                    penetration=TEST_PENETRATION, executor=SerialExecutor(), out_dir=tmp_path / "val", store_dir=root / "cache", progress=False)
    assert data["tolerance_percent"] == 5.0
    assert data["within_tolerance"] == (data["curve_error"]["max_error_percent"] <= 5.0)
    assert "single-9.5: max error" in data["message"] and "the tolerance 5 %" in data["message"]
    assert (tmp_path / "val" / "validation.json").exists() and (tmp_path / "val" / "validation.png").exists()


# --------------------------------------------------------------------------- the search, on a synthetic curve
from taichi_cbr.studies.calibration import PARAMETERS, _Runner, _search, refinement_method  # noqa: E402
from taichi_cbr.lab.specimen import get_protocol  # noqa: E402


class SyntheticRunner(_Runner):
    """Stands in for the simulations: F(d) = a_seed (k / 1e7)^0.3 d^1.2 kN, a_seed = 1 + scatter (seed - 2);
    ``scatter`` a number or a function of the stiffness k."""

    def __init__(self, lab, seeds=(1, 2, 3), scatter=0.0):
        super().__init__(lab, SPEC, get_protocol("tiny"), MicroParameters(), seeds, SerialExecutor(), None, None,
                         0.5, "max", None, lambda _m: None)
        self.scatter = scatter

    def evaluate(self, values_list, phase, parameter, reuse):
        d = np.linspace(0, 8, 401)
        out = []
        for values in values_list:
            k = values[parameter]
            scatter = self.scatter(k) if callable(self.scatter) else self.scatter
            jobs = [{"seed": s, "from_disk": False,
                     "result": {"depth_mm": d, "force_kN": (1 + scatter * (s - 2)) * curve(k, d),
                                "penetration": {"wall_time_s": 0.0},
                                "forming": {"wall_time_s": 0.0, "n_balls": 1, "porosity": 0.4}}} for s in self.seeds]
            self.counts["simulations_run"] += len(jobs)
            out.append(self._trial(values, jobs, phase, parameter, reuse))
        return out


def curve(k, d):
    return (k / 1e7) ** 0.3 * d ** 1.2


def synthetic_lab(k, tmp_path):
    depth = np.arange(0, 8.01, 0.5)
    return load_lab_curve(write(tmp_path / "lab.csv", depth, curve(k, depth)))


def search(runner, method="bisection", max_trials=12, coarse=(2e5, 2e6, 2e7, 2e8)):
    return _search(runner, PARAMETERS["ball_stiffness"], {}, list(coarse), coarse[0], coarse[-1], method, None, 5.0,
                   0.01, max_trials, 1, True)


def test_bisection_brackets_then_halves_until_within_tolerance(tmp_path):
    s = search(SyntheticRunner(synthetic_lab(0.88e7, tmp_path)))
    values = [t.value for t in s.trials]
    assert [t.phase for t in s.trials[:4]] == ["coarse"] * 4 and values[:4] == [2e5, 2e6, 2e7, 2e8]
    assert values[4] == pytest.approx(np.sqrt(2e6 * 2e7))  # the first bisection point of the bracket [2e6, 2e7]
    assert s.stopping_reason.startswith("within tolerance") and s.best.error.max_percent <= 5.0
    assert 0.88e7 / 1.18 < s.best.value < 0.88e7 * 1.18  # 5 % in force = 18 % in stiffness for F ~ k^0.3
    assert len(s.trials) <= 8


def test_steps_of_0_05e7_walk_from_the_better_end_as_the_paper_did_for_16_and_19_mm(tmp_path):
    s = search(SyntheticRunner(synthetic_lab(1.25e7, tmp_path)), method="steps", max_trials=44)
    steps = [t.value for t in s.trials if t.phase == "steps"]
    assert steps[0] == pytest.approx(1.95e7) and np.allclose(np.diff(steps), -0.05e7)
    assert s.best.value == pytest.approx(1.45e7) and s.stopping_reason.startswith("within tolerance")
    assert refinement_method(named_specimen("single-16"), "ball_stiffness") == "steps"
    assert refinement_method(named_specimen("single-19"), "ball_stiffness") == "steps"
    assert refinement_method(named_specimen("single-13.2"), "ball_stiffness") == "bisection"
    assert refinement_method(named_specimen("gradation-one"), "ball_stiffness") == "bisection"


def test_refinement_stops_at_the_scatter_of_the_seeds(tmp_path):
    s = search(SyntheticRunner(synthetic_lab(1.25e7, tmp_path), scatter=0.3))
    assert s.stopping_reason.startswith("within the scatter: both bracket ends")
    assert s.best.error.max_percent > 5.0  # not declared a fit: the seeds cannot tell the bracket ends apart


def test_the_scatter_far_from_the_bracket_does_not_stop_the_refinement(tmp_path):
    """Seeds that agree within 2 % near the answer and scatter by 100 % at 2e8 N/m (where a dense
    specimen may give way): the refinement goes on to a fit, judged by the spread at the bracket ends."""
    s = search(SyntheticRunner(synthetic_lab(1.25e7, tmp_path), scatter=lambda k: 1.0 if k > 1e8 else 0.02))
    assert s.stopping_reason.startswith("within tolerance") and s.best.error.max_percent <= 5.0
    assert 1.25e7 / 1.18 < s.best.value < 1.25e7 * 1.18


def test_a_value_outside_the_range_is_reported_with_the_side_to_search(tmp_path):
    s = search(SyntheticRunner(synthetic_lab(5e8, tmp_path)))
    assert s.out_of_range == "above" and s.best.value == 2e8 and s.bracket is None
    s = search(SyntheticRunner(synthetic_lab(0.88e7, tmp_path)), max_trials=5)
    assert s.stopping_reason == "trial budget spent (5 trials)" and len(s.trials) == 5
