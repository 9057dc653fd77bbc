"""Protocol segments after the CBR push (hold, unload, reload, push on): their description and
its errors, the run on a tiny specimen (physics inequalities with margins), the curve CSV with
its new columns, and a lab recording with a segment column read by ``taichi-cbr cbr``."""

import json

import numpy as np
import pytest

from taichi_cbr.cli import main
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.lab.recording import read_recording, write_curve_csv
from taichi_cbr.lab.segments import (Segment, check_sequence, infer_kinds, measures_of, parse_segment,
                                     segment_measures)

from conftest import cli_error_line


# --------------------------------------------------------------------------- description

def test_the_cli_spelling_gives_the_fields_with_their_units():
    assert parse_segment("hold:0.05s") == Segment("hold", time_s=0.05)
    assert parse_segment("hold:20ms") == Segment("hold", time_s=0.02)
    assert parse_segment("unload") == Segment("unload")
    assert parse_segment("unload:0.1kN") == Segment("unload", force_kN=0.1)
    assert parse_segment("unload:100N:5mm/s") == Segment("unload", force_kN=0.1, speed_mm_s=5.0)
    assert parse_segment("reload") == Segment("reload")
    assert parse_segment("reload:10mm") == Segment("reload", depth_mm=10.0)
    assert parse_segment("push:10mm:20mm/s") == Segment("push", depth_mm=10.0, speed_mm_s=20.0)
    assert parse_segment("push:10mm:20mm/s").label == "push:10mm:20mm/s"


@pytest.mark.parametrize("text, message", [
    ("wiggle", "the kind must be one of push, hold, unload, reload"),
    ("hold", "a hold segment needs time_s"),
    ("hold:5mm:0.05s", "a hold segment takes time_s, not depth_mm"),
    ("hold:2s", r"time_s must be in \(0, 1\] s, got 2.0"),
    ("hold:0s", r"time_s must be in \(0, 1\] s"),
    ("push", "a push segment needs depth_mm"),
    ("push:30mm", r"depth_mm must be in \(0, 25\] mm, got 30.0"),
    ("push:10", "'10' needs a unit"),
    ("push:10mm:0mm/s", r"speed_mm_s must be in \(0, 1000\] mm/s"),
    ("push:10mm:12mm", "depth_mm is given twice"),
    ("unload:-1kN", r"force_kN must be in \[0, 1000\] kN, got -1.0"),
    ("reload:0.1s", "a reload segment takes depth_mm and speed_mm_s, not time_s"),
    ("push:xmm", "'x' is not a number"),
])
def test_a_bad_segment_is_refused_naming_the_field_and_its_range(text, message):
    with pytest.raises(ValueError, match=message):
        parse_segment(text)


def test_the_sequence_is_checked_in_order_after_the_push():
    ok = (Segment("hold", time_s=0.01), Segment("unload"), Segment("reload", depth_mm=9.0), Segment("push", depth_mm=10.0))
    assert PenetrationConfig(segments=ok).segments == ok
    assert PenetrationConfig(segments=[{"kind": "hold", "time_s": 0.01}]).segments == (Segment("hold", time_s=0.01),)
    for segments, message in (
            ([Segment("reload")], r"segment 1 \(reload\): a reload follows an unload"),
            ([Segment("unload"), Segment("unload")], r"segment 2 \(unload\): the piston is unloaded already"),
            ([Segment("push", depth_mm=6.0)], "deeper than the 8 mm the piston is at"),
            ([Segment("unload"), Segment("push", depth_mm=9.0)], "the piston is unloaded; reload it first"),
            ([Segment("unload"), Segment("reload", depth_mm=7.0)], "at least the 8 mm the unload started from")):
        with pytest.raises(ValueError, match=message):
            PenetrationConfig(segments=segments)
    assert check_sequence([], 8.0) == ()


def test_bad_segments_on_the_command_line_are_one_error_line(capsys, tmp_path):
    line = cli_error_line(capsys, ["run", "--preset", "tiny", "--segment", "hold:2s", "--no-snapshots"])
    assert "--segment 'hold:2s': hold segment: time_s must be in (0, 1] s" in line
    line = cli_error_line(capsys, ["run", "--preset", "tiny", "--segment", "reload", "--no-snapshots"])
    assert "--segment segment 1 (reload): a reload follows an unload" in line
    # a segment's own speed meets the run's limits before anything runs (tiny: at most 10 x 6 mm/s)
    line = cli_error_line(capsys, ["run", "--preset", "tiny", "--specimen", "single-9.5", "--porosity", "0.55",
                                   "--segment", "push:10mm:999mm/s", "--no-snapshots", "--out", str(tmp_path)])
    assert "--segment push:10mm:999mm/s: 999 mm/s is beyond the fastest piston speed of this run" in line


