"""``taichi-cbr cbr RECORDING.csv``: summary, JSON output and error exit status."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichi_cbr.cli import build_parser, main
from taichi_cbr.lab.recording import write_curve_csv

REPO_ROOT = Path(__file__).resolve().parents[1]


def run_module(module, *args):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=60,
    )


@pytest.fixture
def linear_csv(tmp_path):
    """F = 5 kN/mm * depth, every 0.5 mm to 8 mm."""
    depth = np.arange(0.0, 8.0 + 1e-9, 0.5)
    path = tmp_path / "linear.csv"
    write_curve_csv(path, depth, 5.0 * depth, {"source": "test"})
    return path


@pytest.fixture
def toe_csv(tmp_path):
    """Quadratic toe of 1.2 mm joined to F = 5 kN/mm * (depth - 0.6 mm)."""
    depth = np.arange(0.0, 8.0 + 1e-9, 0.5)
    force = np.where(depth < 1.2, 5.0 / 2.4 * depth**2, 3.0 + 5.0 * (depth - 1.2))
    path = tmp_path / "toe.csv"
    write_curve_csv(path, depth, force)
    return path


def test_parser_has_cbr_subcommand():
    parser = build_parser()
    assert parser.prog == "taichi-cbr"
    assert "discrete element method" in parser.description
    args = parser.parse_args(["cbr", "x.csv", "--standard", "astm-d1883", "--seating", "off", "--json"])
    assert (args.recording, args.standard, args.seating, args.json) == ("x.csv", "astm-d1883", "off", True)


def test_json_output(linear_csv, capsys):
    assert main(["cbr", str(linear_csv), "--json"]) == 0
    out = capsys.readouterr().out
    data = json.loads(out)  # exactly one JSON object
    assert data["cbr_2_5_percent"] == pytest.approx(90.9457, rel=1e-5)
    assert data["cbr_5_0_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert data["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert data["governing_depth_mm"] == 5.0
    assert data["seating_offset_mm"] == 0.0
    assert data["force_2_5_kN"] == pytest.approx(12.5)
    assert data["force_5_0_kN"] == pytest.approx(25.0)
    assert data["standard"] == "GB/T 50123-2019"
    assert len(data["corrected_depth_mm"]) == len(data["corrected_force_kN"]) == 17


def test_json_astm_and_seating(toe_csv, capsys):
    assert main(["cbr", str(toe_csv), "--standard", "astm-d1883", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["standard"] == "ASTM D1883"
    assert data["seating_applied"] is True
    assert data["seating_offset_mm"] == pytest.approx(0.6, abs=0.05)
    assert data["force_2_5_kN"] == pytest.approx(12.7, abs=0.01)  # 5 kN/mm * 2.54 mm
    assert data["cbr_2_5_percent"] == pytest.approx(95.097, rel=1e-3)  # on ASTM's 3 in^2 piston
    assert data["piston_area_mm2"] == pytest.approx(1935.48)
    assert main(["cbr", str(toe_csv), "--standard", "astm-d1883", "--piston-diameter", "50", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cbr_2_5_percent"] == pytest.approx(93.740, rel=1e-3)
    assert main(["cbr", str(toe_csv), "--seating", "off", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["seating_offset_mm"] == 0.0
    assert data["force_2_5_kN"] == pytest.approx(9.5)


def test_human_summary(toe_csv, capsys):
    assert main(["cbr", str(toe_csv)]) == 0
    out = capsys.readouterr().out
    assert "GB/T 50123-2019" in out
    assert "seating correction: applied, offset 0.600 mm" in out
    assert "at 2.5 mm: force 12.500 kN, pressure 6366 kPa, CBR 90.9 %" in out
    assert "at 5.0 mm: force 25.000 kN, pressure 12732 kPa, CBR 121.3 %" in out
    assert "CBR = 121.3 % (governing depth 5.0 mm)" in out


def test_errors_exit_2_without_traceback(tmp_path, capsys):
    missing = tmp_path / "missing.csv"
    assert main(["cbr", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err == f"taichi-cbr: error: {missing}: file not found\n"

    short = tmp_path / "short.csv"
    short.write_text("depth_mm,force_kN\n0,0\n0.9,1\n1.8,2\n")
    assert main(["cbr", str(short), "--seating", "off"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("taichi-cbr: error: ")
    assert "the curve ends at 1.8 mm; CBR needs at least 2.5 mm" in err
    assert "Traceback" not in err


def test_no_subcommand_prints_help(capsys):
    assert main([]) == 2
    assert "usage: taichi-cbr" in capsys.readouterr().err


def test_python_dash_m(linear_csv, tmp_path):
    proc = run_module("taichi_cbr.cli", "cbr", str(linear_csv), "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["cbr_percent"] == pytest.approx(121.2609, rel=1e-5)
    assert data["governing_depth_mm"] == 5.0

    bad = tmp_path / "bad.csv"
    bad.write_text("depth_mm,force_kN\n0,0\n1,-2\n")
    proc = run_module("taichi_cbr", "cbr", str(bad))
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith("taichi-cbr: error: ")
    assert "negative force -2.0 kN on line 3" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cbr_subcommand_does_not_import_taichi(linear_csv):
    code = (
        "import sys; from taichi_cbr.cli import main; "
        f"rc = main(['cbr', {str(linear_csv)!r}, '--json']); "
        "assert rc == 0; assert 'taichi' not in sys.modules, 'taichi imported'"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["cbr_2_5_percent"] == pytest.approx(90.9457, rel=1e-5)


def test_version(capsys):
    from taichi_cbr import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"taichi-cbr {__version__}\n"
