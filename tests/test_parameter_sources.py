"""A value the user gives is applied even when it equals the default, and result.json says where
every micro-parameter came from (user, specimen file, default). Tiny runs at 50 mm/s."""

import json

import pytest

from taichi_cbr.cli import main

RUN = ["--speed", "50", "--no-snapshots", "--quiet"]  # no --threads: one Taichi configuration per test process


@pytest.fixture(scope="module")
def frictionless(tmp_path_factory):
    """A tiny specimen formed and penetrated with ball friction 0."""
    out = tmp_path_factory.mktemp("f0") / "run"
    assert main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--porosity", "0.55", "--friction", "0",
                 "--out", str(out), *RUN]) == 0
    return out


def result(out):
    return json.loads((out / "result.json").read_text())


def test_a_given_default_friction_is_applied_to_a_specimen_file(frictionless, tmp_path):
    formed = result(frictionless)
    assert formed["parameters"]["micro"]["ball_friction"] == 0.0
    assert formed["parameter_sources"]["ball_friction"] == "user"
    assert formed["parameter_sources"]["wall_friction"] == "default"
    specimen = str(frictionless / "specimen.npz")
    assert main(["run", "--specimen-file", specimen, "--out", str(tmp_path / "kept"), *RUN]) == 0
    kept = result(tmp_path / "kept")
    assert kept["parameters"]["micro"]["ball_friction"] == 0.0
    assert set(kept["parameter_sources"].values()) == {"specimen file"}
    assert kept["cbr"]["cbr_percent"] == pytest.approx(formed["cbr"]["cbr_percent"], rel=1e-9)
    # --friction 0.5 is the default value, and it is what the user asked for: it is applied
    assert main(["run", "--specimen-file", specimen, "--friction", "0.5", "--out", str(tmp_path / "mu"), *RUN]) == 0
    mu = result(tmp_path / "mu")
    assert mu["parameters"]["micro"]["ball_friction"] == 0.5
    assert mu["parameter_sources"]["ball_friction"] == "user"
    assert mu["parameter_sources"]["ball_stiffness_N_per_m"] == "specimen file"
    assert mu["forces"] != kept["forces"]  # another friction, another curve


def test_what_does_not_apply_to_a_specimen_file_is_refused(frictionless, tmp_path, capsys):
    specimen = str(frictionless / "specimen.npz")
    for argv, expected in ((["--seed", "3"], "--seed does not apply to --specimen-file"),
                           (["--preset", "fast"], "--preset does not apply to --specimen-file"),
                           (["--porosity", "0.5"], "--porosity does not apply to --specimen-file"),
                           (["--density", "3000"], "--density 3000 cannot change the formed specimen")):
        assert main(["run", "--specimen-file", specimen, *argv, "--out", str(tmp_path / "x"), *RUN]) == 2
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_refused_density_leaves_the_previous_run_in_its_folder(frictionless, tmp_path, capsys):
    """The density check reads the specimen file before the output folder is claimed: the run already
    in --out is neither moved to superseded/ nor touched."""
    specimen = str(frictionless / "specimen.npz")
    out = tmp_path / "previous"
    assert main(["run", "--specimen-file", specimen, "--out", str(out), *RUN]) == 0
    before = sorted(p.name for p in out.iterdir())
    assert main(["run", "--specimen-file", specimen, "--density", "3000", "--out", str(out), *RUN]) == 2
    assert "--density 3000 cannot change the formed specimen" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before and not (out / "superseded").exists()