# --------------------------------------------------------------------------- measures (pure)

def test_segment_measures_of_a_made_up_cycle():
    hold = segment_measures("hold", np.full(20, 8.0), np.linspace(10.0, 8.0, 20), np.linspace(0, 0.01, 20))
    assert hold["force_kept_percent"] == pytest.approx(np.mean(np.linspace(10.0, 8.0, 20)[-2:]) / 10.0 * 100)
    assert hold["duration_s"] == pytest.approx(0.01)
    unload = segment_measures("unload", np.linspace(8.0, 7.5, 11), np.linspace(8.0, 0.0, 11))
    assert unload["rebound_mm"] == pytest.approx(0.5)
    d = np.linspace(7.5, 8.0, 26)
    reload = segment_measures("reload", d, 16.0 * (d - 7.5), unload=(8.0, 8.0))
    assert reload["stiffness_kN_per_mm"] == pytest.approx(16.0)
    assert reload["force_ratio"] == pytest.approx(np.mean(16.0 * (d[d >= 7.95] - 7.5)) / 8.0)
    kinds = infer_kinds(["0"] * 3 + ["1"] * 3 + ["2"] * 3 + ["3"] * 3,
                        [0, 1, 2, 2, 2, 2, 2, 1.8, 1.6, 1.6, 1.8, 2.1])
    assert kinds == ["push", "hold", "unload", "reload"]
    assert infer_kinds(["a", "a", "b", "b"], [0, 1, 1, 2]) == ["push", "push"]
    rows = [(np.array([0.0, 8.0]), np.array([0.0, 8.0]), None), (np.linspace(8.0, 7.5, 11), np.linspace(8.0, 0.0, 11), None),
            (d, 16.0 * (d - 7.5), None)]
    m = measures_of(["push", "unload", "reload"], rows)
    assert [x["segment"] for x in m] == [1, 2] and m[1]["force_ratio"] == pytest.approx(reload["force_ratio"])


# --------------------------------------------------------------------------- recordings

def _lab_rows():
    push = np.arange(0.0, 8.01, 0.5)
    rows = [(d, 2.0 * d, "0") for d in push]
    rows += [(8.0, f, "1") for f in (15.0, 14.2, 13.9, 13.8)]  # hold
    rows += [(d, f, "2") for d, f in ((8.0, 13.8), (7.8, 9.0), (7.6, 4.0), (7.5, 0.0))]  # unload
    rows += [(round(d, 2), round(30.0 * (d - 7.55), 6), "3") for d in np.arange(7.55, 8.001, 0.05)]  # reload
    return rows


def test_a_lab_recording_with_a_segment_column_is_read_as_its_push_and_its_segments(tmp_path):
    path = tmp_path / "lab.csv"
    path.write_text("depth_mm,force_kN,segment\n" + "".join(f"{d},{f},{s}\n" for d, f, s in _lab_rows()))
    rec = read_recording(path)
    assert rec.depth_mm[-1] == 8.0 and len(rec.depth_mm) == 17 and rec.first_label == "0"
    assert [s.kind for s in rec.segments] == ["hold", "unload", "reload"]
    assert [s.label for s in rec.segments] == ["1", "2", "3"]
    assert any("3 segment(s) after the first push" in n for n in rec.notes)
    # a segment column that goes back to an earlier segment is refused with the line
    bad = tmp_path / "bad.csv"
    bad.write_text("depth_mm,force_kN,segment\n0,0,0\n1,2,0\n1,1,1\n2,3,0\n")
    with pytest.raises(ValueError, match="line 5: segment '0' again after segment '1'"):
        read_recording(bad)
    # without a segment column, a falling depth is still an error
    plain = tmp_path / "plain.csv"
    plain.write_text("depth_mm,force_kN\n" + "".join(f"{d},{f}\n" for d, f, _ in _lab_rows()))
    with pytest.raises(ValueError, match="depth must increase strictly"):
        read_recording(plain)


