"""The run store (studies/run_store.py): keys, the ledger, atomic files, recorded failures, and one
store shared by a sweep, a diagnosis and a calibration."""

import json
import os

import numpy as np
import pytest

from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.lab.specimen import FormingError, get_protocol
from taichi_cbr.studies import run_store, tasks
from taichi_cbr.studies.executor import SerialExecutor
from taichi_cbr.studies.run_store import RESULTS_VERSION, Forming, Run, RunStore

SPEC = named_specimen("single-9.5", porosity=0.61)
PEN = PenetrationConfig(speed_m_s=0.05)  # the suite's tiny runs: 50 mm/s
KEY_AB = "2f77a207b300f59c"


def quiet(_line):
    pass


def a_forming(seed=1, **params):
    return Forming(SPEC, get_protocol("tiny"), MicroParameters(**params), seed)


def test_keys_are_stable_and_name_every_input_and_the_results_version(monkeypatch):
    f = a_forming()
    assert f.key == a_forming().key and len(f.key) == 16
    assert f.key == Forming(named_specimen("single-9.5", porosity=0.61), get_protocol("tiny"), MicroParameters(), 1).key
    assert len({f.key, a_forming(seed=2).key, a_forming(ball_friction=0.4).key,
                Forming(named_specimen("single-9.5", porosity=0.6), get_protocol("tiny"), MicroParameters(), 1).key,
                Forming(SPEC, get_protocol("fast"), MicroParameters(), 1).key}) == 5
    run = Run(f, MicroParameters(ball_stiffness_N_per_m=2e6), PEN)
    assert run.key == Run(a_forming(), MicroParameters(ball_stiffness_N_per_m=2e6), PEN).key
    assert len({run.key, Run(f, MicroParameters(), PEN).key, Run(f, run.params, PenetrationConfig()).key,
                Run(f, run.params, PEN, in_one_task=True).key, Run(a_forming(seed=2), run.params, PEN).key}) == 5
    assert f.inputs()["results_version"] == RESULTS_VERSION == run.inputs()["results_version"]
    # a key written down here: a change of the key function shows (it would orphan every stored result)
    assert run_store.input_key({"b": [2.0, "x"], "a": 1}) == run_store.input_key({"a": 1, "b": [2.0, "x"]}) == KEY_AB
    before = (f.key, run.key)
    monkeypatch.setattr(run_store, "RESULTS_VERSION", RESULTS_VERSION + 1)
    assert f.key != before[0] and run.key != before[1]  # a new results version: nothing stored is read again


def fake_forming(spec, protocol, params, seed):
    return {"checkpoint": f"seed {seed}".encode(), "forming": {}, "wall_s": 2.0}


def fake_penetration(checkpoint, spec, protocol, params, penetration=None, crushing=None):
    n = int(checkpoint.decode().split()[1])
    return {"depth_mm": [0.0, 8.0], "force_kN": [0.0, float(n)], "wall_s": 3.0}


def test_runs_are_files_read_back_and_every_step_is_in_the_ledger(tmp_path, monkeypatch):
    monkeypatch.setattr(tasks, "form_specimen_task", fake_forming)
    monkeypatch.setattr(tasks, "penetrate_task", fake_penetration)
    jobs = [("a", Run(a_forming(seed=s), MicroParameters(), PEN)) for s in (1, 2)]
    res = RunStore(tmp_path, SerialExecutor(), quiet, "test").run(jobs, longest_first=False)
    assert [r["force_kN"][-1] for r in res] == [1.0, 2.0]
    specimens = sorted(p.name for p in (tmp_path / "specimens").iterdir())
    assert specimens == sorted(f"{r.forming.key}.npz" for _l, r in jobs)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == sorted(f"{r.key}.json" for _l, r in jobs)
    again = RunStore(tmp_path, SerialExecutor(), quiet, "test")
    assert again.run(jobs, longest_first=False) == res
    assert again.counts["simulations_from_disk"] == 2 and again.counts["simulations_run"] == 0
    ledger = [json.loads(line) for line in (tmp_path / "ledger.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["from_disk"], e["worker_s"]) for e in ledger] == [
        ("forming", False, 2.0), ("forming", False, 2.0), ("run", False, 3.0), ("run", False, 3.0),
        ("run", True, 0.0), ("run", True, 0.0)]
    from taichi_cbr import __version__

    assert all(e["study"] == "test" and e["label"] == "a" and e["failure"] is None
               and e["package_version"] == __version__ and "CPU" in e["made_with"] for e in ledger)
    run = json.loads(next((tmp_path / "runs").iterdir()).read_text())
    assert run["inputs"]["results_version"] == RESULTS_VERSION and "CPU" in run["made_with"]
    # every file whole: no temporary file left beside them
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".") or p.suffix == ".tmp"]


