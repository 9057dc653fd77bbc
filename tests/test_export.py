"""Exports for ParaView and pandas (taichi_cbr.io.export) on one tiny run, plus synthetic checks.

One tiny CLI run with ``--export vtk`` (forming + penetration, ~10 s) is shared by the
module; its specimen checkpoint is penetrated once more directly with an exporter that
keeps the engine snapshots it wrote, so the files can be compared with them.
"""

import json
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import pyvista as pv

from taichi_cbr import __version__

from taichi_cbr.lab import walls
from taichi_cbr.io.checkpoint import load_checkpoint
from taichi_cbr.cli import main
from taichi_cbr.engine.simulation import Simulation
from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.io.export import (
    BALL_COLUMNS,
    STEP_COLUMNS,
    Exporter,
    ObserverList,
    wall_contacts,
)
from taichi_cbr.lab.penetration import PenetrationConfig, run_penetration

pd = pytest.importorskip("pandas")  # in the dev extra

INTERVAL_S = 0.02  # frames of the direct penetration: about every 1 mm at 50 mm/s
# These tests check the written files, not quasi-static physics: 50 mm/s (the quasi-static default
# is 2 mm/s on the tiny preset, ~25 times the steps and frames).
SPEED_MM_S = 50


class Spy:
    """Wraps an exporter and keeps the snapshot of every frame it wrote."""

    def __init__(self, exporter):
        self.exporter = exporter
        self.snaps = []

    def observe(self, stage, sim_time_s, snapshot_fn, caption="", movie=None, **kw):
        got = []

        def fn():
            got.append(snapshot_fn())
            return got[-1]

        used = self.exporter.observe(stage, sim_time_s, fn, caption, movie, **kw)
        assert used == bool(got)
        if used:
            self.snaps.append(got[0])
            # a stopped run: the collection lists exactly the frames so far, every file complete
            pvd = self.exporter.vtk_dir / "penetration.pvd"
            listed = ET.parse(pvd).getroot()[0].findall("DataSet")
            assert len({d.get("timestep") for d in listed}) == len(self.snaps)
            assert all((pvd.parent / d.get("file")).stat().st_size > 0 for d in listed)
        return used


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    # These tests need any formed specimen that carries the indenter, not a particular one:
    # porosity 0.55 (at the tiny default 0.61 the loose top of some seeds' specimens gives way
    # under the indenter); should forming refuse a seed, the next is tried.
    for seed in ("1", "2", "3"):
        out = tmp_path_factory.mktemp(f"export_run_seed{seed}")
        rc = main(["run", "--specimen", "single-9.5", "--preset", "tiny", "--seed", seed, "--porosity", "0.55",
                   "--speed", str(SPEED_MM_S), "--out", str(out), "--quiet", "--no-snapshots", "--export", "vtk", "--snapshot-interval", "0.05"])
        if rc == 0:
            return out
    pytest.fail("no tiny single-9.5 specimen formed with seeds 1-3 at porosity 0.55")


@pytest.fixture(scope="module")
def direct(cli_run, tmp_path_factory):
    """Penetration of the CLI run's specimen with a spied exporter: (exporter, snapshots, result, reference)."""
    snap, meta = load_checkpoint(cli_run / "specimen.npz")
    sim = Simulation.from_snapshot(snap, facet_capacity=len(snap["facet_body"]) + 600)
    exporter = Exporter(tmp_path_factory.mktemp("export_direct"), INTERVAL_S, metadata={"seed": meta["seed"]})
    reference = sim.positions().copy()
    exporter.set_reference(reference)
    spy = Spy(exporter)
    pen = run_penetration(sim, PenetrationConfig(speed_m_s=SPEED_MM_S * 1e-3, scale=meta["protocol"]["diameter_scale"]),
                          mould_radius_m=meta["forming"]["mould_radius_m"],
                          wall_params=dict(kn=1e10, ks=1e10, friction=0.7), observer=spy, progress=False)
    exporter.write_steps(pen.table)
    exporter.write_balls(sim.snapshot())
    exporter.finish()
    return exporter, spy.snaps, pen, reference


# --------------------------------------------------------------------------- the run's files


