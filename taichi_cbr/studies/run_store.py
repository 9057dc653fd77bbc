"""One store of formed specimens and penetration results on disk, shared by every study.

Calibration (:mod:`taichi_cbr.studies.calibration`), diagnosis (:mod:`taichi_cbr.studies.diagnosis`)
and sweeps (:mod:`taichi_cbr.studies.sweep`) **form by key and penetrate by key** through a
:class:`RunStore`: a specimen is a :class:`Forming` (specimen, forming protocol, micro-parameters,
seed), a simulation a :class:`Run` (the specimen it penetrates, the micro-parameters, penetration
and crushing settings it is penetrated with). Each is keyed by a hash of every one of its inputs
and :data:`RESULTS_VERSION`; two studies that point at the same store folder share what they
have in common: a specimen formed for a sweep is read back by a diagnosis or a calibration that
needs the same one.

The folder::

    specimens/<key>.npz          a formed specimen (a checkpoint, :mod:`taichi_cbr.io.checkpoint`)
    specimens/<key>.failed.json  a forming that failed for its inputs and seed (FormingError,
                                 ShortLayerError, PlacementError): not formed again by this
                                 package version
    runs/<key>.json              a simulation's result (curve, forces, CBR, times), its inputs
    ledger.jsonl                 one line per forming and simulation asked for: study, label,
                                 kind (run / forming), key, read from disk or not, worker
                                 seconds, the failure if any, package version, time, and
                                 ``made_with`` (package and dependency versions, CPU level)

``made_with`` (:func:`taichi_cbr.io.provenance.provenance_line`) is that of the process that runs
the study and writes the store; on a Dask cluster a worker's may differ.

Every file is written to a temporary name and renamed into place (:func:`taichi_cbr.io.files.write_json`,
:func:`~taichi_cbr.io.files.write_atomically`), so a killed study leaves whole files only; the
ledger is appended one line at a time. Work goes through the executor
(:mod:`taichi_cbr.studies.executor`: the local pool or a Dask cluster) as the task functions of
:mod:`taichi_cbr.studies.tasks`.

A :class:`Run` with ``in_one_task=True`` forms its specimen and penetrates it in one task and
keeps no specimen (a calibration trial that re-forms, a plain sweep point); its key differs
from that of a run on the stored specimen of the same inputs (restoring a specimen from a
checkpoint need not repeat the in-memory run to the last bit).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

from taichi_cbr import __version__
from taichi_cbr.io.files import json_default
from taichi_cbr.io.provenance import provenance_line

__all__ = ["RESULTS_VERSION", "DETERMINISTIC_FORMING_FAILURES", "Forming", "Run", "RunStore", "input_key",
           "params_record", "spec_record"]

#: The version of the results a store holds, part of every key. Bump it when a change of the
#: physics or of the numerics changes what a forming or a simulation of the same inputs gives
#: (contact laws, time step, servo, forming or penetration protocol, the recorded curve's binning):
#: the specimens and runs stored before are then not read again. A change that only adds inputs
#: (a new parameter with a default that gives the old result) needs no bump.
RESULTS_VERSION = 1

#: the forming failures that follow from the inputs and the seed alone (the specimen cannot reach its
#: porosity, the balls cannot be placed): recorded in the store so that a rerun does not form it again
DETERMINISTIC_FORMING_FAILURES = ("FormingError", "ShortLayerError", "PlacementError")


# ----------------------------------------------------------------------------- keys
def input_key(inputs) -> str:
    """Stable 16-hex-digit key of plain inputs (dicts, lists, numbers, strings; numpy values as numbers)."""
    text = json.dumps(inputs, sort_keys=True, default=json_default)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def params_record(params) -> dict:
    """MicroParameters as a plain dict with per-class stiffnesses keyed by the class size in mm (``"9.5"``)."""
    d = params.to_dict()
    k = d["ball_stiffness_N_per_m"]
    if isinstance(k, dict):
        d["ball_stiffness_N_per_m"] = {f"{float(s):g}": v for s, v in sorted(k.items(), key=lambda kv: float(kv[0]))}
    return d


def spec_record(spec) -> dict:
    """A SpecimenSpec as a plain dict: name, gradation, porosity, mould size, particle density."""
    return {"name": spec.name, "sieve_mm": list(spec.gradation.sieve_mm),
            "passing_percent": list(spec.gradation.passing_percent), "porosity": spec.porosity,
            "diameter_m": spec.diameter_m, "height_m": spec.height_m, "density_kg_m3": spec.density_kg_m3}


@dataclass(frozen=True)
class Forming:
    """A specimen to form: ``spec`` formed with ``protocol`` and the micro-parameters ``params`` on ``seed``."""

    spec: object
    protocol: object
    params: object
    seed: int

    def __post_init__(self):
        try:
            seed = int(self.seed)
        except (TypeError, ValueError):
            seed = None
        if seed is None or seed != self.seed:
            raise ValueError(f"Forming: seed must be an integer, got {self.seed!r}")
        object.__setattr__(self, "seed", seed)

    def inputs(self) -> dict:
        return {"spec": spec_record(self.spec), "protocol": asdict(self.protocol), "params": params_record(self.params),
                "seed": int(self.seed), "results_version": RESULTS_VERSION}

    @property
    def key(self) -> str:
        return input_key(self.inputs())


@dataclass(frozen=True)
class Run:
    """A simulation: the specimen of ``forming`` penetrated with ``params``, ``penetration`` and ``crushing``.

    spec / protocol: those the penetration uses (the size classes of a stiffness mapping, the engine
    settings and scale), default the forming's. in_one_task: form and penetrate in one task and keep
    no specimen (see the module docstring).
    """

    forming: Forming
    params: object
    penetration: object
    crushing: object = None
    spec: object = None
    protocol: object = None
    in_one_task: bool = False

    def __post_init__(self):
        if not isinstance(self.forming, Forming):
            raise ValueError(f"Run: forming must be a Forming, got {type(self.forming).__name__}")
        if self.penetration is None:
            raise ValueError("Run: penetration must be a PenetrationConfig, got None")
        if self.spec is None:
            object.__setattr__(self, "spec", self.forming.spec)
        if self.protocol is None:
            object.__setattr__(self, "protocol", self.forming.protocol)

    def inputs(self) -> dict:
        return {"forming": self.forming.key, "spec": spec_record(self.spec), "protocol": asdict(self.protocol),
                "params": params_record(self.params),
                "penetration": replace(self.penetration, scale=self.protocol.diameter_scale).key_record(),
                "crushing": None if self.crushing is None else asdict(self.crushing),
                "in_one_task": bool(self.in_one_task), "results_version": RESULTS_VERSION}

    @property
    def key(self) -> str:
        return input_key(self.inputs())

    @property
    def seed(self) -> int:
        return self.forming.seed


def penetration_cost(run: Run) -> float:
    """Relative cost of ``run``'s penetration: estimated steps x the contact model's cost per step
    (:mod:`taichi_cbr.lab.estimate`), x 2 with crushing (a fragment's time step is half its parent's)."""
    from taichi_cbr.lab.estimate import MODEL_STEP_COST, estimate_run

    est = estimate_run(run.spec, run.protocol, run.params, run.penetration)
    return est.penetration_steps * MODEL_STEP_COST.get(run.params.contact_model, 1.0) * (
        1.0 if run.crushing is None else 2.0)


def _say_default(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- the store
class RunStore:
    """Formed specimens and simulation results of ``folder`` (None: kept in memory only), run on ``executor``.

    study: the name the progress lines and the ledger give (``"calibrate"``, ``"diagnose"``, ``"sweep"``);
    say: a callable taking one progress line. :attr:`ledger` holds what this store was asked for.
    """

    def __init__(self, folder, executor, say: Callable[[str], None] | None = None, study: str = "study"):
        self.folder = Path(folder) if folder is not None else None
        self.executor = executor
        self.say = say or _say_default
        self.study = study
        self._specimens: dict[str, bytes] = {}
        #: every forming and simulation asked for: dicts of the ledger's fields (module docstring)
        self.ledger: list[dict] = []

    # -- paths and the ledger
    def _path(self, kind: str, key: str, ext: str) -> Path | None:
        return None if self.folder is None else self.folder / kind / f"{key}.{ext}"

    def specimen_path(self, forming: Forming) -> Path | None:
        return self._path("specimens", forming.key, "npz")

    def run_path(self, run: Run) -> Path | None:
        return self._path("runs", run.key, "json")

    def _note(self, label: str, kind: str, key: str, from_disk: bool, worker_s: float = 0.0,
              failure: str | None = None) -> None:
        entry = {"study": self.study, "label": label, "kind": kind, "key": key, "from_disk": bool(from_disk),
                 "worker_s": float(worker_s), "failure": failure, "package_version": __version__,
                 "made_with": provenance_line(), "time": _dt.datetime.now().isoformat(timespec="seconds")}
        self.ledger.append(entry)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            line = json.dumps(entry, default=json_default) + "\n"
            fd = os.open(self.folder / "ledger.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:  # one write of one line: lines of studies sharing the store do not interleave
                os.write(fd, line.encode())
            finally:
                os.close(fd)

    @staticmethod
    def _tally(entries) -> dict:
        entries = list(entries)
        ok = [e for e in entries if e["failure"] is None]
        return {"simulations_run": sum(1 for e in ok if e["kind"] == "run" and not e["from_disk"]),
                "simulations_from_disk": sum(1 for e in ok if e["kind"] == "run" and e["from_disk"]),
                "specimens_formed": sum(1 for e in ok if e["kind"] == "forming" and not e["from_disk"]),
                "specimens_from_disk": sum(1 for e in ok if e["kind"] == "forming" and e["from_disk"]),
                "simulation_wall_s": sum(e["worker_s"] for e in entries)}

    @property
    def counts(self) -> dict:
        """Simulations run and read from disk, specimens formed and read, worker seconds, so far."""
        return self._tally(self.ledger)

    def cost_of(self, label_prefix: str | None) -> dict:
        """Simulations and formings of the labels starting with ``label_prefix`` (None: none) so far:
        counts run and read from disk, and the worker seconds they took (a forming counts for the
        first label that needed it)."""
        mine = self._tally(e for e in self.ledger if label_prefix is not None and e["label"].startswith(label_prefix))
        del mine["specimens_from_disk"]
        return mine

    # -- specimens
    def specimen(self, forming: Forming, label: str = "specimen") -> bytes | None:
        """The checkpoint bytes of ``forming`` in memory or on disk (None: not formed yet)."""
        key = forming.key
        if key in self._specimens:
            return self._specimens[key]
        path = self.specimen_path(forming)
        if path is not None and path.exists():
            self._specimens[key] = path.read_bytes()
            self._note(label, "forming", key, True)
            return self._specimens[key]
        return None

    def keep_specimen(self, forming: Forming, checkpoint: bytes) -> None:
        """Hold ``forming``'s specimen (checkpoint bytes read elsewhere, e.g. from a library) in memory:
        its runs penetrate it without forming it again; nothing is written."""
        self._specimens[forming.key] = checkpoint

    def has_specimen(self, forming: Forming) -> bool:
        """Whether ``forming``'s specimen is in memory or on disk (nothing read, nothing noted)."""
        path = self.specimen_path(forming)
        return forming.key in self._specimens or (path is not None and path.exists())

    def recorded_failure(self, forming: Forming) -> Exception | None:
        """The forming failure recorded in the store for ``forming`` by this package version (None: none)."""
        from taichi_cbr.lab.specimen import FormingError

        path = self._path("specimens", forming.key, "failed.json")
        if path is None or not path.exists():
            return None
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if rec.get("package_version") != __version__:
            return None
        return FormingError(f"{rec.get('message', '')} ({rec.get('error', 'FormingError')} recorded in {path.name})")

    def _record_failure(self, forming: Forming, exc: Exception, label: str) -> None:
        from taichi_cbr.io.files import write_json

        path = self._path("specimens", forming.key, "failed.json")
        if path is not None and type(exc).__name__ in DETERMINISTIC_FORMING_FAILURES:
            write_json(path, {"label": label, "seed": forming.seed, "error": type(exc).__name__, "message": str(exc),
                              "inputs": forming.inputs(), "package_version": __version__,
                              "made_with": provenance_line()})

    def _to_form(self, jobs, failed: dict) -> dict:
        """The formings of ``[(label, Forming), ...]`` neither in memory nor on disk:
        ``{key: (label, Forming)}``, once per key. One whose failure is recorded goes into ``failed``."""
        need = {}
        for label, forming in jobs:
            key = forming.key
            if key in need or key in failed:
                continue
            exc = self.recorded_failure(forming)
            if exc is not None:
                failed[key] = exc
                self._note(label, "forming", key, True, failure=f"{type(exc).__name__}: {exc}")
                continue
            if self.specimen(forming, label) is None:
                need[key] = (label, forming)
        return need

    def _submit_formings(self, need: dict) -> dict:
        from taichi_cbr.studies import tasks

        return {self.executor.submit(tasks.form_specimen_task, f.spec, f.protocol, f.params, f.seed): key
                for key, (_label, f) in need.items()}

    def _collect_formings(self, submitted: dict, need: dict, formed=lambda key: None) -> dict:
        """Wait for the formings ``submitted`` (:meth:`_submit_formings`), keep and write each specimen
        and call ``formed(key)`` as each one ends; returns ``{key: Exception}`` of those that failed."""
        from taichi_cbr.io.files import write_atomically

        failed = {}
        for fut in (self.executor.as_completed(list(submitted)) if submitted else ()):
            key = submitted[fut]
            label, forming = need[key]
            try:
                res = fut.result()
            except Exception as exc:  # a specimen that cannot be formed: the runs on it fail
                failed[key] = exc
                self._record_failure(forming, exc, label)
                self._note(label, "forming", key, False, failure=f"{type(exc).__name__}: {exc}")
                self.say(f"{self.study}: forming ({label}, seed {forming.seed}) failed: {exc}")
                continue
            self._specimens[key] = res["checkpoint"]
            self._note(label, "forming", key, False, float(res.get("wall_s", 0.0)))
            self.say(f"{self.study}: formed a specimen ({label}, seed {forming.seed}) in "
                     f"{float(res.get('wall_s', 0.0)):.1f} s")
            path = self._path("specimens", key, "npz")
            if path is not None:
                write_atomically(path, lambda tmp, data=res["checkpoint"]: Path(tmp).write_bytes(data))
            formed(key)
        return failed

    def form(self, jobs) -> dict:
        """Form (or read) the specimens of ``[(label, Forming), ...]``, not penetrated; returns
        ``{Forming.key: checkpoint bytes or Exception}``."""
        jobs = list(jobs)
        failed: dict = {}
        need = self._to_form(jobs, failed)
        failed.update(self._collect_formings(self._submit_formings(need), need))
        return {f.key: failed[f.key] if f.key in failed else self._specimens[f.key] for _label, f in jobs}

    # -- simulations
    def _load_run(self, run: Run):
        path = self.run_path(run)
        if path is None or not path.exists():
            return None
        try:
            return json.loads(path.read_text())["result"]
        except (OSError, ValueError, KeyError):
            return None

    def run(self, jobs, longest_first: bool = True, done: Callable | None = None) -> list:
        """Run ``[(label, Run), ...]`` (or read them from disk); returns their results (dicts, see
        :func:`~taichi_cbr.studies.tasks.penetrate_task`) or the Exception each raised, in the order of ``jobs``.
        ``done(index, result or Exception, from_disk)`` is called as each one ends.

        The formings go first; a penetration is submitted as soon as its specimen is at hand (the
        specimens on disk or in memory at once, the others as their forming ends), longest first by
        the estimate of its steps (``longest_first``), so that no worker waits while there is work.
        """
        from taichi_cbr.io.files import write_json
        from taichi_cbr.studies import tasks

        jobs = list(jobs)
        out: list = [None] * len(jobs)

        def finish(i, value, from_disk=False):
            out[i] = value
            if done is not None:
                done(i, value, from_disk)

        todo = []
        for i, (label, run) in enumerate(jobs):
            res = self._load_run(run)
            if res is not None:
                self._note(label, "run", run.key, True)
                finish(i, res, True)
            else:
                todo.append(i)
        if not todo:
            return out
        recorded: dict = {}
        need = self._to_form(((jobs[i][0], jobs[i][1].forming) for i in todo if not jobs[i][1].in_one_task), recorded)
        for i in todo:
            if not jobs[i][1].in_one_task and jobs[i][1].forming.key in recorded:
                finish(i, recorded[jobs[i][1].forming.key], True)
        todo = [i for i in todo if out[i] is None]
        if longest_first:
            todo.sort(key=lambda i: -penetration_cost(jobs[i][1]))
        futures = {}

        def submit(i):
            label, r = jobs[i]
            if r.in_one_task:
                f = r.forming
                fut = self.executor.submit(tasks.virtual_test_task, f.spec, f.protocol, r.params, f.seed,
                                           r.penetration, r.crushing)
            else:
                fut = self.executor.submit(tasks.penetrate_task, self._specimens[r.forming.key], r.spec, r.protocol,
                                           r.params, r.penetration, r.crushing)
            futures[fut] = i

        def submit_on(ready):
            for i in todo:  # in todo's order: longest first
                r = jobs[i][1]
                if not r.in_one_task and r.forming.key in ready:
                    submit(i)

        forming = self._submit_formings(need)
        for i in todo:
            if jobs[i][1].in_one_task:
                submit(i)
        submit_on({jobs[i][1].forming.key for i in todo if not jobs[i][1].in_one_task} - set(need))
        failed_forming = self._collect_formings(forming, need, lambda key: submit_on({key}))
        for i in todo:
            if not jobs[i][1].in_one_task and jobs[i][1].forming.key in failed_forming:
                finish(i, failed_forming[jobs[i][1].forming.key])
        n_total, n_done = len(futures), 0
        for fut in self.executor.as_completed(list(futures)):
            i = futures[fut]
            label, r = jobs[i]
            n_done += 1
            try:
                res = fut.result()
            except Exception as exc:
                self._note(label, "run", r.key, False, failure=f"{type(exc).__name__}: {exc}")
                self.say(f"{self.study}: run {n_done}/{n_total} {label} seed {r.seed} failed: "
                         f"{type(exc).__name__}: {exc}")
                finish(i, exc)
                continue
            self._note(label, "run", r.key, False, float(res.get("wall_s", 0.0)))
            path = self.run_path(r)
            if path is not None:
                write_json(path, {"label": label, "seed": r.seed, "params": params_record(r.params),
                                  "inputs": r.inputs(), "package_version": __version__,
                                  "made_with": provenance_line(), "result": res})
            counts = self.counts
            wall = float(res.get("wall_s", 0.0))
            self.say(f"{self.study}: run {n_done}/{n_total} {label} seed {r.seed}: {wall:.1f} s "
                     f"({counts['simulations_run']} run, {counts['simulations_from_disk']} from disk)")
            finish(i, res)
        return out
