"""Reading and writing force–depth recordings (depth mm, force kN) as CSV."""

import os

import numpy as np
import pytest

from taichi_cbr.lab.recording import (
    Recording,
    RecordingError,
    average_recordings,
    read_recording,
    write_curve_csv,
)


def write(tmp_path, text, name="rec.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_read_basic_with_comments(tmp_path):
    path = write(
        tmp_path,
        "# specimen: gradation one\n# a comment without a colon\n\n"
        "depth_mm,force_kN\n0.0,0.0\n0.5,1.9\n1.0,4.25\n",
    )
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.depth_mm, [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(rec.force_kN, [0.0, 1.9, 4.25])
    assert rec.path == str(path)
    assert rec.source_columns == ("depth_mm", "force_kN")
    assert rec.comments == {"specimen": "gradation one"}


@pytest.mark.parametrize(
    "header, columns",
    [
        ("DEPTH,Force", ("DEPTH", "Force")),
        ("Penetration_mm,Load_kN", ("Penetration_mm", "Load_kN")),
        ("time_s, penetration_depth_mm , penetration_force_kN", ("penetration_depth_mm", "penetration_force_kN")),
        ("Depth_MM,FORCE_KN", ("Depth_MM", "FORCE_KN")),
    ],
)
def test_column_aliases_case_insensitive(tmp_path, header, columns):
    n = len(header.split(","))
    rows = ["0.0,0.0", "1.0,2.5", "2.0,5.5"] if n == 2 else ["9,0.0,0.0", "9,1.0,2.5", "9,2.0,5.5"]
    rec = read_recording(write(tmp_path, header + "\n" + "\n".join(rows) + "\n"))
    assert rec.source_columns == columns
    np.testing.assert_array_equal(rec.depth_mm, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(rec.force_kN, [0.0, 2.5, 5.5])


def test_semicolon_delimiter_and_bom(tmp_path):
    path = tmp_path / "semi.csv"
    path.write_bytes("\ufeffdepth_mm;force_kN\n0;0\n2.5;7.5\n".encode("utf-8"))
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.depth_mm, [0.0, 2.5])
    np.testing.assert_array_equal(rec.force_kN, [0.0, 7.5])


# --- errors ---------------------------------------------------------------------


def error_of(path):
    with pytest.raises(RecordingError) as info:
        read_recording(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.path == str(path)
    assert str(err).startswith(str(path) + ": ")
    return err.problem


def test_error_missing_file(tmp_path):
    assert error_of(tmp_path / "nope.csv") == "file not found"


def test_error_folder(tmp_path):
    assert "is a folder" in error_of(tmp_path)


def test_error_binary_file(tmp_path):
    path = tmp_path / "rec.xlsx"
    path.write_bytes(b"PK\x03\x04\xff\xfe\x00\x00binary")
    assert "not a text CSV file" in error_of(path)


def test_error_not_csv_single_column(tmp_path):
    problem = error_of(write(tmp_path, "penetration test report\nline two\n"))
    assert "not a CSV file" in problem and "line 1" in problem


def test_error_no_header(tmp_path):
    problem = error_of(write(tmp_path, "# data\n0.0,0.0\n0.5,1.0\n"))
    assert "no header row: line 2 holds numbers" in problem


def test_error_missing_columns(tmp_path):
    problem = error_of(write(tmp_path, "time_s,displacement,force_kN\n0,0,0\n"))
    assert "missing a depth column" in problem
    assert "depth_mm, depth, penetration_mm, penetration_depth_mm" in problem
    assert "found columns: time_s, displacement, force_kN" in problem
    assert "force column" not in problem
    problem = error_of(write(tmp_path, "a,b\n0,0\n"))
    assert "missing a depth column" in problem and "and a force column" in problem
    assert "force_kN, force, load_kN, penetration_force_kN" in problem


def test_error_non_numeric_cell(tmp_path):
    problem = error_of(write(tmp_path, "# c\ndepth_mm,force_kN\n0.0,0.0\n0.5,abc\n"))
    assert problem == "line 4, column 'force_kN': 'abc' is not a number"


def test_error_empty_cell_and_short_row(tmp_path):
    assert "line 3, column 'depth_mm': an empty cell is not a number" in error_of(
        write(tmp_path, "depth_mm,force_kN\n0,0\n,1.0\n")
    )
    assert "line 3 has 1 cells; column 'force_kN' is missing" in error_of(
        write(tmp_path, "depth_mm,force_kN\n0,0\n1.0\n")
    )


def test_error_non_finite_cell(tmp_path):
    assert "line 3, column 'force_kN': 'nan' is not a finite number" in error_of(
        write(tmp_path, "depth_mm,force_kN\n0,0\n1,nan\n")
    )


def test_error_empty_file_and_header_only(tmp_path):
    assert "empty" in error_of(write(tmp_path, ""))
    assert "empty" in error_of(write(tmp_path, "# only comments\n\n"))
    assert "no data rows" in error_of(write(tmp_path, "depth_mm,force_kN\n"))


def test_error_non_monotonic_depth(tmp_path):
    text = "depth_mm,force_kN\n" + "\n".join(
        f"{d},{f}" for d, f in [(0, 0), (0.5, 1), (1.0, 2), (3.5, 7), (3.0, 8)]
    )
    problem = error_of(write(tmp_path, text))
    assert "depth must increase strictly; line 6 has 3.0 mm after 3.5 mm" in problem


def test_error_negative_force(tmp_path):
    problem = error_of(write(tmp_path, "depth_mm,force_kN\n0,0\n0.5,-0.2\n"))
    assert problem == "negative force -0.2 kN on line 3 (column 'force_kN')"


# --- writing ------------------------------------------------------------------


def test_round_trip_with_comments(tmp_path):
    depth = np.linspace(0.0, 8.0, 161)
    force = 0.1 + 3.0 * depth + 0.123456789 * np.sin(depth)
    path = tmp_path / "curve.csv"
    comments = {"package": "taichi_cbr 0.1.0", "ball_kn_N_per_m": 1.1e7, "standard": "GB/T 50123-2019"}
    write_curve_csv(path, depth, force, header_comments=comments)
    text = path.read_text()
    assert text.startswith("# package: taichi_cbr 0.1.0\n# ball_kn_N_per_m: 11000000.0\n")
    assert "\ndepth_mm,force_kN\n" in text
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.depth_mm, depth)  # exact: repr round-trips
    np.testing.assert_array_equal(rec.force_kN, force)
    assert rec.comments == {
        "package": "taichi_cbr 0.1.0",
        "ball_kn_N_per_m": "11000000.0",
        "standard": "GB/T 50123-2019",
    }
    assert rec.source_columns == ("depth_mm", "force_kN")


def test_write_is_atomic_and_overwrites(tmp_path):
    path = tmp_path / "curve.csv"
    write_curve_csv(path, [0.0, 1.0], [0.0, 2.0])
    write_curve_csv(path, [0.0, 1.0, 2.0], [0.0, 3.0, 6.0], {"run": 2})
    assert sorted(os.listdir(tmp_path)) == ["curve.csv"]  # no temporary files left
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.force_kN, [0.0, 3.0, 6.0])
    assert rec.comments == {"run": "2"}


def test_write_rejects_bad_curve_and_comments(tmp_path):
    path = tmp_path / "curve.csv"
    with pytest.raises(ValueError, match="must increase strictly"):
        write_curve_csv(path, [0.0, 2.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="line breaks"):
        write_curve_csv(path, [0.0, 1.0], [0.0, 1.0], {"note": "two\nlines"})
    with pytest.raises(ValueError, match="without ':'"):
        write_curve_csv(path, [0.0, 1.0], [0.0, 1.0], {"a:b": 1})
    assert not path.exists()
    assert os.listdir(tmp_path) == []


# --- averaging ------------------------------------------------------------------


def make_recording(depth, force, name):
    return Recording(np.asarray(depth, float), np.asarray(force, float), name, ("depth_mm", "force_kN"))


def test_average_two_recordings_default_grid():
    r1 = make_recording([0.0, 1.0, 2.0, 3.0], [0.0, 2.0, 4.0, 6.0], "a")  # 2 kN/mm to 3 mm
    r2 = make_recording(np.arange(0.0, 2.51, 0.5), 3.0 * np.arange(0.0, 2.51, 0.5), "b")  # 3 kN/mm
    depth, mean, std = average_recordings([r1, r2])
    np.testing.assert_allclose(depth, [0.0, 1.0, 2.0])  # r1 depths inside 0..2.5 mm
    np.testing.assert_allclose(mean, [0.0, 2.5, 5.0])
    np.testing.assert_allclose(std, [0.0, np.sqrt(0.5), np.sqrt(2.0)])  # sample std, ddof=1


def test_average_on_given_grid_and_errors():
    r1 = make_recording([0.0, 1.0, 2.0, 3.0], [0.0, 2.0, 4.0, 6.0], "a")
    r2 = make_recording([0.0, 2.5], [0.0, 7.5], "b")
    depth, mean, std = average_recordings([r1, r2], depth_grid_mm=[0.5, 1.5])
    np.testing.assert_allclose(depth, [0.5, 1.5])
    np.testing.assert_allclose(mean, [1.25, 3.75])
    np.testing.assert_allclose(std, [0.25 * np.sqrt(2.0), 0.75 * np.sqrt(2.0)])
    depth, mean, std = average_recordings([r1])
    np.testing.assert_allclose(mean, [0.0, 2.0, 4.0, 6.0])
    np.testing.assert_allclose(std, 0.0)
    with pytest.raises(ValueError, match="outside the range 0–2.5 mm"):
        average_recordings([r1, r2], depth_grid_mm=[0.0, 3.0])
    with pytest.raises(ValueError, match="at least one recording"):
        average_recordings([])
    r3 = make_recording([5.0, 6.0], [1.0, 2.0], "c")
    with pytest.raises(ValueError, match="no common depth range"):
        average_recordings([r1, r3])
