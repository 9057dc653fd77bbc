"""A run owns its folder: manifest first, another configuration's outputs moved aside, temporary
files cleaned, a file of another run reported by its reader (no simulation here)."""

import json
import warnings

import pytest

from conftest import make_snapshot
from taichi_cbr.io.checkpoint import load_checkpoint, save_checkpoint
from taichi_cbr.lab.recording import read_recording, write_curve_csv
from taichi_cbr.io.run_folder import MANIFEST, OutDirError, check_out_dir, claim_run_folder, read_manifest


def test_same_configuration_resumes_another_is_moved_aside(tmp_path):
    out = tmp_path / "run"
    first = claim_run_folder(out, {"seed": 1})
    assert not first.resumed and first.attempt == 1
    manifest = read_manifest(out)
    assert manifest["run_id"] == first.run_id and manifest["configuration"] == {"seed": 1}
    for name in ("forming_layer1.npz", "curve.csv", "result.json"):
        (out / name).write_text(name)
    (out / "my_notes.txt").write_text("mine")
    again = claim_run_folder(out, {"seed": 1})
    assert again.resumed and again.run_id == first.run_id and again.attempt == 2
    assert (out / "forming_layer1.npz").exists() and again.moved_aside is None
    other = claim_run_folder(out, {"seed": 2})
    assert other.run_id != first.run_id and not other.resumed
    aside = out / "superseded" / first.run_id
    assert other.moved_aside == aside
    assert sorted(p.name for p in aside.iterdir()) == ["curve.csv", "forming_layer1.npz", MANIFEST, "result.json"]
    assert (aside / "result.json").read_text() == "result.json"  # moved, not lost
    assert not (out / "result.json").exists() and not (out / "forming_layer1.npz").exists()
    assert (out / "my_notes.txt").read_text() == "mine"  # not a run output: left alone
    assert read_manifest(out)["superseded"] == f"superseded/{first.run_id}"
    assert any("moved to" in n for n in other.notes())


def test_folder_without_manifest_is_moved_aside_and_temporaries_removed(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "result.json").write_text("{}")
    (out / ".curve.csv.ab12cd34.tmp").write_text("half")
    (out / "specimen.npz.zz99yy88.tmp").write_text("half")
    (out / "curve.png.q1w2e3r4.png").write_text("half")
    (out / "data.ab12cd34.tmp").write_text("not ours")
    claim = claim_run_folder(out, {"seed": 1})
    assert sorted(claim.removed_temporary) == [".curve.csv.ab12cd34.tmp", "curve.png.q1w2e3r4.png",
                                               "specimen.npz.zz99yy88.tmp"]
    assert (out / "data.ab12cd34.tmp").exists()
    assert claim.moved_aside.parent.name == "superseded" and claim.moved_aside.name.startswith("unknown-")
    assert (claim.moved_aside / "result.json").exists()


def test_out_dir_that_is_a_file_or_unwritable(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(OutDirError, match="is a file, not a folder: give a folder"):
        check_out_dir(f)
    with pytest.raises(OutDirError, match="cannot create the folder"):
        check_out_dir(f / "below")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        import os

        if os.access(ro, os.W_OK):  # root writes anywhere: the check cannot fail here
            pytest.skip("running as root")
        with pytest.raises(OutDirError, match="not writable"):
            check_out_dir(ro)
    finally:
        ro.chmod(0o755)


def test_readers_report_a_file_of_another_run(tmp_path):
    out = tmp_path / "run"
    claim = claim_run_folder(out, {"seed": 1})
    snap = make_snapshot()
    save_checkpoint(out / "specimen.npz", snap, {"run_id": claim.run_id})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_checkpoint(out / "specimen.npz")  # its own run: silent
    save_checkpoint(out / "specimen.npz", snap, {"run_id": "another"})
    with pytest.warns(UserWarning, match="belongs to run another.*mixes two runs"):
        load_checkpoint(out / "specimen.npz")
    write_curve_csv(out / "curve.csv", [0.0, 2.5, 5.0], [0.0, 1.0, 2.0], {"run_id": claim.run_id})
    assert not any("mixes" in n for n in read_recording(out / "curve.csv").notes)
    write_curve_csv(out / "curve.csv", [0.0, 2.5, 5.0], [0.0, 1.0, 2.0], {"run_id": "another"})
    assert any("mixes two runs" in n for n in read_recording(out / "curve.csv").notes)
    json.loads((out / MANIFEST).read_text())
