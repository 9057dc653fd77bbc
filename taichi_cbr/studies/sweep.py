"""Parameter sweeps: a grid of virtual CBR tests run as independent tasks, one CSV table.

Each point of the grid (specimen x porosity x seed x micro-parameters x speed) is one
independent simulation task (form the specimen, surcharge, penetrate to 8 mm), submitted
through an :class:`~taichi_cbr.studies.executor.Executor`: a local process pool by default, a Dask
cluster with ``scheduler="tcp://host:8786"`` (or ``$DASK_SCHEDULER_ADDRESS``).

Outputs in ``out_dir``:

* ``tasks/<key>.json`` - one file per finished task, written atomically when it finishes:
  the task's parameters, its result (forces, CBR, curve binned every 0.02 mm, times) or the
  error it raised. ``key`` is a hash of the task's parameters.
* ``sweep.csv`` - one row per task in grid order (parameters, status, CBR, forces at
  2.5 / 5 / 8 mm, and the error against a recording when one is given), rewritten from the
  task files at the end.

The simulations go through the run store (:mod:`taichi_cbr.studies.run_store`, ``store_dir``,
default ``out_dir/store``): a task whose simulation is there (run by this sweep, another sweep, a
calibration or a diagnosis with the same inputs and store) is read, not run.

Shared specimens: a task with a ``form_with`` entry (a dict of task values, e.g.
``{"contact_model": "linear"}``) forms its specimen with those micro-parameters instead of its
own and penetrates it with its own (:func:`forming_task_of`). Tasks whose forming parts are the
same share one formed specimen of the store: a sweep over penetration parameters (contact
model, rolling friction, ball stiffness, speed) forms each specimen once, and a diagnosis or
calibration pointed at the same store finds it.

Resume: a sweep that is killed (or interrupted) keeps every task file written so far; run
the same sweep again into the same folder and the finished tasks are read back instead of
run (tasks that *failed* are run again). :func:`run_sweep` reports how many tasks it ran
and how many it found on disk.

The task functions (``sweep_task`` here, the others in :mod:`taichi_cbr.studies.tasks`) are
module-level so that every executor can ship them to its workers; they return plain Python
data (lists, dicts, bytes).
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.io.files import publish
from taichi_cbr.core.declarations import declarations, short_name
from taichi_cbr.lab.params import DEFAULT_CONTACT_MODEL, MicroParameters
from taichi_cbr.io.files import write_json as write_json_atomic
from taichi_cbr.io.provenance import provenance_line
from taichi_cbr.studies.run_store import Forming, Run, RunStore
from taichi_cbr.studies.tasks import (  # noqa: F401  (re-exported)
    checkpoint_from_bytes,
    checkpoint_to_bytes,
    form_specimen_task,
    penetrate_task,
    virtual_test_task,
)

__all__ = [
    "SWEEP_AXES",
    "SweepResult",
    "build_grid",
    "task_key",
    "run_sweep",
    "sweep_task",
    "form_specimen_task",
    "penetrate_task",
    "virtual_test_task",
    "checkpoint_to_bytes",
    "checkpoint_from_bytes",
]

_MICRO = declarations(MicroParameters)

#: Parameters a sweep task takes (name -> default). ``porosity`` None = the specimen's default
#: for the preset; ``ball_stiffness`` None = paper Table 3 per class.
SWEEP_AXES = {
    "specimen": "single-9.5",
    "preset": "fast",
    "porosity": None,
    "seed": 1,
    # the micro-parameters' defaults, by their names without the unit (their declarations')
    **{short_name(name, _MICRO[name]): MicroParameters.__dataclass_fields__[name].default
       for name in ("ball_stiffness_N_per_m", "ball_friction", "wall_stiffness_N_per_m", "wall_friction")},
    "speed_mm_s": None,  # None = the quasi-static default (PenetrationConfig.speed_m_s)
    "contact_model": DEFAULT_CONTACT_MODEL,
}
# besides these, any name of the parameter registry (taichi_cbr.lab.registry) is a sweep parameter

RESULT_COLUMNS = ("status", "cbr_percent", "cbr_2_5_percent", "cbr_5_0_percent", "force_2_5_kN", "force_5_kN",
                  "force_8_kN", "static_fraction", "linearity_r2", "n_balls", "porosity_formed",
                  "coordination_formed", "inertial_number", "forming_wall_s", "penetration_wall_s", "error")

#: the task entry that names the micro-parameters a task's specimen is formed with (see forming_task_of)
FORM_WITH = "form_with"
#: task entries that describe the specimen and its forming (kept in a forming task)
FORMING_AXES = ("specimen", "preset", "porosity", "seed")


def task_inputs(task: dict):
    """(spec, protocol, params, seed, penetration, crushing) of a sweep task dict (see :data:`SWEEP_AXES`; the
    registry's forming options give the preset's protocol with them)."""
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity

    t = {**SWEEP_AXES, **task}
    porosity = t["porosity"] if t["porosity"] is not None else default_porosity(t["specimen"], t["preset"])
    spec = named_specimen(t["specimen"], porosity=porosity)
    from taichi_cbr.lab import registry

    params = MicroParameters(ball_stiffness_N_per_m=t["ball_stiffness"], ball_friction=t["ball_friction"],
                             wall_stiffness_N_per_m=t["wall_stiffness"], wall_friction=t["wall_friction"])
    swept = {k: v for k, v in t.items() if k not in SWEEP_AXES or k == "contact_model"}
    params = registry.micro_parameters(swept, params)
    protocol = registry.forming_protocol(swept, t["preset"])
    pen = PenetrationConfig(speed_m_s=None if t["speed_mm_s"] is None else float(t["speed_mm_s"]) * 1e-3)
    crushing = registry.crushing_config(swept, seed=int(t["seed"]))
    return spec, protocol, params, int(t["seed"]), pen, crushing


def sweep_task(task: dict) -> dict:
    """One sweep point: a whole virtual test described by a task dict (see :data:`SWEEP_AXES`)."""
    return virtual_test_task(*task_inputs(task))


def forming_task_of(task: dict) -> dict | None:
    """The task that forms the specimen of ``task`` when it has a ``form_with`` entry, else None.

    It keeps the specimen, preset, porosity, seed and forming-group values of ``task`` and takes
    its micro-parameters (ball and wall values, contact model and its parameters) from
    ``form_with`` alone, the defaults of :data:`SWEEP_AXES` for the others.
    """
    from taichi_cbr.lab import registry

    over = task.get(FORM_WITH)
    if not over:
        return None
    if not isinstance(over, dict):
        raise ValueError(f"{FORM_WITH} must be a dict of task values, got {over!r}")
    known = registry.entries()
    kept = {k: v for k, v in task.items()
            if k in FORMING_AXES or (k in known and known[k].group == "forming")}
    return {**SWEEP_AXES, **kept, **over}


def linearity_r2(depth_mm, force_kN, from_mm: float = 1.0, to_mm: float = 8.0) -> float | None:
    """Coefficient of determination of a straight line fitted to force against depth over
    [from_mm, to_mm] [-] (1 = linear; the paper calls its curves "basically linear")."""
    d = np.asarray(depth_mm, dtype=float)
    f = np.asarray(force_kN, dtype=float)
    sel = (d >= from_mm) & (d <= to_mm)
    if sel.sum() < 3 or np.ptp(f[sel]) == 0:
        return None
    slope, intercept = np.polyfit(d[sel], f[sel], 1)
    residual = f[sel] - (slope * d[sel] + intercept)
    return float(1.0 - np.sum(residual**2) / np.sum((f[sel] - f[sel].mean()) ** 2))


# ----------------------------------------------------------------------------- grid and keys
def build_grid(axes: dict, base: dict | None = None) -> list[dict]:
    """Every combination of ``axes`` (name -> list of values) over ``base``; names from SWEEP_AXES.

    The order is that of :func:`itertools.product` over the axes in the order given.
    """
    from taichi_cbr.lab import registry

    known = set(registry.entries())
    unknown = [k for k in list(axes) + list(base or {}) if k not in SWEEP_AXES and k not in known and k != FORM_WITH]
    if unknown:
        raise ValueError(f"unknown sweep parameter(s) {', '.join(unknown)}; known: {', '.join(SWEEP_AXES)} "
                         f"and the registry's ('taichi-cbr parameters')")
    lists = {}
    for name, values in axes.items():
        values = list(values) if isinstance(values, (list, tuple)) else [values]
        if not values:
            raise ValueError(f"sweep parameter {name!r} has no values")
        lists[name] = values
    tasks = []
    for combo in itertools.product(*lists.values()):
        t = dict(SWEEP_AXES)
        t.update(base or {})
        t.update(dict(zip(lists, combo)))
        tasks.append(t)
    return tasks


def _canonical(obj):
    if isinstance(obj, float):
        return repr(obj)
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    return obj


def task_key(task: dict) -> str:
    """Stable 16-hex-digit key of a task's parameters (numbers compared by value: 2e7 == 20000000.0)."""
    norm = {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "seed" else v)
            for k, v in task.items()}
    text = json.dumps(_canonical(norm), sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def read_task_file(path: Path) -> dict | None:
    """A task file's content, or None when it is missing or unreadable (then the task reruns)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and "task" in data else None


# ----------------------------------------------------------------------------- sweep
@dataclass
class SweepResult:
    out_dir: Path
    table_path: Path
    rows: list[dict]
    executed: int
    from_disk: int
    failed: int
    wall_s: float
    records: list[dict] = field(default_factory=list, repr=False)


def _row(task: dict, record: dict | None, lab=None, window_mm: float = 0.5) -> dict:
    row = {k: task.get(k) for k in SWEEP_AXES}
    row.update({k: v for k, v in task.items() if k not in SWEEP_AXES and k != FORM_WITH})  # registry parameters
    if task.get(FORM_WITH):
        row[FORM_WITH] = " ".join(f"{k}={v}" for k, v in sorted(task[FORM_WITH].items()))
    row.update({c: None for c in RESULT_COLUMNS})
    if lab is not None:
        row.update(max_error_percent=None, mean_error_percent=None, bias_percent=None)
    if record is None:
        row["status"] = "missing"
        return row
    row["status"] = record.get("status")
    if record.get("status") != "ok":
        row["error"] = record.get("error")
        return row
    r = record["result"]
    cbr = r.get("cbr") or {}
    row.update(cbr_percent=cbr.get("cbr_percent"), cbr_2_5_percent=cbr.get("cbr_2_5_percent"),
               cbr_5_0_percent=cbr.get("cbr_5_0_percent"), force_2_5_kN=r["forces_kN"]["2.5"],
               force_5_kN=r["forces_kN"]["5"], force_8_kN=r["forces_kN"]["8"], n_balls=r["forming"]["n_balls"],
               static_fraction=r["penetration"].get("static_fraction"),
               linearity_r2=linearity_r2(r["depth_mm"], r["force_kN"]),
               porosity_formed=r["forming"]["porosity"], coordination_formed=r["forming"].get("coordination_number"),
               inertial_number=r["penetration"]["inertial_number"],
               forming_wall_s=r["forming"]["wall_time_s"], penetration_wall_s=r["penetration"]["wall_time_s"],
               error=cbr.get("error"))
    if lab is not None:
        from taichi_cbr.studies.lab_curve import curve_error

        err = curve_error(lab, np.asarray(r["depth_mm"]), np.asarray(r["force_kN"]), window_mm)
        row.update(max_error_percent=err.max_percent, mean_error_percent=err.mean_percent,
                   bias_percent=err.bias_percent)
    return row


def _write_table(path: Path, rows: list[dict]) -> None:
    columns = list(SWEEP_AXES) + list(RESULT_COLUMNS)
    if rows:  # every row's columns, in first-seen order (rows of other contact models add theirs)
        columns = list(dict.fromkeys(k for row in rows for k in row))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w", newline="") as fh:
        fh.write(f"# taichi_cbr {__version__} sweep: one row per task; task files in tasks/; made with "
                 f"{provenance_line().replace(',', ';')}\n")
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if row.get(k) is None else (repr(row[k]) if isinstance(row[k], float) else row[k]))
                        for k in columns})
    publish(tmp, path)


def _default_progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run_sweep(tasks: list[dict], out_dir, executor=None, *, recording=None, window_mm: float = 0.5,
              progress: Callable[[str], None] | bool | None = True, task_fn: Callable = sweep_task,
              store_dir=None) -> SweepResult:
    """Run every task not already finished in ``out_dir/tasks`` and write ``out_dir/sweep.csv``.

    ``executor``: an :class:`~taichi_cbr.studies.executor.Executor` (default: a local process pool,
    closed at the end). ``recording``: a :class:`~taichi_cbr.studies.lab_curve.LabCurve` (or a
    recording path / list of paths) to rank the results by their error against it (columns
    max/mean/bias error; progress shows the best so far). ``progress``: True (lines on stderr),
    False, or a callable taking one line. ``task_fn``: the function run per task instead of the
    store's simulation (tests; ``form_with`` tasks always go through the store).
    ``store_dir``: the run store (default ``out_dir/store``; studies that share it share their
    specimens and simulations).
    A task that raises is recorded as failed (and rerun next time); an interruption
    (KeyboardInterrupt, a killed process) leaves the finished task files in place.
    """
    from taichi_cbr.studies.executor import get_executor

    t0 = time.perf_counter()
    out = Path(out_dir)
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    say = _default_progress if progress is True else (progress or (lambda _m: None))
    lab = None
    if recording is not None:
        from taichi_cbr.studies.lab_curve import LabCurve, load_lab_curve

        lab = recording if isinstance(recording, LabCurve) else load_lab_curve(recording)
    keys = [task_key(t) for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("the sweep holds the same task twice")
    records: dict[str, dict] = {}
    for key in keys:
        rec = read_task_file(out / "tasks" / f"{key}.json")
        if rec is not None and rec.get("status") == "ok":
            records[key] = rec
    from_disk = len(records)
    pending = [(k, t) for k, t in zip(keys, tasks) if k not in records]
    total = len(tasks)
    best = {"text": "none yet", "error": math.inf}

    def report(done):
        line = f"sweep: {done}/{total} tasks done ({from_disk} from disk)"
        if lab is not None:
            line += "; best so far: " + best["text"]
        say(line)

    def consider(task, rec):
        if lab is None or rec.get("status") != "ok":
            return
        err = _row(task, rec, lab, window_mm)["max_error_percent"]
        if err < best["error"]:
            best.update(text=_describe(task) + f" (max error {err:.1f} %)", error=err)

    for k, t in zip(keys, tasks):
        if k in records:
            consider(t, records[k])
    executed = failed = 0
    if pending:
        own = executor is None
        executor = executor or get_executor()
        done = from_disk

        def finished(key, task, result, found):  # write the task's file as it ends
            nonlocal executed, failed, done, from_disk
            if isinstance(result, BaseException):
                rec = {"task": task, "key": key, "status": "failed", "error": f"{type(result).__name__}: {result}",
                       "package_version": __version__}
                failed += 1
            else:
                rec = {"task": task, "key": key, "status": "ok", "result": result, "package_version": __version__}
            write_json_atomic(out / "tasks" / f"{key}.json", rec)
            records[key] = rec
            if found:
                from_disk += 1
            else:
                executed += 1
            done += 1
            consider(task, rec)
            report(done)

        try:
            say(f"sweep: {len(pending)} of {total} tasks to run on {executor.describe()}")
            store = RunStore(store_dir if store_dir is not None else out / "store", executor, say, "sweep")
            in_store = [(k, t) for k, t in pending if task_fn is sweep_task or forming_task_of(t) is not None]
            own_fn = [(k, t) for k, t in pending if (k, t) not in in_store]
            futures = {executor.submit(task_fn, task): (key, task) for key, task in own_fn}
            runs = [store_run(t) for _k, t in in_store]
            shared = {run.forming.key: run.forming for run in runs if not run.in_one_task}
            if shared:
                on_disk = sum(1 for f in shared.values() if store.has_specimen(f))
                say(f"sweep: {len(shared)} shared specimens ({on_disk} on disk, {len(shared) - on_disk} to form)")
            report(from_disk)
            if in_store:
                store.run([(_describe(t), run) for (_k, t), run in zip(in_store, runs)],
                          done=lambda i, result, found: finished(*in_store[i], result, found))
            for fut in executor.as_completed(list(futures)):
                key, task = futures[fut]
                try:
                    result = fut.result()
                except Exception as exc:  # the task failed: record it, go on with the others
                    result = exc
                finished(key, task, result, False)
        finally:
            if own:
                executor.close()
    rows = [_row(t, records.get(k), lab, window_mm) for k, t in zip(keys, tasks)]
    table = out / "sweep.csv"
    _write_table(table, rows)
    return SweepResult(out, table, rows, executed, from_disk, failed, time.perf_counter() - t0,
                       [records.get(k) for k in keys])


def store_run(task: dict) -> Run:
    """The run store's simulation of a sweep task: formed and penetrated in one task, or, with a
    ``form_with`` entry, penetrating the shared specimen of its forming task (:func:`forming_task_of`)."""
    forming = forming_task_of(task)
    spec, protocol, params, seed, pen, crushing = task_inputs({k: v for k, v in task.items() if k != FORM_WITH})
    if forming is None:
        return Run(Forming(spec, protocol, params, seed), params, pen, crushing, in_one_task=True)
    fspec, fprotocol, fparams, fseed, _pen, _crushing = task_inputs(forming)
    return Run(Forming(fspec, fprotocol, fparams, fseed), params, pen, crushing, spec, protocol)


def _describe(task: dict) -> str:
    parts = [str(task.get("specimen")), f"seed {task.get('seed')}"]
    for name, unit in (("ball_stiffness", "N/m"), ("ball_friction", ""), ("wall_stiffness", "N/m"),
                       ("wall_friction", "")):
        v = task.get(name)
        if v is not None and v != SWEEP_AXES[name]:
            parts.append(f"{name} {v:g}{(' ' + unit) if unit else ''}")
    return ", ".join(parts)
