"""The parameter registry (taichi_cbr.lab.registry), --set and --contact-model, end to end on tiny runs."""

import json

import numpy as np
import pytest

from taichi_cbr.lab import registry
from taichi_cbr.cli import main
from taichi_cbr.core.declarations import STAGES
from taichi_cbr.lab.params import MicroParameters


def test_every_parameter_is_declared_with_unit_range_stage_and_a_valid_default():
    entries = registry.entries()
    for name in ("ball_stiffness_N_per_m", "ball_friction", "wall_friction", "contact_model", "rolling_friction",
                 "rolling_stiffness_factor", "twisting_friction", "shear_modulus_Pa", "poisson_ratio"):
        assert name in entries
    for name, e in entries.items():
        assert e.declaration.stage in STAGES and e.declaration.doc
        assert e.declaration.check(name, e.default) == e.default or e.default is None


def test_settings_are_parsed_checked_and_routed_to_the_run_parameters():
    s = registry.parse_settings(["contact_model=rolling", "rolling_friction=0.3", "ball_friction=0.4"])
    p = registry.micro_parameters(s)
    assert p.contact_model == "rolling" and p.ball_friction == 0.4
    assert p.contact_parameters().rolling_friction == 0.3
    d = p.to_dict()
    assert d["contact_parameters"] == {"rolling_friction": 0.3, "rolling_stiffness_factor": 1.0,
                                       "twisting_friction": 0.0}
    assert MicroParameters.from_dict(d) == p
    table = registry.parameter_table(p)
    assert table["rolling_friction"] == {"value": 0.3, "unit": "-", "stage": "both", "source": "set"}
    assert table["wall_friction"]["source"] == "default" and "poisson_ratio" not in table


@pytest.mark.parametrize("pairs, message", [
    (["rolling_frict=0.3"], r"unknown parameter 'rolling_frict'; did you mean rolling_friction"),
    (["rolling_friction=2"], r"rolling_friction must be a number in \[0, 1\], got 2.0"),
    (["ball_friction=abc"], r"ball_friction must be a number in \[0, 10\], got 'abc'"),
    (["contact_model=jkr"], r"contact_model must be one of linear, rolling, hertz, hertz\+rolling, got 'jkr'"),
    (["ball_friction=0.2", "ball_friction=0.3"], "ball_friction is set twice"),
    (["ball_friction"], "--set takes NAME=VALUE"),
    (["poisson_ratio=0.2"], r"poisson_ratio is a parameter of contact model 'hertz', but the run's contact_model is "
                            r"'rolling' \(set contact_model=hertz\)"),
    (["contact_model=linear", "rolling_friction=0.2"], r"rolling_friction is a parameter of contact model 'rolling', "
                                                       r"but the run's contact_model is 'linear'"),
])
def test_bad_settings_are_refused_with_the_name_and_the_range(pairs, message):
    with pytest.raises(ValueError, match=message):
        registry.micro_parameters(registry.parse_settings(pairs))


def test_cli_refuses_bad_settings_before_any_simulation(capsys, tmp_path):
    assert main(["run", "--preset", "tiny", "--contact-model", "linear", "--set", "rolling_friction=0.2",
                 "--out", str(tmp_path)]) == 2
    assert "rolling_friction is a parameter of contact model 'rolling'" in capsys.readouterr().err
    assert main(["run", "--preset", "tiny", "--contact-model", "rolling", "--set", "rolling_friction=1.5",
                 "--out", str(tmp_path)]) == 2
    assert "rolling_friction must be a number in [0, 1], got 1.5" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
    assert main(["parameters"]) == 0
    listing = capsys.readouterr().out
    assert "[contact:rolling]" in listing and "rolling_friction = 0.15 ([0, 1]; both)" in listing


def test_calibration_files_and_sweeps_take_registry_parameters(tmp_path):
    from taichi_cbr.studies.calibration import PARAMETERS, load_calibrated_params
    from taichi_cbr.studies.sweep import build_grid, task_inputs

    f = tmp_path / "p.json"
    f.write_text(json.dumps({"contact_model": "rolling", "rolling_friction": 0.15, "ball_friction": 0.4}))
    p = load_calibrated_params([f])
    assert p.contact_model == "rolling" and p.contact_parameters().rolling_friction == 0.15
    assert PARAMETERS["rolling_friction"].field == "rolling_friction"
    tasks = build_grid({"rolling_friction": [0.1, 0.2]}, {"contact_model": "rolling", "preset": "tiny"})
    params = [task_inputs(t)[2] for t in tasks]
    assert [q.contact_parameters().rolling_friction for q in params] == [0.1, 0.2]
    with pytest.raises(ValueError, match="unknown sweep parameter"):
        build_grid({"rolling_frict": [0.1]})
    # forming options give the preset's protocol with them
    tasks = build_grid({"forming_friction": [0.0, 0.1]}, {"preset": "tiny"})
    protocols = [task_inputs(t)[1] for t in tasks]
    assert [q.forming_friction for q in protocols] == [0.0, 0.1] and protocols[0].name == "tiny"


def test_crushing_parameters_turn_crushing_on():
    from taichi_cbr.studies.sweep import build_grid, task_inputs

    assert registry.crushing_config({}) is None
    c = registry.crushing_config(registry.parse_settings(["sigma0_Pa=5e6", "weibull_modulus=4"]), seed=3)
    assert c.sigma0_Pa == 5e6 and c.weibull_modulus == 4 and c.seed == 3
    tasks = build_grid({"sigma0_Pa": [1e6, 1e7]}, {"preset": "tiny"})
    assert [task_inputs(t)[5].sigma0_Pa for t in tasks] == [1e6, 1e7]
    assert task_inputs(build_grid({"seed": [1]})[0])[5] is None


