"""The virtual CBR test end to end on tiny specimens (CLI, outputs, speed check)."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from taichi_cbr import __version__
from taichi_cbr.cbr import compute_cbr
from taichi_cbr.cli import main
from taichi_cbr.engine import Simulation
from taichi_cbr.gradation import named_specimen
from taichi_cbr.penetration import PenetrationConfig, force_at_depth, run_penetration
from taichi_cbr.recording import read_recording
from taichi_cbr.specimen import form_specimen


def test_cli_run_tiny_writes_every_output_with_sane_values(tmp_path, capsys):
    out = tmp_path / "run"
    # porosity 0.55 rather than the tiny default 0.61: at 0.61 (x100 masses) the loose top of some
    # seeds' specimens keeps settling and gives way under the indenter (force ~0 throughout)
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--seed", "1", "--porosity", "0.55",
                 "--out", str(out), "--quiet", "--snapshot-interval", "0.05"]) == 0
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
                 "--no-snapshots"]) == 0
    result2 = json.loads((out2 / "result.json").read_text())
    assert result2["times"]["forming_wall_s"] == 0.0
    assert result2["cbr"]["cbr_percent"] == pytest.approx(result["cbr"]["cbr_percent"], rel=1e-9)


def test_cli_run_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--porosity", "1.2",
                 "--out", str(tmp_path)]) == 2
    assert "porosity must be in (0, 1)" in capsys.readouterr().err
    assert main(["run", "--stiffness", "0", "--out", str(tmp_path)]) == 2
    assert "ball_stiffness_N_per_m must be a positive number" in capsys.readouterr().err


def penetrate(snap, speed, mould_radius):
    sim = Simulation.from_snapshot(snap)
    pen = run_penetration(sim, PenetrationConfig(speed_m_s=speed, scale=0.5), mould_radius_m=mould_radius,
                          wall_params=dict(kn=1e10, ks=1e10, friction=0.7), progress=False)
    return force_at_depth(pen.depth_mm, pen.force_kN, 5.0, window_mm=1.0)


def test_halving_the_penetration_speed_changes_force_less_than_seed_scatter():
    """The issue's check: half the default speed changes the force at 5 mm by less than the
    seed-to-seed scatter. It holds here only because the tiny preset's scatter is large: the
    default 50 mm/s is not quasi-static. Measured (single-9.5, porosity 0.55, seeds 1-3): half the
    speed gave 35-65 % less force at 5 mm on every seed (0.68 -> 0.24, 2.36 -> 1.49, 2.04 -> 1.25
    kN); fast preset gradation one: 0.229, 0.122, 0.069, 0.054 kN at 50, 25, 12.5, 6.25 mm/s. The
    second assertion keeps that limitation visible until a quasi-static default is found."""
    spec = named_specimen("single-9.5", porosity=0.55)
    default = PenetrationConfig().speed_m_s
    forces, snaps = [], []
    for seed in (1, 2, 3):
        sim, res = form_specimen(spec, "tiny", seed=seed, progress=False)
        snaps.append(sim.snapshot())
        forces.append(penetrate(snaps[-1], default, res.mould_radius_m))
    half = penetrate(snaps[0], default / 2, res.mould_radius_m)
    scatter = max(forces) - min(forces)
    assert min(forces) > 0
    assert abs(half - forces[0]) < scatter
    assert half < forces[0]  # rate-dependent: the default speed adds inertial force
