"""Lab recordings with readings a lab gets wrong: each is refused with one sentence that names the line, the
value and what to do (``taichi-cbr cbr`` exits 2 with one error line), or read with a note that says what
looks wrong; ordinary recordings (smooth curves, load drops, noisy virtual curves) are read as before."""

import json

import numpy as np
import pytest

from conftest import cli_error_line
from taichi_cbr.cli import main
from taichi_cbr.lab.cbr import compute_cbr
from taichi_cbr.lab.recording import RecordingError, read_recording

DEPTHS = np.arange(0.0, 8.001, 0.5)
# kN, a lab's curve: CBR 105.1 % at 2.5 mm (14.439 kN), 101.9 % at 5 mm
FORCES = np.array([0.0, 3.6, 6.9, 9.8, 12.3, 14.439, 16.2, 17.7, 19.0, 20.1, 21.0, 21.8, 22.5, 23.1, 23.6, 24.0, 24.4])


def write(tmp_path, text, name="rec.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def csv_text(header, depths, forces):
    return header + "\n" + "\n".join(f"{d:.10g},{f:.10g}" for d, f in zip(depths, forces)) + "\n"


def error_line(capsys, argv):
    """Run the CLI; it must exit 2 with a single 'taichi-cbr: error:' line, no traceback, no output."""
    return cli_error_line(capsys, argv, no_output=True)


def cbr_json(capsys, path):
    assert main(["cbr", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


# --- one reading in N among readings in kN --------------------------------------------------------


def test_one_reading_in_newtons_among_kilonewtons_is_refused(tmp_path, capsys):
    forces = FORCES.copy()
    forces[5] *= 1000.0  # 2.5 mm: 14.4 kN written as 14439 N
    path = write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, forces))
    with pytest.raises(RecordingError) as info:
        read_recording(path)
    problem = info.value.problem
    assert problem.startswith("line 7 (depth 2.5 mm): the force 14439")
    assert "times the median 14.25 kN of the readings around it" in problem
    assert "times the largest other reading (24.4 kN): one reading in N among readings in kN" in problem
    assert "'force_kN'" in problem and "correct the line or delete it" in problem
    line = error_line(capsys, ["cbr", str(path)])
    assert str(path) in line and "N among readings in kN" in line
    # a header that names no unit: the spike is refused, not taken for a recording in N
    bare = write(tmp_path, csv_text("depth,force", DEPTHS, forces), "bare.csv")
    with pytest.raises(RecordingError, match=r"line 7 \(depth 2\.5\): the force 14439.*N among readings in kN"):
        read_recording(bare)


def test_two_neighbouring_readings_in_newtons_are_refused(tmp_path):
    forces = FORCES.copy()
    forces[5:7] *= 1000.0
    path = write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, forces))
    with pytest.raises(RecordingError, match=r"line 7 \(depth 2\.5 mm\)"):
        read_recording(path)


def test_the_good_recording_gives_its_cbr(tmp_path, capsys):
    data = cbr_json(capsys, write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, FORCES)))
    assert data["cbr_percent"] == pytest.approx(105.06, abs=0.01)


# --- depths in another unit, depths below zero ------------------------------------------------------


def test_depths_in_micrometres_are_refused(tmp_path, capsys):
    path = write(tmp_path, csv_text("depth,force_kN", DEPTHS * 1000.0, FORCES))
    with pytest.raises(RecordingError, match=r"the depths end at 8000\.0 mm \(read as mm, the header names none\), "
                                             r"beyond the 25 mm a CBR test reaches.*"
                                             r"in µm\? divide them by 1000 \(column 'depth'\)"):
        read_recording(path)
    line = error_line(capsys, ["cbr", str(path)])
    assert str(path) in line and "divide them by 1000" in line
    # 0.01 mm dial gauge divisions: 800 at 8 mm
    dial = write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS * 100.0, FORCES), "dial.csv")
    with pytest.raises(RecordingError, match=r"end at 800\.0 mm.*multiply them by 0\.01"):
        read_recording(dial)


def test_millimetres_under_an_inch_header_are_refused(tmp_path):
    path = write(tmp_path, csv_text("depth_in,force_kN", DEPTHS, FORCES))
    with pytest.raises(RecordingError, match=r"end at 8\.0 in = 203\.2 mm \(read as in, from the header 'depth_in'\).*"
                                             r"give --depth-unit mm"):
        read_recording(path)
    assert read_recording(path, depth_unit="mm").depth_mm[-1] == 8.0


