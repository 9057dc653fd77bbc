"""Executors (local process pool, Dask cluster, in-process) and resumable sweeps."""

import json
import math

import numpy as np
import pytest

from taichi_cbr.cli import main
from taichi_cbr.studies.executor import (DASK_ADDRESS_ENV, DaskExecutor, ExecutorError, LocalPoolExecutor, SerialExecutor,
                                 get_executor)
from taichi_cbr.lab.gradation import named_specimen
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig
from taichi_cbr.studies.sweep import build_grid, form_specimen_task, penetrate_task, run_sweep, task_key

SPEC = named_specimen("single-9.5", porosity=0.61)


@pytest.fixture(scope="module")
def checkpoint():
    """One tiny formed specimen (Table 3 stiffness), as checkpoint bytes to ship to workers."""
    return form_specimen_task(SPEC, "tiny", MicroParameters(), 1)["checkpoint"]


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def _tasks(checkpoint):
    # 50 mm/s: these tests compare executors, not physics (the quasi-static default costs ~25x the steps)
    pen = PenetrationConfig(speed_m_s=0.05)
    return [(checkpoint, SPEC, "tiny", MicroParameters(ball_stiffness_N_per_m=k), pen) for k in (1e5, 4e5)]


def _run_all(executor, tasks):
    futures = [executor.submit(penetrate_task, *t) for t in tasks]
    done = list(executor.as_completed(futures))
    assert sorted(map(id, done)) == sorted(map(id, futures))
    return [f.result() for f in futures]


def test_dask_cluster_gives_the_same_results_as_the_local_pool(checkpoint, dask_cluster):
    tasks = _tasks(checkpoint)
    with LocalPoolExecutor(2) as pool:
        assert pool.n_workers == 2
        local = _run_all(pool, tasks)
    with DaskExecutor(dask_cluster) as dask:
        assert dask.n_workers == 2
        assert "dask cluster at tcp://" in dask.describe()
        remote = _run_all(dask, tasks)
    for a, b in zip(local, remote):
        # the engine is deterministic given the specimen and the parameters (one thread per task)
        assert np.array_equal(a["depth_mm"], b["depth_mm"])
        assert np.array_equal(a["force_kN"], b["force_kN"])
        assert a["forces_kN"] == b["forces_kN"]
    # the two stiffnesses give different curves (the tasks did use their parameters)
    assert local[0]["force_kN"] != local[1]["force_kN"]
    assert dask_cluster.status == "running"  # a client passed in is left open


def test_scheduler_address_from_the_environment_selects_dask(dask_cluster, monkeypatch):
    monkeypatch.setenv(DASK_ADDRESS_ENV, dask_cluster.scheduler.address)
    ex = get_executor()
    try:
        assert isinstance(ex, DaskExecutor)
        assert ex.map(math.sqrt, [4.0, 9.0]) == [2.0, 3.0]
        with pytest.raises(ValueError, match="math domain error"):
            ex.submit(math.sqrt, -1.0).result()
    finally:
        ex.close()
    monkeypatch.delenv(DASK_ADDRESS_ENV)
    assert isinstance(get_executor(), LocalPoolExecutor)
    assert isinstance(get_executor(workers=0), SerialExecutor)