def test_files_are_written_atomically(tmp_path, monkeypatch):
    """A write that fails half-way leaves no file under the run's name (the next study runs it again)."""
    monkeypatch.setattr(tasks, "form_specimen_task", fake_forming)
    monkeypatch.setattr(tasks, "penetrate_task", fake_penetration)
    renames = []
    real_replace = os.replace

    def failing_replace(src, dst):
        renames.append((str(src), str(dst)))
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    store = RunStore(tmp_path, SerialExecutor(), quiet, "test")
    with pytest.raises(OSError, match="disk full"):
        store.run([("a", Run(a_forming(), MicroParameters(), PEN))])
    monkeypatch.setattr(os, "replace", real_replace)
    assert renames and all(os.path.basename(src) != os.path.basename(dst) for src, dst in renames)
    assert not list((tmp_path / "specimens").glob("*.npz"))


def test_a_forming_failure_is_recorded_and_not_formed_again(tmp_path, monkeypatch):
    tried = []

    def cannot_form(spec, protocol, params, seed):
        tried.append(seed)
        raise FormingError("layer 2: porosity out of reach")

    monkeypatch.setattr(tasks, "form_specimen_task", cannot_form)
    run = Run(a_forming(), MicroParameters(), PEN)
    for _attempt in range(2):
        store = RunStore(tmp_path, SerialExecutor(), quiet, "test")
        res, = store.run([("x", run)])
        assert isinstance(res, FormingError) and "layer 2" in str(res)
    assert tried == [1]
    assert (tmp_path / "specimens" / f"{run.forming.key}.failed.json").exists()
    ledger = [json.loads(line) for line in (tmp_path / "ledger.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["from_disk"]) for e in ledger] == [("forming", False), ("forming", True)]
    assert all("layer 2" in e["failure"] for e in ledger)


def test_a_specimen_formed_by_a_sweep_is_found_by_a_diagnosis_and_a_calibration(tmp_path):
    """One store, three studies, the tiny preset: the sweep forms the baseline specimen (form_with),
    the diagnosis' runs and the calibration's reused specimen are read from it, not formed again."""
    from taichi_cbr.studies.calibration import _Runner
    from taichi_cbr.studies.candidates import BaseSetup, RunSetup
    from taichi_cbr.studies.diagnosis_runs import Runs
    from taichi_cbr.studies.lab_curve import LabCurve
    from taichi_cbr.studies.sweep import build_grid, run_sweep

    store = tmp_path / "store"
    task, = build_grid({"contact_model": ["linear"]},
                       {"specimen": "single-9.5", "preset": "tiny", "porosity": 0.61, "speed_mm_s": 50.0,
                        "form_with": {"contact_model": "linear"}})
    res = run_sweep([task], tmp_path / "sweep", SerialExecutor(), progress=False, store_dir=store)
    assert res.failed == 0 and len(list((store / "specimens").glob("*.npz"))) == 1
    sweep_curve = res.records[0]["result"]["force_kN"]

    protocol, params = get_protocol("tiny"), MicroParameters(contact_model="linear")
    runs = Runs(BaseSetup(SPEC, protocol, params, PEN), SerialExecutor(), store, quiet)
    out = runs.run([("baseline", RunSetup(SPEC, protocol, params, PEN, None, True), 1)])
    assert runs.counts["specimens_formed"] == 0 and runs.counts["specimens_from_disk"] == 0
    assert runs.counts["simulations_from_disk"] == 1 and out[("baseline", 1)]["force_kN"] == sweep_curve

    d = np.arange(0, 8.01, 0.5)
    lab = LabCurve(d, d, np.zeros_like(d), (d >= 1) & (d <= 8), ("lab.csv",))
    runner = _Runner(lab, SPEC, protocol, params, [1], SerialExecutor(), store, PEN, 0.5, "max",
                     params.ball_stiffness_N_per_m, quiet)
    trial, = runner.evaluate([{"ball_stiffness": 2e6}], "coarse", "ball_stiffness", True)
    assert runner.counts["specimens_formed"] == 0 and runner.counts["specimens_from_disk"] == 1
    assert runner.counts["simulations_run"] == 1 and len(list((store / "specimens").glob("*.npz"))) == 1
    studies = {json.loads(line)["study"] for line in (store / "ledger.jsonl").read_text().splitlines()}
    assert studies == {"sweep", "diagnose", "calibrate"}


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="Forming: seed must be an integer, got 1.5"):
        a_forming(seed=1.5)
    with pytest.raises(ValueError, match="Run: forming must be a Forming"):
        Run("specimen", MicroParameters(), PEN)
    assert a_forming(seed=np.int64(3)).seed == 3 and type(a_forming(seed=np.int64(3)).seed) is int
