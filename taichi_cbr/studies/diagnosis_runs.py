"""Simulations of a diagnosis on disk: (setup, seed) pairs run through the executor, formed
specimens and results kept as files keyed by a hash of every input (:mod:`taichi_cbr.studies.diagnosis`)."""

from __future__ import annotations

import sys
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.studies.calibration import _hash, _params_dict, _spec_dict
from taichi_cbr.studies.candidates import BaseSetup, RunSetup

__all__ = ["Runs", "simulated_curves"]

#: the forming failures that follow from the inputs and the seed alone (the specimen cannot reach its
#: porosity, the balls cannot be placed): recorded on disk so that a rerun does not form it again
_DETERMINISTIC_FORMING_FAILURES = ("FormingError", "ShortLayerError", "PlacementError")


def _say_default(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- simulations on disk
class Runs:
    """Runs (setup, seed) pairs through the executor; formed specimens and results are files keyed
    by a hash of every input (``cache/specimens/*.npz``, ``cache/runs/*.json``)."""

    def __init__(self, base: BaseSetup, executor, cache_dir, say):
        self.base, self.executor, self.say = base, executor, say
        self.cache = Path(cache_dir) if cache_dir is not None else None
        self._specimens: dict[str, bytes] = {}
        # every simulation and forming: [(label, kind, from_disk, worker seconds)], kind "run" or
        # "forming" (a specimen read from disk: "forming", from_disk True, 0 s)
        self._ledger: list[tuple[str, str, bool, float]] = []

    @staticmethod
    def _tally(entries) -> dict:
        entries = list(entries)
        return {"simulations_run": sum(1 for e in entries if e[1] == "run" and not e[2]),
                "simulations_from_disk": sum(1 for e in entries if e[1] == "run" and e[2]),
                "specimens_formed": sum(1 for e in entries if e[1] == "forming" and not e[2]),
                "specimens_from_disk": sum(1 for e in entries if e[1] == "forming" and e[2]),
                "simulation_wall_s": sum(e[3] for e in entries)}

    @property
    def counts(self) -> dict:
        """Simulations run and read from disk, specimens formed and read, worker seconds, so far."""
        return self._tally(self._ledger)

    def cost_of(self, label_prefix: str | None) -> dict:
        """Simulations and formings of the labels starting with ``label_prefix`` (None: none) so far:
        counts run and read from disk, and the worker seconds they took (a forming counts for the
        first label that needed it)."""
        mine = self._tally(e for e in self._ledger if label_prefix is not None and e[0].startswith(label_prefix))
        del mine["specimens_from_disk"]
        return mine

    @staticmethod
    def _forming_inputs(spec, protocol, params, seed):
        return {"spec": _spec_dict(spec), "protocol": asdict(protocol), "params": _params_dict(params), "seed": seed}

    def keys(self, setup: RunSetup, seed: int) -> tuple[str, str]:
        b = self.base
        fspec, fprot, fpar = (b.spec, b.protocol, b.params) if setup.reuse else (setup.spec, setup.protocol,
                                                                                 setup.params)
        fkey = _hash(self._forming_inputs(fspec, fprot, fpar, seed))
        key = _hash({"forming": fkey, "params": _params_dict(setup.params),
                     "penetration": asdict(replace(setup.penetration, scale=setup.protocol.diameter_scale)),
                     "crushing": None if setup.crushing is None else asdict(setup.crushing), "version": 1})
        return fkey, key

    def _path(self, kind, key, ext):
        return None if self.cache is None else self.cache / kind / f"{key}.{ext}"

    def _load_run(self, key):
        import json

        path = self._path("runs", key, "json")
        if path is None or not path.exists():
            return None
        try:
            return json.loads(path.read_text())["result"]
        except (OSError, ValueError, KeyError):
            return None

    def _specimen(self, fkey, label="specimen"):
        if fkey in self._specimens:
            return self._specimens[fkey]
        path = self._path("specimens", fkey, "npz")
        if path is not None and path.exists():
            self._specimens[fkey] = path.read_bytes()
            self._ledger.append((label, "forming", True, 0.0))
            return self._specimens[fkey]
        return None

    def _recorded_failure(self, fkey) -> Exception | None:
        """The forming failure recorded on disk for ``fkey`` by this package version (None: none)."""
        import json

        from taichi_cbr.lab.specimen import FormingError

        path = self._path("specimens", fkey, "failed.json")
        if path is None or not path.exists():
            return None
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if rec.get("package_version") != __version__:
            return None
        return FormingError(f"{rec.get('message', '')} ({rec.get('error', 'FormingError')} recorded in {path.name})")

    def _record_failure(self, fkey, exc, label, seed) -> None:
        from taichi_cbr.io.files import write_json

        path = self._path("specimens", fkey, "failed.json")
        if path is not None and type(exc).__name__ in _DETERMINISTIC_FORMING_FAILURES:
            write_json(path, {"label": label, "seed": seed, "error": type(exc).__name__, "message": str(exc),
                              "package_version": __version__})

    def _to_form(self, jobs, failed: dict) -> dict:
        """The specimens ``[(label, setup, seed, fkey), ...]`` need that are neither in memory nor on
        disk: ``{fkey: (spec, protocol, params, seed, label)}``, once per (forming inputs, seed).
        A forming whose failure is recorded on disk is not formed again: it goes into ``failed``
        (``{fkey: Exception}``)."""
        need = {}
        for label, setup, seed, fkey in jobs:
            if fkey in need or fkey in failed:
                continue
            exc = self._recorded_failure(fkey)
            if exc is not None:
                failed[fkey] = exc
                continue
            if self._specimen(fkey, label) is None:
                b = self.base
                spec, prot, par = (b.spec, b.protocol, b.params) if setup.reuse else (setup.spec, setup.protocol,
                                                                                     setup.params)
                need[fkey] = (spec, prot, par, seed, label)
        return need

    def _submit_formings(self, need: dict) -> dict:
        """Submit the formings of ``need`` (:meth:`_to_form`); returns ``{future: fkey}``."""
        from taichi_cbr.studies.tasks import form_specimen_task

        return {self.executor.submit(form_specimen_task, s, p, q, seed): k for k, (s, p, q, seed, _) in need.items()}

    def _collect_formings(self, forming: dict, need: dict, formed=lambda fkey: None) -> dict:
        """Wait for the formings ``forming`` (:meth:`_submit_formings`), keep and write each specimen,
        and call ``formed(fkey)`` as each one ends; returns ``{fkey: Exception}`` of those that failed."""
        from taichi_cbr.io.files import write_atomically

        failed = {}
        for fut in (self.executor.as_completed(list(forming)) if forming else ()):
            k = forming[fut]
            try:
                res = fut.result()
            except Exception as exc:  # a candidate's specimen that cannot be formed: that candidate fails
                failed[k] = exc
                self._record_failure(k, exc, need[k][4], need[k][3])
                self.say(f"diagnose: forming ({need[k][4]}, seed {need[k][3]}) failed: {exc}")
                continue
            self._specimens[k] = res["checkpoint"]
            self._ledger.append((need[k][4], "forming", False, float(res.get("wall_s", 0.0))))
            self.say(f"diagnose: formed a specimen ({need[k][4]}, seed {need[k][3]}) in {res['wall_s']:.1f} s")
            path = self._path("specimens", k, "npz")
            if path is not None:
                write_atomically(path, lambda tmp, data=res["checkpoint"]: Path(tmp).write_bytes(data))
            formed(k)
        return failed

    def form(self, label: str, setup: RunSetup, seeds) -> dict:
        """The specimens of ``setup`` on ``seeds`` formed (or read from disk), not penetrated; returns
        ``{seed: the forming record (FormingResult.to_dict) or Exception}``."""
        from taichi_cbr.studies.tasks import checkpoint_from_bytes

        fkeys = {seed: self.keys(setup, seed)[0] for seed in seeds}
        failed = {}
        need = self._to_form(((label, setup, seed, fkeys[seed]) for seed in seeds), failed)
        failed.update(self._collect_formings(self._submit_formings(need), need))
        return {seed: failed[fk] if fk in failed else checkpoint_from_bytes(self._specimens[fk])[1]["forming"]
                for seed, fk in fkeys.items()}

    def run(self, jobs: list[tuple[str, RunSetup, int]]) -> dict:
        """Run ``[(label, setup, seed), ...]``; returns ``{(label, seed): result or Exception}``."""
        from taichi_cbr.io.files import write_json
        from taichi_cbr.studies.tasks import penetrate_task

        out, todo = {}, []
        for label, setup, seed in jobs:
            fkey, key = self.keys(setup, seed)
            res = self._load_run(key)
            if res is not None:
                self._ledger.append((label, "run", True, 0.0))
                out[(label, seed)] = res
            else:
                todo.append((label, setup, seed, fkey, key))
        if not todo:
            return out
        recorded_failures = {}
        need = self._to_form(((label, setup, seed, fkey) for label, setup, seed, fkey, _key in todo), recorded_failures)
        for label, setup, seed, fkey, key in todo:
            if fkey in recorded_failures:
                out[(label, seed)] = recorded_failures[fkey]
        todo = [job for job in todo if job[3] not in recorded_failures]
        # longest first (so that no long run starts last while the other workers idle), by the estimate
        # of its steps; a crushing run counts twice: a fragment's time step is half its parent's
        todo.sort(key=lambda job: -_penetration_cost(job[1]))
        # the formings go first; a penetration is submitted as soon as its specimen is at hand (the
        # specimens on disk or in memory at once, the others as their forming ends), so no worker waits
        # for the last forming while there is a penetration to run
        futures = {}

        def submit_penetrations(ready):
            for label, setup, seed, fkey, key in todo:  # in todo's order: longest first
                if fkey in ready:
                    fut = self.executor.submit(penetrate_task, self._specimens[fkey], setup.spec, setup.protocol,
                                               setup.params, setup.penetration, setup.crushing)
                    futures[fut] = (label, setup, seed, key)

        forming = self._submit_formings(need)
        submit_penetrations({fkey for _l, _s, _seed, fkey, _k in todo if fkey not in need})
        failed_forming = self._collect_formings(forming, need, lambda fkey: submit_penetrations({fkey}))
        for label, setup, seed, fkey, key in todo:
            if fkey in failed_forming:
                out[(label, seed)] = failed_forming[fkey]
        n_total, done = len(futures), 0
        for fut in self.executor.as_completed(list(futures)):
            label, setup, seed, key = futures[fut]
            done += 1
            try:
                res = fut.result()
            except Exception as exc:
                out[(label, seed)] = exc
                self.say(f"diagnose: run {done}/{n_total} {label} seed {seed} failed: {type(exc).__name__}: {exc}")
                continue
            self._ledger.append((label, "run", False, float(res.get("wall_s", 0.0))))
            out[(label, seed)] = res
            path = self._path("runs", key, "json")
            if path is not None:
                write_json(path, {"label": label, "seed": seed, "params": _params_dict(setup.params),
                                  "package_version": __version__, "result": res})
            counts = self.counts
            self.say(f"diagnose: run {done}/{n_total} {label} seed {seed}: {res['wall_s']:.1f} s "
                     f"({counts['simulations_run']} run, {counts['simulations_from_disk']} from disk)")
        return out


def _penetration_cost(setup: RunSetup) -> float:
    """Relative cost of penetrating with ``setup``: estimated steps x the contact model's cost per step
    (:mod:`taichi_cbr.lab.estimate`), x 2 with crushing."""
    from taichi_cbr.lab.estimate import MODEL_STEP_COST, estimate_run

    est = estimate_run(setup.spec, setup.protocol, setup.params, setup.penetration)
    return est.penetration_steps * MODEL_STEP_COST.get(setup.params.contact_model, 1.0) * (
        1.0 if setup.crushing is None else 2.0)


def simulated_curves(spec, setup: RunSetup, seeds, *, preset=None, params=None, penetration=None, executor=None,
                     cache_dir=None, progress: Callable[[str], None] | bool = False) -> list[tuple]:
    """The force-depth records ``[(depth_mm, force_kN)]`` of ``setup`` on ``seeds``, run as the diagnosis
    runs them (``setup.reuse``: penetrating the specimen formed with the baseline ``preset`` /
    ``params``), sharing the diagnosis's cache. For planting effects in test recordings."""
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import get_protocol
    from taichi_cbr.studies.executor import get_executor

    protocol = setup.protocol if preset is None else (get_protocol(preset) if isinstance(preset, str) else preset)
    base = BaseSetup(spec, protocol, params or MicroParameters(), penetration or PenetrationConfig())
    say = _say_default if progress is True else (progress or (lambda _m: None))
    own = executor is None
    executor = executor or get_executor()
    try:
        res = Runs(base, executor, cache_dir, say).run([("planted", setup, int(s)) for s in seeds])
    finally:
        if own:
            executor.close()
    out = []
    for s in seeds:
        r = res[("planted", int(s))]
        if isinstance(r, Exception):
            raise r
        out.append((np.asarray(r["depth_mm"], float), np.asarray(r["force_kN"], float)))
    return out