def test_unreachable_scheduler_is_a_clear_error():
    pytest.importorskip("distributed")
    with pytest.raises(ExecutorError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        DaskExecutor("tcp://127.0.0.1:9", timeout_s=1.0)


def test_executor_arguments_are_checked():
    with pytest.raises(ValueError, match="max_workers"):
        LocalPoolExecutor(0)
    with pytest.raises(ValueError, match="threads_per_task"):
        SerialExecutor(threads_per_task=0)


# --------------------------------------------------------------------------- sweeps and resume
CALLS = []


def fake_task(task):
    """Stands in for a simulation: records the call; 'interrupt' = the process is killed there."""
    CALLS.append(task["seed"])
    if task.get("ball_friction") == 0.9 and task["seed"] == 3:
        raise RuntimeError("this task fails")
    if INTERRUPT_AT and len(CALLS) == INTERRUPT_AT:
        raise KeyboardInterrupt
    n = task["seed"]
    return {"depth_mm": [0.0, 4.0, 8.0], "force_kN": [0.0, n * 0.5, n * 1.0], "forces_kN": {"2.5": n, "5": n, "8": n},
            "cbr": {"cbr_percent": 10.0 * n}, "penetration": {"inertial_number": 1e-5, "wall_time_s": 0.1},
            "forming": {"n_balls": 100, "porosity": 0.6, "wall_time_s": 0.2}}


INTERRUPT_AT = None


def test_sweep_resumes_after_an_interruption_without_rerunning_finished_tasks(tmp_path):
    global INTERRUPT_AT
    tasks = build_grid({"seed": [1, 2, 3, 4]}, {"specimen": "single-9.5", "preset": "tiny"})
    assert len({task_key(t) for t in tasks}) == 4
    CALLS.clear()
    INTERRUPT_AT = 3
    try:
        with pytest.raises(KeyboardInterrupt):
            run_sweep(tasks, tmp_path, SerialExecutor(), progress=False, task_fn=fake_task)
    finally:
        INTERRUPT_AT = None
    finished = sorted(p.name for p in (tmp_path / "tasks").glob("*.json"))
    assert len(finished) == 2 and CALLS == [1, 2, 3]  # killed while running the third task
    lines = []
    result = run_sweep(tasks, tmp_path, SerialExecutor(), progress=lines.append, task_fn=fake_task)
    assert CALLS == [1, 2, 3, 3, 4]  # only the two unfinished tasks ran again
    assert (result.executed, result.from_disk, result.failed) == (2, 2, 0)
    assert lines[-1] == "sweep: 4/4 tasks done (2 from disk)"
    assert [r["status"] for r in result.rows] == ["ok"] * 4
    assert [r["cbr_percent"] for r in result.rows] == [10.0, 20.0, 30.0, 40.0]
    again = run_sweep(tasks, tmp_path, SerialExecutor(), progress=False, task_fn=fake_task)
    assert again.executed == 0 and again.from_disk == 4 and CALLS == [1, 2, 3, 3, 4]
    text = result.table_path.read_text().splitlines()
    assert text[0].startswith("# taichi_cbr") and text[1].startswith("specimen,preset,porosity,seed,ball_stiffness")
    assert len(text) == 6


def test_failed_sweep_task_is_recorded_and_run_again_next_time(tmp_path):
    CALLS.clear()
    tasks = build_grid({"seed": [2, 3], "ball_friction": [0.9]}, {"preset": "tiny"})
    res = run_sweep(tasks, tmp_path, SerialExecutor(), progress=False, task_fn=fake_task)
    assert res.failed == 1 and [r["status"] for r in res.rows] == ["ok", "failed"]
    assert "RuntimeError: this task fails" in res.rows[1]["error"]
    rec = json.loads((tmp_path / "tasks" / f"{task_key(tasks[1])}.json").read_text())
    assert rec["status"] == "failed" and rec["task"]["seed"] == 3
    res = run_sweep(tasks, tmp_path, SerialExecutor(), progress=False, task_fn=fake_task)
    assert CALLS == [2, 3, 3] and res.executed == 1 and res.from_disk == 1


def test_sweep_grid_is_checked():
    with pytest.raises(ValueError, match="unknown sweep parameter.*stifness"):
        build_grid({"stifness": [1e7]})
    with pytest.raises(ValueError, match="has no values"):
        build_grid({"seed": []})
    assert task_key({"ball_stiffness": 2e7, "seed": 1}) == task_key({"ball_stiffness": 20000000, "seed": 1})


def test_cli_sweep_runs_a_real_tiny_task_and_resumes(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--specimen", "single-9.5", "--preset", "tiny", "--porosity", "0.55", "--stiffness", "1e5",
            "--seeds", "1", "--workers", "0", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "1 tasks (1 run, 0 from disk, 0 failed)" in capsys.readouterr().out
    rows = (out / "sweep.csv").read_text().splitlines()
    header, row = rows[1].split(","), rows[2].split(",")
    values = dict(zip(header, row))
    assert values["status"] == "ok" and float(values["ball_stiffness"]) == 1e5
    assert float(values["force_8_kN"]) > 0 and int(values["n_balls"]) > 100
    assert main(argv) == 0
    assert "1 tasks (0 run, 1 from disk, 0 failed)" in capsys.readouterr().out


def test_forming_task_keeps_the_specimen_and_forming_values_and_takes_form_with():
    from taichi_cbr.studies.sweep import SWEEP_AXES, forming_task_of

    task = {**SWEEP_AXES, "specimen": "gradation-one", "seed": 3, "porosity": 0.41, "forming_friction": 0.0,
            "contact_model": "rolling", "rolling_friction": 0.2, "ball_stiffness": 2e6, "speed_mm_s": 10.0}
    assert forming_task_of(task) is None
    forming = forming_task_of({**task, "form_with": {"contact_model": "linear"}})
    assert forming == {**SWEEP_AXES, "specimen": "gradation-one", "seed": 3, "porosity": 0.41,
                       "forming_friction": 0.0, "contact_model": "linear"}
    # tasks that differ only in penetration values share the forming task
    other = forming_task_of({**task, "rolling_friction": 0.4, "form_with": {"contact_model": "linear"}})
    assert task_key(other) == task_key(forming)


def test_linearity_r2_of_straight_and_bent_curves():
    from taichi_cbr.studies.sweep import linearity_r2

    d = np.linspace(0, 8, 81)
    assert linearity_r2(d, 3 * d + 1) == pytest.approx(1.0)
    assert linearity_r2(d, np.sin(d * np.pi / 9)) < 0.5  # rises, then falls
    assert linearity_r2(d, np.ones_like(d)) is None


def test_sweep_forms_a_shared_specimen_once_and_penetrates_it_with_each_contact_model(tmp_path):
    base = {"specimen": "single-9.5", "preset": "tiny", "porosity": 0.61, "speed_mm_s": 50.0,
            "form_with": {"contact_model": "linear"}}
    linear, = build_grid({"contact_model": ["linear"]}, base)
    rolling, = build_grid({"contact_model": ["rolling"], "rolling_friction": [0.3]}, base)
    tasks = [linear, rolling]  # rows with other columns (rolling_friction) in one table
    lines = []
    res = run_sweep(tasks, tmp_path, SerialExecutor(), progress=lines.append)
    assert res.failed == 0 and res.executed == 2
    assert len(list((tmp_path / "store" / "specimens").glob("*.npz"))) == 1
    assert any("1 shared specimens (0 on disk, 1 to form)" in line for line in lines)
    linear, rolling = res.rows
    assert linear["porosity_formed"] == rolling["porosity_formed"] and linear["n_balls"] == rolling["n_balls"]
    assert linear["form_with"] == "contact_model=linear"
    assert linear["force_5_kN"] != rolling["force_5_kN"] and rolling["force_5_kN"] > 0
    assert rolling["static_fraction"] is not None and rolling["linearity_r2"] is not None
    header = (tmp_path / "sweep.csv").read_text().splitlines()[1].split(",")
    assert "rolling_friction" in header and "form_with" in header
    again = run_sweep(tasks, tmp_path, SerialExecutor(), progress=False)
    assert again.executed == 0 and again.from_disk == 2
