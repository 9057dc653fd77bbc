"""The virtual CBR test end to end on tiny specimens (CLI, outputs, speed check)."""

import json
import math

import imageio.v3 as iio
import numpy as np
import pytest

from taichi_cbr import __version__
from taichi_cbr.lab.cbr import compute_cbr
from taichi_cbr.cli import main
from taichi_cbr.engine.simulation import Simulation
from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.penetration import PenetrationConfig, force_at_depth, run_penetration
from taichi_cbr.lab.recording import read_recording
from taichi_cbr.lab.specimen import form_specimen


def test_cli_run_tiny_writes_every_output_with_sane_values(tmp_path, capsys):
    out = tmp_path / "run"
    # porosity 0.55 rather than the tiny default 0.61: at 0.61 (x100 masses) the loose top of some
    # seeds' specimens keeps settling and gives way under the indenter (force ~0 throughout)
    # 50 mm/s: this test checks the command and its files (the quasi-static default is tested below)
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--seed", "1", "--porosity", "0.55",
                 "--speed", "50", "--out", str(out), "--quiet", "--snapshot-interval", "0.05"]) == 0
    printed = capsys.readouterr().out
    assert "CBR" in printed and "not a prediction" in printed
    for name in ("curve.csv", "result.json", "curve.png", "specimen.npz", "forming_layer3.npz"):
        assert (out / name).stat().st_size > 0
    rec = read_recording(out / "curve.csv")
    assert rec.depth_mm[-1] == pytest.approx(8.0, abs=0.05)
    assert np.all(rec.force_kN >= 0)
    # the force grows with depth: the last millimetre carries more than the first
    assert rec.force_kN[rec.depth_mm > 7].mean() > rec.force_kN[(rec.depth_mm > 0.5) & (rec.depth_mm < 1.5)].mean()
    result = json.loads((out / "result.json").read_text())
    assert result["package_version"] == __version__ and result["seed"] == 1
    assert result["parameters"]["micro"]["ball_friction"] == 0.5
    assert result["forming"]["n_balls"] > 100
    # the CBR in result.json is the CBR of the written curve
    again = compute_cbr(rec.depth_mm, rec.force_kN)
    assert result["cbr"]["cbr_percent"] == pytest.approx(again.cbr_percent, rel=1e-9)
    assert result["cbr"]["cbr_percent"] > 0
    assert "# package: taichi_cbr" in (out / "curve.csv").read_text()
    # snapshots: stills and movies with distinct frames
    assert (out / "specimen.png").exists() and (out / "section_8mm.png").exists()
    frames = iio.imread(out / "penetration.gif", index=None)
    assert len(frames) >= 2
    assert len({f.tobytes() for f in frames}) == len(frames)
    # the formed specimen is reusable: penetration only
    out2 = tmp_path / "again"
    assert main(["run", "--specimen-file", str(out / "specimen.npz"), "--out", str(out2), "--quiet",
                 "--speed", "50", "--no-snapshots"]) == 0
    result2 = json.loads((out2 / "result.json").read_text())
    assert result2["times"]["forming_wall_s"] == 0.0
    assert result2["cbr"]["cbr_percent"] == pytest.approx(result["cbr"]["cbr_percent"], rel=1e-9)


def test_cli_run_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--porosity", "1.2",
                 "--out", str(tmp_path)]) == 2
    assert "porosity must be in (0, 1)" in capsys.readouterr().err
    assert main(["run", "--stiffness", "0", "--out", str(tmp_path)]) == 2
    assert "ball_stiffness_N_per_m must be a number in (0, inf) N/m or None" in capsys.readouterr().err


def penetrate(snap, speed, mould_radius, with_sim=False):
    sim = Simulation.from_snapshot(snap)
    pen = run_penetration(sim, PenetrationConfig(speed_m_s=speed, scale=0.5), mould_radius_m=mould_radius,
                          wall_params=dict(kn=1e10, ks=1e10, friction=0.7), progress=False)
    return (pen, sim) if with_sim else pen


def force_at_5_mm(pen):
    return force_at_depth(pen.depth_mm, pen.force_kN, 5.0, window_mm=1.0)


def test_default_speed_keeps_the_inertial_scale_of_every_preset():
    """speed x sqrt(particle density) is what the dynamic part of the force depends on."""
    default = PenetrationConfig()
    assert default.speed_m_s is None
    assert default.speed_for_density(2700.0) == pytest.approx(0.06)  # paper preset: unscaled masses
    assert default.speed_for_density(27000.0) == pytest.approx(0.06 / 10**0.5)  # fast: masses x10
    assert default.speed_for_density(270000.0) == pytest.approx(0.006)  # tiny: masses x100
    assert PenetrationConfig(speed_m_s=0.05).speed_for_density(27000.0) == 0.05
    with pytest.raises(ValueError, match="hold_time_s must be >= 0 s"):
        PenetrationConfig(hold_time_s=-1.0)


def test_halving_the_penetration_speed_changes_force_less_than_seed_scatter():
    """The check on the default speed (6 mm/s on the tiny preset): half the speed changes the
    force at 5 mm by less than the seed-to-seed scatter. Measured (single-9.5, porosity 0.55,
    seeds 1-3, penetrated with the engine's default linear model): at 50 mm/s half the speed gives
    35-65 % less force on every seed; at 6 mm/s the forces at 5 mm are 0.107 / 0.757 / 0.925 kN
    (inertial number 9.5e-3 / 2.1e-3 / 2.0e-3: loose tiny specimens are above the quasi-static
    bound) and 3 mm/s gives 0.013 kN for seed 1. The tiny preset's seed scatter is large (a few
    balls under the indenter), so this check is weak; the fast-preset figures are in
    docs/validation.md."""
    spec = named_specimen("single-9.5", porosity=0.55)
    forces, snaps = [], []
    for seed in (1, 2, 3):
        sim, res = form_specimen(spec, "tiny", seed=seed, progress=False)
        snaps.append(sim.snapshot())
        pen, done = penetrate(snaps[-1], None, res.mould_radius_m, with_sim=True)
        assert pen.speed_m_s == pytest.approx(0.006)  # the quasi-static default for x100 masses
        # the inertial number is defined by the pressure at 5 mm, undefined (NaN) without one (seed 1)
        if force_at_depth(pen.depth_mm, pen.force_kN, 5.0) > 0:
            assert pen.inertial_number > 0
        else:
            assert math.isnan(pen.inertial_number) and pen.summary()["inertial_number"] is None
        # the indenter stands where the record says, after the hold too: it stopped at 8 mm
        bottom_m = done.body_facets("indenter")[:, :, 2].min()
        assert pen.contact_height_m - bottom_m == pytest.approx(pen.depth_mm[-1] * 1e-3, abs=1e-9)
        assert pen.table["depth_mm"][-1] == pen.depth_mm[-1] and pen.stages[-1]["stage"] == "hold"
        forces.append(force_at_5_mm(pen))
    half = force_at_5_mm(penetrate(snaps[0], 0.003, res.mould_radius_m))
    scatter = max(forces) - min(forces)
    assert min(forces) > 0
    assert abs(half - forces[0]) < scatter