def test_a_recording_to_12_7_mm_is_read(tmp_path):
    depths = np.linspace(0.0, 12.7, 51)
    rec = read_recording(write(tmp_path, csv_text("depth_mm,force_kN", depths, 3.0 * depths)))
    assert rec.depth_mm[-1] == pytest.approx(12.7)


def test_depths_below_zero_are_refused(tmp_path, capsys):
    path = write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS - 0.5, FORCES))
    with pytest.raises(RecordingError, match=r"depth -0\.5 mm on line 2 \(column 'depth_mm'\) is below zero.*"
                                             r"zero the depth there \(add 0\.5 to every depth\)"):
        read_recording(path)
    line = error_line(capsys, ["cbr", str(path)])
    assert str(path) in line and "below zero" in line


# --- too few readings ---------------------------------------------------------------------------------


def test_a_two_point_recording_is_refused(tmp_path, capsys):
    path = write(tmp_path, "depth_mm,force_kN\n0,0\n5,31.25\n")
    line = error_line(capsys, ["cbr", str(path)])
    assert line.startswith(f"taichi-cbr: error: {path}: only 2 readings up to 5.0 mm (at 0.0, 5.0 mm)")
    assert "at least 4" in line
    with pytest.raises(ValueError, match=r"only 3 readings up to 5\.0 mm \(at 0\.0, 2\.5, 5\.0 mm\)"):
        compute_cbr([0.0, 2.5, 5.0, 8.0], [0.0, 10.0, 20.0, 30.0])
    with pytest.raises(ValueError, match=r"only 3 readings up to 5\.08 mm"):
        compute_cbr([0.0, 2.54, 5.08], [0.0, 10.0, 20.0], standard="astm-d1883")
    # four readings up to 5 mm give a CBR
    assert compute_cbr([0.0, 1.0, 2.5, 5.0], [0.0, 4.0, 10.0, 20.0]).cbr_2_5_percent == pytest.approx(72.757, rel=1e-4)


# --- cells that are no plain numbers ---------------------------------------------------------------------


def test_a_number_with_an_underscore_is_refused(tmp_path, capsys):
    path = write(tmp_path, "depth_mm,force_kN\n0,0\n0.5,1_000\n1.0,2\n")
    with pytest.raises(RecordingError, match=r"line 3, column 'force_kN': '1_000' is not a plain number .*write 1000$"):
        read_recording(path)
    line = error_line(capsys, ["cbr", str(path)])
    assert str(path) in line and "'1_000'" in line
    depth = write(tmp_path, "depth_mm,force_kN\n0,0\n0_5,1\n", "d.csv")
    with pytest.raises(RecordingError, match=r"line 3, column 'depth_mm': '0_5' is not a plain number"):
        read_recording(depth)
    wide = write(tmp_path, "depth_mm,force_kN\n0,0\n0.5,\uff11\n", "w.csv")  # a full-width digit one
    with pytest.raises(RecordingError, match=r"line 3, column 'force_kN': .* is not a plain number; write it with "
                                             r"the digits 0-9"):
        read_recording(wide)


# --- forces near zero ----------------------------------------------------------------------------------


def test_forces_near_zero_get_a_note_and_no_retest_note(tmp_path, capsys):
    path = write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, 5e-6 * DEPTHS))  # MN read as kN
    data = cbr_json(capsys, path)
    assert any("the largest force is 4e-05 kN, below 0.001 of the 13.74 kN the CBR 100 % standard takes at 2.5 mm"
               in n and "look like another unit (read as kN, from the header 'force_kN'; give --force-unit) or an "
               "empty test" in n for n in data["notes"]), data["notes"]
    assert not any("exceeds" in n for n in data["notes"]), data["notes"]
    r = compute_cbr(DEPTHS, 5e-6 * DEPTHS)
    assert r.cbr_5_0_percent > r.cbr_2_5_percent and not any("exceeds" in n for n in r.notes)
    # an empty test: every force zero
    empty = read_recording(write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, 0.0 * DEPTHS), "empty.csv"))
    assert any("the largest force is 0 kN" in n and "empty test" in n for n in empty.notes)
    # 0.2 kN is a weak specimen, not an empty test
    weak = read_recording(write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, 0.025 * DEPTHS), "weak.csv"))
    assert not any("empty test" in n for n in weak.notes)


