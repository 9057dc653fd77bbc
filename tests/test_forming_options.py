"""Dense forming options on tiny specimens: FormingProtocol.forming_friction (lubricated
forming, the run's friction restored before the surcharge) and FormingProtocol.compaction
("stress": servo capped at 0.85 MPa; "height": plate driven to the height, no cap)."""

import json

import numpy as np
import pytest

from taichi_cbr.cli import main
from taichi_cbr.io.checkpoint import load_checkpoint
from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.specimen import COMPACTION_MODES, FormingProtocol, form_specimen, get_protocol

SPECIMEN, SEED = "single-9.5", 1
CAP = get_protocol("tiny").compaction_stress_cap_Pa
RUN = ["run", "--specimen", SPECIMEN, "--preset", "tiny", "--seed", str(SEED), "--threads", "1", "--quiet",
       "--no-snapshots", "--speed", "50"]  # 50 mm/s: these runs check forming, not the quasi-static curve


@pytest.fixture(scope="module")
def at_the_cap(tmp_path_factory):
    """Frictional and lubricated (0.05) forming of the same specimen and seed with more balls
    (target porosity 0.42) than either packing takes at the 0.85 MPa cap, and a height tolerance
    of 50 mm: each layer is accepted where the plate jams at the cap, so each specimen's porosity
    is the one the cap reaches."""
    spec = named_specimen(SPECIMEN, porosity=0.42)
    formed = {}
    for label, mu in (("frictional", None), ("lubricated", 0.05)):
        checkpoints = tmp_path_factory.mktemp(label)
        sim, result = form_specimen(spec, get_protocol("tiny", height_tolerance_m=0.05, forming_friction=mu),
                                    seed=SEED, progress=False, threads=1, checkpoint_dir=checkpoints)
        formed[label] = (sim, result, checkpoints)
    return formed


def test_lubricated_forming_reaches_a_lower_porosity_at_the_stress_cap(at_the_cap):
    _, frictional, _ = at_the_cap["frictional"]
    _, lubricated, _ = at_the_cap["lubricated"]
    for result in (frictional, lubricated):
        assert result.n_balls == lubricated.n_balls
        for layer in result.layers:  # pressed to the cap and jammed above the target height
            assert layer.peak_plate_stress_Pa > 0.95 * CAP
            assert layer.compacted_height_m > layer.target_height_m
    # porosity of the whole specimen up to its own height (where the last plate came off)
    n_fr, n_lub = frictional.layers[-1].porosity, lubricated.layers[-1].porosity
    print(f"porosity at the cap, {SPECIMEN} tiny seed {SEED}: frictional {n_fr:.4f} "
          f"({frictional.layers[-1].rebound_height_m * 1e3:.1f} mm), lubricated 0.05 {n_lub:.4f} "
          f"({lubricated.layers[-1].rebound_height_m * 1e3:.1f} mm)")
    assert n_lub < n_fr - 0.02
    assert lubricated.layers[-1].rebound_height_m < frictional.layers[-1].rebound_height_m


def test_forming_friction_acts_while_forming_and_the_run_friction_is_back_at_the_end(at_the_cap):
    sim, result, checkpoints = at_the_cap["lubricated"]
    snap, meta = load_checkpoint(checkpoints / "forming_layer2.npz")  # saved while forming
    assert np.all(snap["ball_friction"] == 0.05)
    assert meta["key"]["protocol"]["forming_friction"] == 0.05
    assert np.all(sim.snapshot()["ball_friction"] == 0.5)  # the formed specimen
    assert result.ball_friction_after_forming == [0.5] and result.forming_friction == 0.05
    sim_fr, result_fr, checkpoints_fr = at_the_cap["frictional"]
    assert np.all(load_checkpoint(checkpoints_fr / "forming_layer2.npz")[0]["ball_friction"] == 0.5)
    assert result_fr.forming_friction is None and result_fr.compaction == "stress"


@pytest.fixture(scope="module")
def height_run(tmp_path_factory):
    """CLI run compacted by height at porosity 0.5, which the 0.85 MPa cap does not reach."""
    out = tmp_path_factory.mktemp("height")
    rc = main(RUN + ["--porosity", "0.5", "--compaction", "height", "--out", str(out)])
    return rc, out


def test_height_compaction_reaches_the_target_heights_and_records_the_plate_stress(height_run):
    rc, out = height_run
    assert rc == 0
    result = json.loads((out / "result.json").read_text())
    assert result["parameters"]["protocol"]["compaction"] == "height"
    assert result["forming"]["compaction"] == "height"
    layers = result["forming"]["layers"]
    for layer in layers:
        print(f"layer {layer['layer']}: peak {layer['peak_plate_stress_Pa'] / 1e6:.2f} MPa, end of hold "
              f"{layer['end_plate_stress_Pa'] / 1e6:.2f} MPa, spring-back {layer['spring_back_m'] * 1e3:.2f} mm")
        assert layer["compacted_height_m"] == pytest.approx(layer["target_height_m"], abs=1e-9)
        assert layer["end_plate_stress_Pa"] > 0  # the plate bears at the target height
        assert layer["spring_back_m"] == pytest.approx(layer["rebound_height_m"] - layer["compacted_height_m"], abs=1e-12)
        assert layer["spring_back_m"] > 0
    assert max(layer["peak_plate_stress_Pa"] for layer in layers) > CAP  # no cap
    _, meta = load_checkpoint(out / "specimen.npz")
    assert meta["protocol"]["compaction"] == "height" and meta["forming"]["compaction"] == "height"