def test_cbr_of_a_recording_with_segments_is_the_first_push_and_reports_the_others(tmp_path, capsys):
    path = tmp_path / "lab.csv"
    path.write_text("depth_mm,force_kN,segment\n" + "".join(f"{d},{f},{s}\n" for d, f, s in _lab_rows()))
    plain = tmp_path / "push.csv"
    write_curve_csv(plain, np.arange(0.0, 8.01, 0.5), 2.0 * np.arange(0.0, 8.01, 0.5))
    assert main(["cbr", str(plain), "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert main(["cbr", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cbr_percent"] == pytest.approx(alone["cbr_percent"], rel=1e-12)  # the segments change nothing
    hold, unload, reload = out["segments"]
    assert hold["kind"] == "hold" and hold["force_kept_percent"] == pytest.approx(13.8 / 15.0 * 100)
    assert unload["rebound_mm"] == pytest.approx(0.5)
    assert reload["stiffness_kN_per_mm"] == pytest.approx(30.0, rel=1e-6)
    assert reload["force_ratio"] == pytest.approx((12.0 + 13.5) / 2 / 13.8, rel=1e-6)
    assert main(["cbr", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "after the first push (segment 0, the CBR's)" in printed and "elastic rebound 0.500 mm" in printed


# --------------------------------------------------------------------------- the run (tiny specimen)

@pytest.fixture(scope="module")
def cycled():
    """A tiny single-9.5 specimen pushed to 5 mm at 50 mm/s, then held 10 ms, unloaded to 1 kN,
    reloaded to where the unload started, unloaded until contact is lost and reloaded to 5.5 mm."""
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.penetration import run_penetration
    from taichi_cbr.lab.specimen import form_specimen

    sim, res = form_specimen(named_specimen("single-9.5", porosity=0.55), "tiny", seed=1, progress=False)
    segments = tuple(parse_segment(t) for t in ("hold:0.01s", "unload:1kN", "reload", "unload", "reload:5.5mm"))
    cfg = PenetrationConfig(scale=0.5, speed_m_s=0.05, max_depth_mm=5.0, hold_time_s=0.0, segments=segments)
    pen = run_penetration(sim, cfg, mould_radius_m=res.mould_radius_m,
                          wall_params=dict(kn=1e10, ks=1e10, friction=0.7), progress=False)
    return pen


def test_a_hold_relaxes_with_the_piston_still(cycled):
    pen = cycled
    hold = pen.segments[0]
    assert hold["kind"] == "hold" and hold["segment"] == 1
    rows = slice(hold["first_row"], hold["first_row"] + hold["rows"])
    assert np.all(pen.table["depth_mm"][rows] == pen.depth_mm[-1])  # the piston does not move
    assert hold["duration_s"] == pytest.approx(0.01, rel=0.01)
    moving = float(np.mean(pen.force_kN[pen.depth_mm >= pen.depth_mm[-1] - 0.1]))
    assert moving > 0.5  # a loaded piston
    assert hold["held_force_kN"] <= 1.05 * moving  # no more force at rest than while moving
    assert hold["force_kept_percent"] <= 105.0


def test_unload_reaches_its_force_and_reload_returns_to_the_curve(cycled):
    pen = cycled
    _, partial, back, unload, reload = pen.segments
    force = pen.table["force_kN"]
    rows = slice(partial["first_row"], partial["first_row"] + partial["rows"])
    assert partial["kind"] == "unload" and np.min(force[rows]) <= 1.0  # it got to 1 kN
    assert partial["to_force_kN"] <= 1.5 and partial["rebound_mm"] > 0
    assert partial["rebound_mm"] < 5.0  # the piston rose, but not out of the specimen
    assert not partial["notes"]
    # the reload to the depth the unload began at: stiffer than the first push, and back on its force level
    assert back["to_depth_mm"] == pytest.approx(partial["from_depth_mm"], abs=0.01)
    assert 0.4 <= back["force_ratio"] <= 1.6, back
    assert back["stiffness_kN_per_mm"] > 0
    # unloaded until contact is lost: no force left, then reloaded further on
    assert unload["to_force_kN"] <= 1e-9 and unload["rebound_mm"] > partial["rebound_mm"] * 0.5
    assert reload["to_depth_mm"] == pytest.approx(5.5, abs=0.01) and reload["to_force_kN"] > 0.5


def test_the_record_carries_segment_heave_and_base_force(cycled):
    pen = cycled
    t = pen.table
    n = len(t["depth_mm"])
    for name in ("segment", "surcharge_heave_mm", "base_force_kN", "time_s"):
        assert len(t[name]) == n and np.all(np.isfinite(t[name])), name
    assert list(np.unique(t["segment"])) == [0, 1, 2, 3, 4, 5] and np.all(np.diff(t["segment"]) >= 0)
    assert np.all(np.diff(t["time_s"]) > 0)
    assert np.all(t["base_force_kN"] > 0)  # the balls rest on the base
    push = t["segment"] == 0
    assert np.all(np.abs(t["surcharge_heave_mm"]) < 5.0)
    assert abs(t["surcharge_heave_mm"][push][0]) < 0.05  # zero at the first contact
    # the piston's load reaches the base: more on it in the last millimetre than in the first
    d = t["depth_mm"][push]
    base = t["base_force_kN"][push]
    assert base[d > 4.0].mean() > base[d < 1.0].mean()
    assert all(w.get("segment") for w in pen.surcharge_check["windows"][-5:])  # a surcharge window per segment


def test_the_curve_csv_keeps_its_columns_and_adds_the_segments(cycled, tmp_path):
    from taichi_cbr.lab.penetration import CURVE_COLUMNS, binned_curve, curve_table

    pen = cycled
    curve = curve_table(pen)
    d, f = binned_curve(pen.depth_mm, pen.force_kN, 0.02)
    first = curve["segment"] == 0
    assert np.array_equal(curve["depth_mm"][first], d) and np.array_equal(curve["force_kN"][first], f)
    path = tmp_path / "curve.csv"
    write_curve_csv(path, curve["depth_mm"], curve["force_kN"],
                    columns={k: v for k, v in curve.items() if k not in ("depth_mm", "force_kN")})
    header = next(line for line in path.read_text().splitlines() if not line.startswith("#"))
    assert header.split(",") == ["depth_mm", "force_kN", *CURVE_COLUMNS]
    rec = read_recording(path)
    assert np.array_equal(rec.depth_mm, d) and np.array_equal(rec.force_kN, f)
    assert [s.kind for s in rec.segments] == ["hold", "unload", "reload", "unload", "reload"]  # from the depths
    m = measures_of(["push"] + [s.kind for s in rec.segments], rec.segment_rows())
    assert m[1]["rebound_mm"] == pytest.approx(pen.segments[1]["rebound_mm"], abs=0.01)


def test_diagnose_says_it_fits_the_monotonic_push_only(tmp_path):
    from taichi_cbr.studies.lab_curve import load_lab_curve
    from taichi_cbr.studies.diagnosis import _segment_notes

    path = tmp_path / "lab.csv"
    path.write_text("depth_mm,force_kN,segment\n" + "".join(f"{d},{f},{s}\n" for d, f, s in _lab_rows()))
    lab = load_lab_curve(path, (0.5, 8.0), require_positive=False)
    assert lab.depth_mm[-1] == 8.0 and np.all(np.diff(lab.depth_mm) > 0)  # the push, not the cycle
    (note,) = _segment_notes([path])
    assert "the monotonic push only (segment 0, 17 rows)" in note and "(hold, unload, reload) are not fitted" in note
    plain = tmp_path / "push.csv"
    write_curve_csv(plain, lab.depth_mm, lab.force_kN)
    assert _segment_notes([plain]) == []


def test_a_run_with_segments_writes_them_beside_the_curve(tmp_path):
    """run_virtual_cbr end to end (tiny, 5 mm at 50 mm/s, a short hold, unload, reload): curve.csv
    keeps depth_mm,force_kN first and its push is the CBR's curve; result.json and the summary
    carry the segments; the recording reads back with them."""
    from taichi_cbr.lab.cbr import compute_cbr
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.virtual_test import run_virtual_cbr, summary_lines

    segments = tuple(parse_segment(t) for t in ("hold:5ms", "unload", "reload"))
    cfg = PenetrationConfig(speed_m_s=0.05, max_depth_mm=5.0, hold_time_s=0.002, segments=segments)
    outcome = run_virtual_cbr(named_specimen("single-9.5", porosity=0.55), preset="tiny", seed=1, out_dir=tmp_path / "run",
                              penetration=cfg, snapshots=False, progress=False)
    text = (tmp_path / "run" / "curve.csv").read_text()
    assert "# segments: 0=push:5mm 1=hold:0.005s 2=unload 3=reload" in text
    rec = read_recording(tmp_path / "run" / "curve.csv")
    assert [s.kind for s in rec.segments] == ["hold", "unload", "reload"]
    assert outcome.result["cbr"]["cbr_percent"] == pytest.approx(compute_cbr(rec.depth_mm, rec.force_kN).cbr_percent,
                                                                  rel=1e-9)
    assert [s["label"] for s in outcome.result["penetration"]["segments"]] == ["hold:0.005s", "unload", "reload"]
    lines = "\n".join(summary_lines(outcome))
    assert "segment 2 unload:" in lines and "elastic rebound" in lines and "reload stiffness" in lines
    saved = json.loads((tmp_path / "run" / "result.json").read_text())
    assert saved["penetration"]["segments"][1]["rebound_mm"] > 0