def test_the_retest_note_remains_where_the_second_depth_governs(tmp_path, capsys):
    data = cbr_json(capsys, write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, 5.0 * DEPTHS)))
    assert any("CBR at 5.0 mm (121.3 %) exceeds CBR at 2.5 mm (90.9 %)" in n for n in data["notes"])


# --- ordinary recordings are read as before -----------------------------------------------------------------


def test_ordinary_recordings_are_accepted(tmp_path, capsys):
    # a smooth curve in kN every 0.25 mm to 8 mm, with a seating toe
    d = np.arange(0.0, 8.001, 0.25)
    smooth = np.where(d < 1.0, 2.0 * d**2, 2.0 + 4.0 * (d - 1.0) - 0.1 * (d - 1.0) ** 2)
    data = cbr_json(capsys, write(tmp_path, csv_text("depth_mm,force_kN", d, smooth), "smooth.csv"))
    assert data["seating_applied"] and not any("line" in n for n in data["notes"])
    # a genuine load drop of 30 % at 4 mm, recovering after
    drop = smooth.copy()
    drop[d >= 4.0] *= 0.7
    drop[d >= 5.5] = drop[d >= 5.5] / 0.7 * 0.85
    rec = read_recording(write(tmp_path, csv_text("depth_mm,force_kN", d, drop), "drop.csv"))
    np.testing.assert_allclose(rec.force_kN, drop, rtol=1e-5)
    # a sparse start: zeros, then the piston bears
    start = np.concatenate(([0.0, 0.0, 0.0, 0.0], FORCES[4:]))
    read_recording(write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, start), "start.csv"))
    # a curve that rises steeply at its end
    steep = np.concatenate((0.02 * DEPTHS[:-1], [6.0]))
    read_recording(write(tmp_path, csv_text("depth_mm,force_kN", DEPTHS, steep), "steep.csv"))
    # a recording in N under a bare header is still read as N
    bare_n = read_recording(write(tmp_path, csv_text("depth,force", DEPTHS, FORCES * 1000.0), "n.csv"))
    assert bare_n.units["force"] == "N" and bare_n.force_kN[-1] == pytest.approx(FORCES[-1], rel=1e-5)


def test_noisy_virtual_curves_with_zero_readings_are_accepted(tmp_path):
    """A tiny-preset virtual curve: every 0.02 mm, noisy, with runs of zero force between contacts."""
    rng = np.random.default_rng(3)
    d = np.arange(0.0, 8.0001, 0.02)
    for k in range(20):
        f = np.clip(0.3 * d * rng.random() + rng.normal(0.0, 0.1, d.size), 0.0, None) * (rng.random(d.size) > 0.3)
        f[0] = 0.0
        f[rng.integers(1, d.size - 1)] = 0.4  # one reading among zeros is no spike
        rec = read_recording(write(tmp_path, csv_text("depth_mm,force_kN", d, f), f"v{k}.csv"))
        assert rec.depth_mm.size == d.size


def test_a_nearly_empty_virtual_curve_is_read_with_its_note(tmp_path):
    """A virtual test that carried almost no force: a few contacts, one of them sharp; no spike, a note."""
    d = np.arange(0.0, 8.0001, 0.02)
    f = np.zeros(d.size)
    f[100:103] = [0.001, 0.002, 0.001]
    f[200] = 0.01
    rec = read_recording(write(tmp_path, csv_text("depth_mm,force_kN", d, f)))
    assert any("empty test" in n for n in rec.notes)
    # the same contacts with a loaded curve after them: the sharp one is a spike
    f[300:] = 0.3
    f[200] = 10.0
    with pytest.raises(RecordingError, match=r"line 202 \(depth 4\.0 mm\): the force 10\.0 kN is far above "
                                             r"the median 0\.0 kN"):
        read_recording(write(tmp_path, csv_text("depth_mm,force_kN", d, f), "loaded.csv"))


@pytest.mark.parametrize("argv_extra", [[], ["--force-unit", "kN"], ["--force-unit", "N"]])
def test_huge_forces_give_one_error_line_and_no_overflow_warning(tmp_path, capsys, argv_extra):
    path = write(tmp_path, "depth,force\n0,0\n1,1e308\n2.5,1e308\n5,1e308\n")
    line = error_line(capsys, ["cbr", str(path), *argv_extra])
    assert "overflow" not in line and "force" in line