@pytest.fixture(scope="module")
def lubricated_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lubricated")
    rc = main(RUN + ["--porosity", "0.55", "--forming-friction", "0.05", "--out", str(out)])
    return rc, out


def test_cli_lubricated_run_records_the_option_and_penetrates_at_the_run_friction(lubricated_run):
    rc, out = lubricated_run
    assert rc == 0
    result = json.loads((out / "result.json").read_text())
    assert result["parameters"]["protocol"]["forming_friction"] == 0.05
    assert result["parameters"]["protocol"]["compaction"] == "stress"
    assert result["forming"]["forming_friction"] == 0.05
    assert result["penetration"]["ball_friction"] == [0.5]  # on the balls when the surcharge went on
    snap, meta = load_checkpoint(out / "specimen.npz")
    assert np.all(snap["ball_friction"] == 0.5)
    assert meta["protocol"]["forming_friction"] == 0.05 and meta["params"]["ball_friction"] == 0.5


def test_specimen_file_formed_lubricated_penetrates_at_the_friction_of_the_run(lubricated_run, tmp_path):
    _, formed = lubricated_run
    out = tmp_path / "again"
    assert main(["run", "--specimen-file", str(formed / "specimen.npz"), "--friction", "0.3", "--threads", "1",
                 "--quiet", "--no-snapshots", "--speed", "50", "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["penetration"]["ball_friction"] == [0.3]
    assert result["parameters"]["micro"]["ball_friction"] == 0.3
    assert result["parameters"]["protocol"]["forming_friction"] == 0.05  # how the specimen was formed


def test_forming_options_are_validated():
    assert COMPACTION_MODES == ("stress", "height")
    assert FormingProtocol().compaction == "stress" and FormingProtocol().forming_friction is None
    assert FormingProtocol(forming_friction=0).forming_friction == 0
    with pytest.raises(ValueError, match="compaction must be one of stress, height, got 'volume'"):
        FormingProtocol(compaction="volume")
    for bad in (-0.1, float("nan"), True, "0.1", 11.0):
        with pytest.raises(ValueError, match=r"forming_friction must be a number in \[0, 10\] or None"):
            FormingProtocol(forming_friction=bad)


def test_cli_forming_options_errors(tmp_path, capsys):
    assert main(RUN + ["--compaction", "volume", "--out", str(tmp_path)]) == 2
    assert "compaction must be one of stress, height" in capsys.readouterr().err
    assert main(RUN + ["--forming-friction", "-1", "--out", str(tmp_path)]) == 2
    assert "forming_friction must be a number in [0, 10] or None, got -1.0" in capsys.readouterr().err
    assert main(["run", "--specimen-file", str(tmp_path / "specimen.npz"), "--forming-friction", "0.05",
                 "--out", str(tmp_path)]) == 2
    assert "--forming-friction: forming options do not apply to a --specimen-file" in capsys.readouterr().err
    assert main(RUN + ["--vibration-cycles", "-1", "--out", str(tmp_path)]) == 2
    assert "vibration_cycles must be an integer >= 0, got -1" in capsys.readouterr().err


def test_cli_vibration_cycles_reach_the_protocol():
    """The full-size presets form without vibration; --vibration-cycles 2 gives the paper's protocol as written."""
    import argparse

    from taichi_cbr.cli import _forming_protocol

    assert get_protocol("paper").vibration_cycles == 0 and get_protocol("fast").vibration_cycles == 0
    args = argparse.Namespace(preset="paper", forming_friction=None, compaction=None, vibration_cycles=2,
                              settings=[], specimen_file=None)
    protocol = _forming_protocol(args)
    assert protocol.vibration_cycles == 2 and protocol.forming_friction == 0.0


def test_forming_contact_model_forms_with_it_and_hands_over_the_runs_model():
    """Layers formed with lubricated linear spheres, the rolling model put in at the end: the
    packing is the one linear forming gives, bit for bit, and the simulation is a rolling one."""
    from taichi_cbr.lab.params import MicroParameters

    spec = named_specimen(SPECIMEN, porosity=0.61)
    protocol = get_protocol("tiny", forming_friction=0.0, forming_contact_model="linear")
    rolling = MicroParameters(contact_model="rolling", contact={"rolling_friction": 0.2})
    sim_r, res_r = form_specimen(spec, protocol, rolling, seed=SEED, progress=False, threads=1)
    sim_l, res_l = form_specimen(spec, protocol, MicroParameters(contact_model="linear"), seed=SEED, progress=False,
                                 threads=1)
    assert sim_r.contact_model.name == "rolling" and sim_l.contact_model.name == "linear"
    snap_r, snap_l = sim_r.snapshot(), sim_l.snapshot()
    assert snap_r["contact_model"] == "rolling"
    np.testing.assert_array_equal(snap_r["ball_position"], snap_l["ball_position"])
    assert res_r.porosity == res_l.porosity
    assert sim_r.dt < sim_l.dt  # the rolling spring's stable step
    packing = res_r.packing
    assert 0.0 <= packing["rattler_fraction"] < 0.5 and packing["load_bearing_coordination"] > 3.0
    assert 0.0 < packing["overlap_mean_over_radius"] <= packing["overlap_max_over_radius"] < 0.05
    # the base carries the part of the weight the mould wall does not; compaction locks in a radial stress
    assert 0.0 < packing["base_stress_Pa"] < 1.05 * packing["weight_stress_Pa"]
    assert packing["mould_radial_stress_Pa"] > 0.0
    with pytest.raises(ValueError, match=r"forming_contact_model must be one of linear, rolling, hertz, hertz\+rolling or None"):
        FormingProtocol(forming_contact_model="spheres")