def test_forming_options_are_registered_and_reach_the_protocol():
    settings = registry.parse_settings(["forming_friction=0.05", "compaction=height", "ball_friction=0.4"])
    protocol = registry.forming_protocol(settings, "tiny")
    assert protocol.forming_friction == 0.05 and protocol.compaction == "height"
    assert registry.micro_parameters(settings).ball_friction == 0.4  # the micro part as before
    assert registry.entry("compaction").declaration.stage == "forming"
    with pytest.raises(ValueError, match="compaction must be one of stress, height"):
        registry.parse_settings(["compaction=vibro"])


# --------------------------------------------------------------------------- end to end (tiny)
@pytest.fixture(scope="module")
def rolling_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rolling")
    status = main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--seed", "1",
                   "--contact-model", "rolling", "--set", "rolling_friction=0.3", "--no-snapshots", "--quiet",
                   "--out", str(out)])
    return status, out


def test_a_run_with_rolling_resistance_records_its_model(rolling_run):
    status, out = rolling_run
    assert status == 0
    result = json.loads((out / "result.json").read_text())
    params = result["parameters"]
    assert params["engine"]["contact_model"] == "rolling"
    assert params["engine"]["contact_parameters"]["rolling_friction"] == 0.3
    assert params["registry"]["rolling_friction"]["value"] == 0.3
    assert result["forces"]["force_at_5_mm_kN"] > 0.0
    from taichi_cbr.io.checkpoint import load_checkpoint

    snap, meta = load_checkpoint(out / "specimen.npz")
    assert snap["contact_model"] == "rolling" and snap["contact_history"].shape[1] == 7
    assert meta["params"]["contact_model"] == "rolling"


def test_a_formed_specimen_is_penetrated_with_another_contact_model(rolling_run, tmp_path):
    """The rolling specimen penetrated with Hertz-Mindlin: the shear histories carry over."""
    status, out = rolling_run
    assert status == 0
    assert main(["run", "--specimen-file", str(out / "specimen.npz"), "--contact-model", "hertz", "--set",
                 "shear_modulus_Pa=1e9", "--no-snapshots", "--quiet",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["parameters"]["engine"]["contact_model"] == "hertz"
    assert result["parameters"]["engine"]["contact_parameters"]["shear_modulus_Pa"] == 1e9
    from taichi_cbr.lab.recording import read_recording

    rec = read_recording(tmp_path / "curve.csv")  # refuses non-finite cells
    curve = np.array([rec.depth_mm, rec.force_kN])
    assert np.all(np.isfinite(curve)) and curve[1].max() > 0.0  # the specimen carried the indenter


def test_default_physics_is_the_crushed_stone_default_and_old_files_read_as_linear():
    from taichi_cbr.lab.params import DEFAULT_CONTACT_MODEL, MicroParameters
    from taichi_cbr.lab.specimen import get_protocol

    params = MicroParameters()
    assert params.contact_model == DEFAULT_CONTACT_MODEL == "rolling"
    assert params.contact["rolling_friction"] == registry.entry("rolling_friction").default
    # parameter files from before the contact model was recorded were made with the linear model
    old = {k: v for k, v in params.to_dict().items() if k not in ("contact_model", "contact_parameters")}
    assert MicroParameters.from_dict(old).contact_model == "linear"
    assert MicroParameters.from_dict(params.to_dict()) == params
    # the full-size presets form dense (lubricated linear spheres); tiny forms loose
    for preset in ("paper", "fast"):
        assert get_protocol(preset).forming_friction == 0.0
        assert get_protocol(preset).forming_contact_model == "linear"
    assert get_protocol("tiny").forming_friction is None


def test_an_alias_is_read_as_its_parameter_and_says_its_name(capsys):
    from taichi_cbr.studies.calibration import _parameter

    assert registry.parse_settings(["ball_stiffness=2e7", "shear_modulus=1e9"]) == {
        "ball_stiffness_N_per_m": 2e7, "shear_modulus_Pa": 1e9}
    assert registry.entry("stiffness").name == "ball_stiffness_N_per_m"
    assert _parameter("ball_stiffness_N_per_m").name == "ball_stiffness"  # calibration's name, unit dropped
    registry.say_aliases()
    err = capsys.readouterr().err
    assert "ball_stiffness is the parameter ball_stiffness_N_per_m" in err
    assert "shear_modulus is the parameter shear_modulus_Pa" in err


def test_the_cli_says_the_name_of_an_alias_flag_when_the_command_is_done(capsys, tmp_path):
    import argparse

    from taichi_cbr import cli

    args = argparse.Namespace(stiffness=2e7, friction=None, wall_stiffness=None, wall_friction=0.5, density=None)
    assert cli._micro_flags(args) == {"ball_stiffness_N_per_m": 2e7, "wall_friction": 0.5}
    cli._say_aliases(0)
    assert capsys.readouterr().err == "taichi-cbr: --stiffness is the parameter ball_stiffness_N_per_m\n"
    # a refused command: its one error line, no note
    assert main(["calibrate", "--recording", str(tmp_path / "missing.csv"), "--preset", "tiny", "--stiffness", "2e7",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("taichi-cbr: error:")
