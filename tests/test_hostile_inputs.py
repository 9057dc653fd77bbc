"""Hostile input: every mistake a lab makes gets exit status 2 and one line that names the field,
the file and what to do; no traceback, and no non-finite number in any JSON written or printed.

The run checks here stop before any simulation (they cost a parse and a file check each)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import cli_error_line
from taichi_cbr.cli import main

REPO_ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def error_line(capsys, argv):
    """Run the CLI; it must exit 2 with a single 'taichi-cbr: error:' line and no traceback."""
    return cli_error_line(capsys, argv)


def finite_json(text):
    """Parse JSON refusing NaN and Infinity, and check every number in it is finite."""
    def refuse(token):
        raise AssertionError(f"non-finite number {token} in JSON")

    data = json.loads(text, parse_constant=refuse)

    def walk(v):
        if isinstance(v, float):
            assert math.isfinite(v)
        elif isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(data)
    return data


# --- recordings: units ------------------------------------------------------------------

LINEAR_KN = [(d, 5.0 * d) for d in np.arange(0.0, 8.01, 0.5)]  # 5 kN/mm: CBR 121 % (GB/T 50123)


def csv_text(header, rows, sep=","):
    return header + "\n" + "\n".join(sep.join(repr(float(v)) for v in row) for row in rows) + "\n"


def cbr_json(capsys, argv):
    assert main(argv) == 0
    return finite_json(capsys.readouterr().out)


def test_newtons_under_a_bare_header_are_detected_and_said(tmp_path, capsys):
    path = write(tmp_path, "lab_N.csv", csv_text("depth,force", [(d, f * 1000) for d, f in LINEAR_KN]))
    data = cbr_json(capsys, ["cbr", str(path), "--json"])
    assert data["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)  # the kN recording's value
    assert data["units"] == {"depth": "mm", "depth_source": "assumed", "force": "N", "force_source": "detected"}
    assert any("read as N" in n and "above 1000 %" in n for n in data["notes"])


def test_explicit_force_unit_wins_and_implausible_cbr_is_warned(tmp_path, capsys):
    path = write(tmp_path, "lab_N.csv", csv_text("depth,force", [(d, f * 1000) for d, f in LINEAR_KN]))
    assert main(["cbr", str(path), "--force-unit", "kN", "--json"]) == 0
    captured = capsys.readouterr()
    data = finite_json(captured.out)
    assert data["cbr_percent"] > 1e5 and data["units"]["force_source"] == "given"
    assert "warning: CBR" in captured.err and "--force-unit N" in captured.err
    assert any("above 1000 %" in n for n in data["notes"])


@pytest.mark.parametrize("header, factor, unit", [
    ("depth_mm,force_N", 1000.0, "N"), ("Depth (mm),Force (kN)", 1.0, "kN"),
    ("depth_mm,load [kgf]", 1 / 9.80665e-3, "kgf"), ("penetration_mm,force_lbf", 1 / 4.4482216152605e-3, "lbf"),
])
def test_units_in_the_header(tmp_path, capsys, header, factor, unit):
    path = write(tmp_path, "lab.csv", csv_text(header, [(d, f * factor) for d, f in LINEAR_KN]))
    data = cbr_json(capsys, ["cbr", str(path), "--json"])
    assert data["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert data["units"]["force"] == unit and data["units"]["force_source"] == "header"


def test_inches_detected_from_a_short_bare_depth_and_given_explicitly(tmp_path, capsys):
    rows = [(d / 25.4, f) for d, f in LINEAR_KN]
    bare = write(tmp_path, "inch.csv", csv_text("depth,force_kN", rows))
    data = cbr_json(capsys, ["cbr", str(bare), "--json"])
    assert data["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert data["units"]["depth"] == "in" and data["units"]["depth_source"] == "detected"
    assert any("read as inches" in n for n in data["notes"])
    assert cbr_json(capsys, ["cbr", str(bare), "--depth-unit", "in", "--json"])["units"]["depth_source"] == "given"
    # depths in inches under a header that says mm: the error speaks of units and says what to do
    labelled = write(tmp_path, "inch_mm.csv", csv_text("depth_mm,force_kN", rows))
    line = error_line(capsys, ["cbr", str(labelled)])
    assert str(labelled) in line and "depths read as mm" in line and "--depth-unit in" in line


def test_decimal_commas(tmp_path, capsys):
    text = "Depth (mm);Force (kN)\n" + "\n".join(f"{d:.1f};{f:.2f}".replace(".", ",") for d, f in LINEAR_KN) + "\n"
    data = cbr_json(capsys, ["cbr", str(write(tmp_path, "comma.csv", text)), "--json"])
    assert data["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert any("decimal commas" in n for n in data["notes"])
    # decimal commas in a comma-separated file cannot be read: said so, not misread
    text = "depth_mm,force_kN\n" + "\n".join(f"{d:.1f},{f:.2f}".replace(".", ",") for d, f in LINEAR_KN[1:]) + "\n"
    bad = write(tmp_path, "comma_comma.csv", "depth_mm,force_kN\n0,0\n" + text.split("\n", 1)[1])
    line = error_line(capsys, ["cbr", str(bad)])
    assert str(bad) in line and "decimal commas" in line and "';'" in line


@pytest.mark.parametrize("argv_extra", [[], ["--force-unit", "kN"], ["--force-unit", "N"]])
def test_huge_forces_are_an_error_never_infinity(tmp_path, capsys, argv_extra):
    path = write(tmp_path, "huge.csv", "depth,force\n0,0\n1,1e308\n2.5,1e308\n5,1e308\n")
    line = error_line(capsys, ["cbr", str(path), "--json", *argv_extra])
    assert str(path) in line and "force" in line and ("unit" in line)


def test_unknown_units(tmp_path, capsys):
    path = write(tmp_path, "t.csv", csv_text("depth_mm,force_t", LINEAR_KN))
    line = error_line(capsys, ["cbr", str(path)])
    assert "'force_t'" in line and "'t'" in line and "kN" in line
    good = write(tmp_path, "g.csv", csv_text("depth_mm,force_kN", LINEAR_KN))
    line = error_line(capsys, ["cbr", str(good), "--force-unit", "stone"])
    assert str(good) in line and "unknown force unit 'stone'" in line and "N, kN, kgf, lbf" in line
    line = error_line(capsys, ["cbr", str(good), "--depth-unit", "ft"])
    assert "unknown depth unit 'ft'" in line and "mm, in" in line


@pytest.mark.parametrize("value", ["0", "-50", "nan", "1e9"])
def test_piston_diameter_out_of_range(tmp_path, capsys, value):
    good = write(tmp_path, "g.csv", csv_text("depth_mm,force_kN", LINEAR_KN))
    line = error_line(capsys, ["cbr", str(good), "--piston-diameter", value])
    assert "--piston-diameter" in line and "[10, 200] mm" in line


def test_cbr_errors_print_no_traceback_as_a_process(tmp_path):
    path = write(tmp_path, "huge.csv", "depth,force\n0,0\n1,1e308\n2.5,1e308\n5,1e308\n")
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.run([sys.executable, "-m", "taichi_cbr", "cbr", str(path), "--json", "--force-unit", "kN"],
                          capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr and "Warning" not in proc.stderr


# --- run values and what a run would cost --------------------------------------------------


@pytest.mark.parametrize("argv, field, allowed", [
    (["--speed", "0"], "--speed", "> 0 mm/s"),
    (["--speed", "-3"], "--speed", "> 0 mm/s"),
    (["--speed", "nan"], "--speed", "> 0 mm/s"),
    (["--surcharge-mass", "1e9"], "--surcharge-mass", "[0, 50] kg"),
    (["--surcharge-mass", "-1"], "--surcharge-mass", "[0, 50] kg"),
    # micro-parameters: the parameter registry's declared names and ranges
    (["--friction", "inf"], "ball_friction", "[0, 10]"),
    (["--wall-friction", "-0.1"], "wall_friction", "[0, 10]"),
    (["--density", "0"], "density_kg_m3", "(0, inf) kg/m^3"),
    (["--stiffness", "-1"], "ball_stiffness_N_per_m", "(0, inf) N/m"),
    (["--snapshot-interval", "0"], "--snapshot-interval", "(0, 10] s"),
    (["--threads", "5000"], "--threads", "[1, 1024]"),
    (["--seed", "-1"], "--seed", "[0, "),
    (["--frame-size", "0x0"], "--frame-size", "16x16 and 8192x8192"),
    (["--frame-size", "big"], "--frame-size", "800x600"),
])
def test_run_values_out_of_range(tmp_path, capsys, argv, field, allowed):
    line = error_line(capsys, ["run", "--preset", "tiny", "--out", str(tmp_path / "o"), *argv])
    assert field in line and allowed in line
    assert not (tmp_path / "o").exists()  # refused before the output folder is made


def test_a_speed_that_jumps_balls_is_refused_with_the_allowed_range(tmp_path, capsys):
    line = error_line(capsys, ["run", "--specimen", "single-9.5", "--preset", "tiny", "--speed", "1e6",
                               "--out", str(tmp_path / "o")])
    assert "--speed 1e+06 mm/s" in line and "per time step" in line and "allowed range is (0, 60] mm/s" in line


def test_a_rate_dominated_speed_is_refused_with_the_allowed_range(tmp_path, capsys):
    """3000 mm/s on tiny (500 x its quasi-static 6 mm/s) gave CBR 225 % against 3.0 % on one formed
    specimen: the inertia of the balls, not their bearing. Above 10 x the quasi-static speed a run is refused."""
    line = error_line(capsys, ["run", "--specimen", "single-9.5", "--preset", "tiny", "--speed", "3000",
                               "--out", str(tmp_path / "o")])
    assert "--speed 3000 mm/s is 500 x the quasi-static 6 mm/s" in line and "(0, 60] mm/s" in line


def test_a_gradation_of_a_billion_balls_is_refused_with_its_figures(tmp_path, capsys):
    fine = write(tmp_path, "fine.csv", "sieve_mm,passing_percent\n0.075,0\n0.15,100\n")
    line = error_line(capsys, ["run", "--gradation-file", str(fine), "--preset", "fast", "--out", str(tmp_path / "o")])
    assert "cannot run here" in line and "balls" in line and "TB of memory" in line and "this machine has" in line
    assert "--porosity" in line  # what to do


@pytest.mark.parametrize("argv", [["--gradation-file", "G12"], ["--specimen", "single-9.5", "--stiffness", "1e15"]])
def test_costly_runs_need_yes(tmp_path, capsys, argv):
    g12 = write(tmp_path, "g12.csv", "sieve_mm,passing_percent\n1,0\n2,100\n")
    argv = [str(g12) if a == "G12" else a for a in argv]
    line = error_line(capsys, ["run", "--preset", "tiny", *argv, "--out", str(tmp_path / "o")])
    assert "more than 1 h of wall time; give --yes" in line and "steps" in line


def test_estimate_follows_the_engine_time_step_and_yes_lifts_only_the_confirmation():
    from taichi_cbr.lab.estimate import RunRefused, check_run, estimate_run
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity, get_protocol

    spec = named_specimen("single-9.5", porosity=default_porosity("single-9.5", "tiny"))
    est = estimate_run(spec, get_protocol("tiny"), MicroParameters(), PenetrationConfig())
    # a tiny run of single-9.5 (seed 1) had 270 balls and time steps of 2.1148e-05 s while forming
    # (linear spheres) and 1.4954e-05 s while penetrating (the rolling spring); its smallest ball is a
    # little larger than the class's lower size, which the estimate takes
    assert est.n_balls == 270
    assert 0.97 * 2.1148e-05 <= est.forming_dt_s <= 2.1148e-05
    assert 0.97 * 1.4954e-05 <= est.dt_s <= 1.4954e-05
    assert est.penetration_steps == pytest.approx((0.1 + 8e-3 / 6e-3 + 0.01) / est.dt_s, rel=1e-3)  # 6 mm/s on tiny
    stiff = estimate_run(spec, get_protocol("tiny"), MicroParameters(ball_stiffness_N_per_m=1e15), PenetrationConfig())
    assert stiff.dt_s == pytest.approx(est.dt_s * (0.98e7 / 1e15) ** 0.5, rel=1e-9)
    with pytest.raises(RunRefused, match="give --yes"):
        check_run(stiff)
    check_run(stiff, yes=True)  # a confirmed long run goes ahead
    with pytest.raises(RunRefused, match="cannot run here"):
        check_run(est, yes=True, memory_bytes=1e8)  # more memory than the machine has: never


# --- files named on the command line -------------------------------------------------------


def test_gradation_file_missing_a_folder_or_binary(tmp_path, capsys):
    out = str(tmp_path / "o")
    line = error_line(capsys, ["run", "--gradation-file", str(tmp_path / "nope.csv"), "--out", out])
    assert f"--gradation-file {tmp_path / 'nope.csv'}: no such gradation file" in line and ".csv" in line
    line = error_line(capsys, ["run", "--gradation-file", str(tmp_path), "--out", out])
    assert "--gradation-file" in line and "is a folder" in line
    binary = tmp_path / "g.csv"
    binary.write_bytes(b"\xff\xfe\x00\x01" * 10)
    line = error_line(capsys, ["run", "--gradation-file", str(binary), "--out", out])
    assert "--gradation-file" in line and "not a text file" in line
    assert not (tmp_path / "o").exists()


def test_out_that_is_a_file_is_refused_before_any_simulation(tmp_path, capsys):
    f = write(tmp_path, "taken", "x")
    line = error_line(capsys, ["run", "--specimen", "single-9.5", "--preset", "tiny", "--out", str(f)])
    assert f"--out {f} is a file, not a folder: give a folder" in line
    line = error_line(capsys, ["run", "--specimen", "single-9.5", "--preset", "tiny", "--out", str(f / "sub")])
    assert "--out" in line and "cannot create the folder" in line
    assert f.read_text() == "x"


def _npz(tmp_path, name, **arrays):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def _checkpoint(tmp_path, name, snap, meta):
    from taichi_cbr.io.checkpoint import save_checkpoint

    return save_checkpoint(tmp_path / name, snap, meta)


FORMED_META = {"forming": {"mould_radius_m": 0.0375, "classes": ["9.5-13.2"]}, "protocol": {"name": "tiny"},
               "params": {}, "specimen": {"name": "x"}}


def test_specimen_files_that_are_not_formed_specimens(tmp_path, capsys):
    from conftest import make_snapshot

    cases = {
        "missing": (tmp_path / "missing.npz", "no such checkpoint file"),
        "folder": (tmp_path, "is a folder, not a checkpoint file"),
        "other": (_npz(tmp_path, "other.npz", a=np.ones(3)), "without taichi_cbr's meta_json entry"),
        "objects": (_npz(tmp_path, "obj.npz", meta_json=np.array([{"a": 1}], dtype=object)),
                    "holds Python objects, which are never loaded"),
        "text": (write(tmp_path, "text.npz", "not a zip"), "not a readable taichi_cbr checkpoint"),
        "layer": (_checkpoint(tmp_path, "forming_layer2.npz", make_snapshot(), {"key": {}, "layer": 2}),
                  "a checkpoint of forming layer 2 (of an unfinished forming), not a formed specimen"),
        "bare": (_checkpoint(tmp_path, "bare.npz", make_snapshot(), {}), "without the formed specimen's forming"),
    }
    for name, (path, expected) in cases.items():
        line = error_line(capsys, ["run", "--specimen-file", str(path), "--out", str(tmp_path / "o")])
        assert f"--specimen-file {path}" in line and expected in line, (name, line)
        assert "specimen.npz" in line or "form the specimen again" in line, (name, line)  # what to do
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("damage, expected", [
    (lambda s: s["ball_position"].__setitem__((1, 2), np.nan), "ball_position[1, 2] is nan"),
    (lambda s: s["ball_velocity"].__setitem__((0, 0), np.inf), "ball_velocity[0, 0] is inf"),
    (lambda s: s.__setitem__("ball_velocity", s["ball_velocity"][:2]), "ball_velocity has shape (2, 3), expected"),
    (lambda s: s.__setitem__("ball_radius", -s["ball_radius"]), "ball_radius[0] is -0.005, must be > 0"),
    (lambda s: s.__setitem__("contact_pairs", np.array([[0, 9]], dtype=np.int32)), "contact_pairs names balls"),
    (lambda s: s.pop("ball_kn"), "missing ball_kn"),
])
def test_damaged_checkpoints_are_refused_by_every_reader(tmp_path, capsys, damage, expected):
    from conftest import make_snapshot

    snap = make_snapshot()
    damage(snap)
    path = _checkpoint(tmp_path, "specimen.npz", snap, FORMED_META)
    for argv in (["run", "--specimen-file", str(path), "--out", str(tmp_path / "o")],
                 ["render", str(path), "--out", str(tmp_path / "r")],
                 ["export", str(path), "--out", str(tmp_path / "e")]):
        line = error_line(capsys, argv)
        assert str(path) in line and expected in line, line


# --------------------------------------------------------------------------- round two
@pytest.mark.parametrize("argv, flag, setting", [
    (["--set", "ball_friction=0.3", "--friction", "0.6"], "--friction 0.6", "--set ball_friction=0.3"),
    (["--stiffness", "2e7", "--set", "ball_stiffness_N_per_m=3e7"], "--stiffness 2e+07",
     "--set ball_stiffness_N_per_m=30000000.0"),
    (["--wall-friction", "0.2", "--set", "wall_friction=0.4"], "--wall-friction 0.2", "--set wall_friction=0.4"),
])
def test_two_values_for_one_parameter_are_an_error_naming_both(tmp_path, capsys, argv, flag, setting):
    for command in (["run", "--specimen", "single-9.5", "--preset", "tiny"],
                    ["calibrate", "--recording", str(tmp_path / "none.csv"), "--specimen", "single-9.5"]):
        line = error_line(capsys, [*command, *argv, "--out", str(tmp_path / "o")])
        assert flag in line and setting in line and "give one of them" in line
    assert not (tmp_path / "o").exists()


def test_a_negative_number_after_an_option_gets_the_range_not_argparse(tmp_path, capsys):
    line = error_line(capsys, ["run", "--specimen", "single-9.5", "--preset", "tiny", "--stiffness", "-1e7",
                               "--out", str(tmp_path / "o")])
    assert "ball_stiffness_N_per_m" in line and "(0, inf) N/m" in line and "-10000000" in line


@pytest.mark.parametrize("name", ["two\nlines", "tab\there", "x" * 101])
def test_a_gradation_name_that_would_break_a_file_is_refused_before_the_run(tmp_path, capsys, name):
    grading = tmp_path / "g.json"
    grading.write_text(json.dumps({"name": name, "sieve_mm": [9.5, 13.2], "passing_percent": [0, 100]}))
    line = error_line(capsys, ["run", "--gradation-file", str(grading), "--preset", "tiny", "--out", str(tmp_path / "o")])
    assert "--gradation-file" in line and "name" in line
    assert not (tmp_path / "o").exists()


def test_every_command_refuses_an_out_it_cannot_write_before_it_works(tmp_path, capsys):
    blocker = write(tmp_path, "a-file", "x")
    out = str(blocker / "sub")  # a folder under a file cannot be made
    rec = write(tmp_path, "lab.csv", "depth_mm,force_kN\n" + "".join(f"{d / 2},{d}\n" for d in range(1, 17)))
    specimen = str(tmp_path / "specimen.npz")  # the folder is checked first: the file need not exist
    commands = [["sweep", "--specimen", "single-9.5", "--preset", "tiny", "--seeds", "1"],
                ["diagnose", "--recording", str(rec), "--specimen", "single-9.5", "--preset", "tiny"],
                ["calibrate", "--recording", str(rec), "--specimen", "single-9.5", "--preset", "tiny"],
                ["render", specimen], ["export", specimen]]
    for argv in commands:
        line = error_line(capsys, [*argv, "--out", out])
        assert "--out" in line and "cannot create the folder" in line, argv


def test_a_render_size_beyond_8192_pixels_is_refused(tmp_path, capsys):
    line = error_line(capsys, ["render", str(tmp_path / "missing.npz"), "--size", "100000x100000",
                               "--out", str(tmp_path / "o")])
    assert "--size must be between 16x16 and 8192x8192 pixels" in line


def test_a_result_file_with_infinity_is_refused_by_the_report(tmp_path, capsys):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "result.json").write_text('{"cbr": {"cbr_percent": Infinity}}')
    line = error_line(capsys, ["report", str(folder)])
    assert "Infinity is not a JSON number" in line


def test_json_files_never_hold_a_non_finite_number(tmp_path):
    from taichi_cbr.io.files import write_json

    path = write_json(tmp_path / "x.json", {"a": float("nan"), "b": np.array([1.0, np.inf]), "c": [np.float64("-inf")]})
    assert finite_json(path.read_text()) == {"a": None, "b": [1.0, None], "c": [None]}


@pytest.mark.parametrize("shape, expected", [
    ("sine", "oscillates"), ("falling", "falls from its first reading"),
])
def test_a_recording_that_is_no_penetration_curve_is_said_before_any_simulation(tmp_path, capsys, shape, expected):
    d = np.arange(0.0, 8.01, 0.25)
    force = {"sine": 5.0 + 4.0 * np.sin(3.0 * d), "falling": 10.0 - d}[shape]
    rec = write(tmp_path, f"{shape}.csv", "depth_mm,force_kN\n" + "".join(f"{a:g},{b:.4f}\n" for a, b in zip(d, force)))
    line = error_line(capsys, ["diagnose", "--recording", str(rec), "--specimen", "single-9.5", "--preset", "tiny",
                               "--seeds", "1", "2", "3", "--workers", "0", "--out", str(tmp_path / "o")])
    assert "not a CBR penetration curve" in line and expected in line


def test_a_specimen_that_gives_way_at_its_first_reading_is_a_penetration_curve():
    from taichi_cbr.studies.signatures import penetration_curve_problem

    d = np.arange(0.0, 8.01, 0.5)
    crushed = np.concatenate([[0.0], 0.62 * np.exp(-d[1:] / 8.0)])  # read from (0, 0): rises, then gives way
    assert penetration_curve_problem(d, crushed) is None
    assert "falls from its first reading" in penetration_curve_problem(d[1:], crushed[1:])  # no zero reading


def test_a_recording_a_thousand_times_the_model_names_the_unit():
    from taichi_cbr.studies.signatures import level_problem

    d = np.arange(0.5, 8.01, 0.5)
    assert "newtons read as kN" in level_problem(1000.0 * 2.0 * d, 2.0 * d)
    assert "another unit or another test" in level_problem(250.0 * 2.0 * d, 2.0 * d)
    assert "another unit or another test" in level_problem(2.0 * d / 250.0, 2.0 * d)
    assert level_problem(2.5 * d, 2.0 * d) is None
    assert level_problem(0.03 * d, 2.0 * d) is None  # a crushed or soft-contact specimen: the candidates' to explain