def test_pvd_time_series_holds_every_frame_and_matches_the_engine_snapshots(direct):
    exporter, snaps, pen, reference = direct
    assert len(snaps) >= 8  # surcharge, start of penetration, then every 20 ms of 160 ms
    reader = pv.get_reader(exporter.vtk_dir / "penetration_balls.pvd")
    assert reader.number_time_points == len(snaps)
    assert reader.time_values == pytest.approx([s["time"] for s in snaps], abs=0, rel=1e-15)
    assert isinstance(pv.read(exporter.vtk_dir / "penetration.pvd"), pv.MultiBlock)
    probe = 17  # one ball, by stable id
    for k, snap in enumerate(snaps):
        reader.set_active_time_point(k)
        balls = reader.read()[0]
        assert balls.n_points == len(snap["ball_radius"])
        np.testing.assert_array_equal(balls["radius"], snap["ball_radius"])
        np.testing.assert_array_equal(balls["size_class"], snap["ball_class"])
        np.testing.assert_array_equal(balls.points[probe], snap["ball_position"][probe])
        np.testing.assert_array_equal(balls["velocity"][probe], snap["ball_velocity"][probe])
        np.testing.assert_allclose(balls["displacement"], snap["ball_position"] - reference, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(balls["contact_force"], snap["ball_contact_force_magnitude"])
        assert balls.field_data["package_version"][0] == __version__
        assert float(balls.field_data["time_s"][0]) == snap["time"]
    # the combined collection: balls, contacts and one part per wall body at every time
    combined = ET.parse(exporter.vtk_dir / "penetration.pvd").getroot()[0].findall("DataSet")
    last = [d.get("name") for d in combined if float(d.get("timestep")) == snaps[-1]["time"]]
    assert last == ["balls", "contacts", "base", "mould", "surcharge", "indenter"]
    assert not [f for f in os.listdir(exporter.vtk_dir / "penetration") if f.startswith(".")]  # no temp files


def test_contact_lines_carry_the_indenter_force(direct):
    """The vertical sum of the ball-indenter lines is the recorded indenter force, within 1 %.

    The lines carry the forces the engine computed in the step that ended at the frame's time
    (the snapshot's wall contact forces), so they match the per-step record's row of that time.
    """
    exporter, snaps, pen, _ = direct
    times, force_N = pen.table["time_s"], pen.table["force_kN"] * 1e3
    reader = pv.get_reader(exporter.vtk_dir / "penetration_contacts.pvd")
    checked = 0
    for k, snap in enumerate(snaps):
        if "indenter" not in snap["body_roles"]:
            continue
        row = int(np.argmin(np.abs(times - snap["time"])))  # the step that ended at the frame's time
        if row >= len(times) or force_N[row] < 1.0:  # the last frame, or no load on the indenter
            continue
        reader.set_active_time_point(k)
        lines = reader.read()[0]
        on_indenter = lines["body"] == snap["body_roles"].index("indenter")
        assert np.all(lines["kind"][on_indenter] == 1)
        fz_on_indenter = -float(np.sum(lines["force"][on_indenter, 2]))  # the lines carry the force on the ball
        assert fz_on_indenter == pytest.approx(force_N[row], rel=0.01)
        # the ball pairs are the snapshot's own table
        pairs = lines["kind"] == 0
        np.testing.assert_array_equal(np.column_stack([lines["ball_i"][pairs], lines["ball_j"][pairs]]),
                                      snap["contact_pairs"])
        np.testing.assert_array_equal(lines["normal_force"][pairs], snap["contact_normal_force"])
        # each line joins the two ball centres
        cells = lines.lines.reshape(-1, 3)[:, 1:]
        np.testing.assert_array_equal(lines.points[cells[pairs, 1]], snap["ball_position"][snap["contact_pairs"][:, 1]])
        checked += 1
    assert checked >= 2


def test_step_table_round_trips_through_pandas(direct):
    exporter, _, pen, _ = direct
    df = pd.read_csv(exporter.out_dir / "steps.csv")
    assert list(df.columns) == [c for c in STEP_COLUMNS if c != "crushed_balls"]  # no crushing here
    assert len(pen.depth_mm) == pen.steps  # the curve: one row per penetration step
    hold = df.iloc[pen.steps:]  # then the hold, indenter still at the last depth
    dt = float(np.mean(np.diff(df["time_s"])))
    assert abs(len(hold) - PenetrationConfig().hold_time_s / dt) < 1  # 10 ms of steps
    assert (hold["depth_mm"] == pen.depth_mm[-1]).all() and (np.diff(hold["time_s"]) > 0).all()
    assert pen.held_force_kN == pytest.approx(hold["force_kN"].iloc[-max(len(hold) // 10, 1):].mean(), rel=1e-12)
    for col in df.columns:
        np.testing.assert_allclose(df[col].to_numpy(), pen.table[col], rtol=0, atol=0, equal_nan=True)
    assert df["depth_mm"].iloc[-1] == pytest.approx(8.0, abs=0.01)
    assert set(df["servo_held"].unique()) <= {0, 1}
    diag = df["kinetic_energy_J"].notna()
    every = PenetrationConfig().diagnostics_interval_steps
    assert diag.sum() == pen.steps // every >= 1  # after every diagnostics_interval_steps steps
    assert all((np.flatnonzero(diag.to_numpy()) + 1) % every == 0)
    assert (df.loc[diag, "contact_count"] > 100).all() and (df.loc[diag, "kinetic_energy_J"] >= 0).all()
    assert np.isfinite(df["surcharge_stress_kPa"]).all() and np.isfinite(df["servo_velocity_mm_s"]).all()


def test_final_ball_tables_csv_and_npz(direct):
    exporter, _, _, reference = direct
    df = pd.read_csv(exporter.out_dir / "balls_final.csv")
    assert list(df.columns) == list(BALL_COLUMNS)
    with np.load(exporter.out_dir / "balls_final.npz") as npz:
        for col in BALL_COLUMNS:
            np.testing.assert_array_equal(df[col].to_numpy(), npz[col])
        meta = json.loads(str(npz["metadata_json"]))
        np.testing.assert_allclose(np.column_stack([npz["dx_m"], npz["dy_m"], npz["dz_m"]]),
                                   np.column_stack([npz["x_m"], npz["y_m"], npz["z_m"]]) - reference, atol=1e-15)
    assert meta["package_version"] == __version__
    assert df["id"].tolist() == list(range(len(reference)))


def test_cli_run_export_writes_series_tables_and_metadata(cli_run):
    info = json.loads((cli_run / "export.json").read_text())
    assert info["package_version"] == __version__ and info["format"] == "taichi_cbr.export/1"
    assert info["metadata"]["parameters"]["micro"]["ball_friction"] == 0.5 and info["metadata"]["preset"] == "tiny"
    result = json.loads((cli_run / "result.json").read_text())
    assert result["files"]["penetration_pvd"].endswith("vtk/penetration.pvd")
    steps = pd.read_csv(cli_run / "steps.csv")
    assert list(steps.columns) == [c for c in STEP_COLUMNS if c != "crushed_balls"]  # no crushing here
    pen = pv.get_reader(cli_run / "vtk" / "penetration.pvd")
    frames = [f for f in info["frames"] if f["movie"] == "penetration"]
    # surcharge, start, every 50 ms of the 160 ms penetration, and the end at 8 mm
    assert pen.number_time_points == len(frames) >= 5
    assert pen.time_values[-1] == steps["time_s"].iloc[-1]
    assert np.all(np.diff(pen.time_values) > 0)
    forming = pv.get_reader(cli_run / "vtk" / "forming_balls.pvd")
    counts = []
    for k in range(forming.number_time_points):
        forming.set_active_time_point(k)
        counts.append(forming.read()[0].n_points)
    assert counts[0] > 0 and counts[-1] == result["forming"]["n_balls"] and counts == sorted(counts)


def test_cli_export_checkpoint(cli_run, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert main(["export", str(cli_run / "specimen.npz"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "checkpoint.pvd" in printed
    snap, meta = load_checkpoint(cli_run / "specimen.npz")
    reader = pv.get_reader(out / "vtk" / "checkpoint.pvd")
    assert reader.number_time_points == 1
    blocks = reader.read()
    np.testing.assert_array_equal(blocks[0].points, snap["ball_position"])
    assert blocks[1].n_cells >= len(snap["contact_pairs"])
    df = pd.read_csv(out / "balls_checkpoint.csv")
    assert len(df) == len(snap["ball_radius"]) and (df["displacement_m"] == 0).all()
    info = json.loads((out / "export_checkpoint.json").read_text())
    assert info["metadata"]["seed"] == meta["seed"] and info["package_version"] == __version__
    assert main(["export", str(tmp_path / "missing.npz"), "--out", str(out)]) == 2
    assert "no such checkpoint" in capsys.readouterr().err


# --------------------------------------------------------------------------- synthetic


def test_wall_contacts_are_the_engine_forces_of_a_ball_on_the_floor():
    """A ball settled on a floor: the exported wall contact is the engine's, at the floor, m g up."""
    sim = Simulation(EngineConfig(local_damping=0.7), ball_capacity=4)
    sim.add_wall_body("base", walls.flat_base(0.1, 0.0), kn=1e8, ks=1e8)
    sim.add_balls([[0.01, 0.0, 0.0101], [0.05, 0.05, 0.03]], 0.01, kn=1e6, ks=1e6)
    sim.set_timestep(1e-5)
    sim.run(20000)
    snap = sim.snapshot()
    w = wall_contacts(snap)
    assert w["ball"].tolist() == [0, 1] and w["body"].tolist() == [0, 0]
    np.testing.assert_allclose(w["point"][:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(w["point"][0, :2], snap["ball_position"][0, :2], atol=1e-9)
    weight = snap["ball_mass"] * 9.81
    np.testing.assert_allclose(w["normal_force"][:, 2], weight, rtol=1e-3)
    np.testing.assert_allclose(w["normal_force"][:, :2], 0.0, atol=1e-9 * weight.max())
    # the body force is minus the sum over its contacts
    np.testing.assert_allclose(snap["body_force"][0], -(w["normal_force"] + w["shear_force"]).sum(axis=0),
                               rtol=1e-12)


def test_observer_list_takes_one_snapshot_for_all_observers():
    calls = []

    class Obs:
        def __init__(self):
            self.seen = []

        def observe(self, stage, t, fn, caption="", movie=None):
            self.seen.append(fn())
            return True

    a, b = Obs(), Obs()
    assert ObserverList(a, None, b).observe("s", 0.0, lambda: calls.append(1) or {"x": 1}, "c", movie="m")
    assert len(calls) == 1 and a.seen[0] is b.seen[0]
