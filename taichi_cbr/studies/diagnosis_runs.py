"""Simulations of a diagnosis: (setup, seed) pairs of :mod:`taichi_cbr.studies.candidates` as
formings and runs of the run store (:mod:`taichi_cbr.studies.run_store`), shared with every
study that uses the same store folder (:mod:`taichi_cbr.studies.diagnosis`)."""

from __future__ import annotations

import sys
from typing import Callable

import numpy as np

from taichi_cbr.studies.candidates import BaseSetup, RunSetup
from taichi_cbr.studies.run_store import Forming, Run, RunStore

__all__ = ["Runs", "baseline_jobs", "baseline_setup", "candidate_grids", "candidate_jobs", "diagnosis_jobs", "grid_label",
           "simulated_curves"]

def _say_default(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- the jobs of a diagnosis
# Every run a diagnosis submits before its fit depends only on the baseline (specimen, preset,
# parameters, penetration, crushing), the seeds and the candidates, never on the recording: these
# functions list them, for the diagnosis and for a library of runs (studies/library.py) alike.
def baseline_setup(base: BaseSetup) -> RunSetup:
    """The baseline's own run: its specimen, formed and penetrated with its settings."""
    return RunSetup(base.spec, base.protocol, base.params, base.penetration, base.crushing, True)


def grid_label(candidate, value: float) -> str:
    """The label of a candidate's grid value in the run store and the library (``rolling=0.08``)."""
    return f"{candidate.name}={value:.6g}"


def candidate_grids(base: BaseSetup, candidates) -> dict:
    """``{name: grid values}`` of the simulated ``candidates`` for ``base`` (post-processing ones run nothing)."""
    return {c.name: list(c.values(base)) for c in candidates if c.simulated}


def baseline_jobs(base: BaseSetup, seeds, null_seeds=()) -> list[tuple[str, RunSetup, int]]:
    """``[(label, setup, seed)]`` of the baseline on ``seeds`` (label ``baseline``) and ``null_seeds`` (``null``)."""
    setup = baseline_setup(base)
    return [("baseline", setup, int(s)) for s in seeds] + [("null", setup, int(s)) for s in null_seeds]


def candidate_jobs(base: BaseSetup, seeds, candidates) -> list[tuple[str, RunSetup, int]]:
    """``[(label, setup, seed)]`` of every simulated candidate's grid on every seed."""
    return [(grid_label(c, v), c.setup(v, base), int(s)) for c in candidates if c.simulated
            for v in c.values(base) for s in seeds]


def diagnosis_jobs(base: BaseSetup, seeds, candidates, null_seeds=()) -> list[tuple[str, RunSetup, int]]:
    """Every run a diagnosis of ``base`` on ``seeds`` with ``candidates`` submits before its fit
    (the confirmations at fitted values come after it and depend on the recording)."""
    return baseline_jobs(base, seeds, null_seeds) + candidate_jobs(base, seeds, candidates)


# ----------------------------------------------------------------------------- simulations on disk
class Runs:
    """The diagnosis' (setup, seed) pairs as formings and runs of a :class:`~taichi_cbr.studies.run_store.RunStore`
    in ``store_dir`` (``specimens/``, ``runs/``, ``ledger.jsonl``; None: in memory only).

    A setup with ``reuse`` penetrates the specimen formed with the baseline's specimen, protocol and
    parameters (:attr:`base`, which a recorded porosity may replace); the others form their own.
    study: the name of the progress lines and the ledger.
    """

    def __init__(self, base: BaseSetup, executor, store_dir, say, study: str = "diagnose"):
        self.base, self.say = base, say
        self.store = RunStore(store_dir, executor, say, study)

    @property
    def counts(self) -> dict:
        """Simulations run and read from disk, specimens formed and read, worker seconds, so far."""
        return self.store.counts

    def cost_of(self, label_prefix: str | None) -> dict:
        """The simulations and formings of the labels starting with ``label_prefix`` (see RunStore.cost_of)."""
        return self.store.cost_of(label_prefix)

    def forming(self, setup: RunSetup, seed: int) -> Forming:
        """The specimen ``setup`` penetrates on ``seed``."""
        b = self.base
        if setup.reuse:
            return Forming(b.spec, b.protocol, b.params, int(seed))
        return Forming(setup.spec, setup.protocol, setup.params, int(seed))

    def as_run(self, setup: RunSetup, seed: int) -> Run:
        """The store's run of ``setup`` on ``seed``."""
        return Run(self.forming(setup, seed), setup.params, setup.penetration, setup.crushing, setup.spec,
                   setup.protocol)

    def form(self, label: str, setup: RunSetup, seeds) -> dict:
        """The specimens of ``setup`` on ``seeds`` formed (or read from disk), not penetrated; returns
        ``{seed: the forming record (FormingResult.to_dict) or Exception}``."""
        from taichi_cbr.studies.tasks import checkpoint_from_bytes

        formings = {int(seed): self.forming(setup, seed) for seed in seeds}
        got = self.store.form((label, f) for f in formings.values())
        return {seed: got[f.key] if isinstance(got[f.key], Exception)
                else checkpoint_from_bytes(got[f.key])[1]["forming"] for seed, f in formings.items()}

    def run(self, jobs: list[tuple[str, RunSetup, int]]) -> dict:
        """Run ``[(label, setup, seed), ...]``; returns ``{(label, seed): result or Exception}``."""
        jobs = list(jobs)
        results = self.store.run([(label, self.as_run(setup, seed)) for label, setup, seed in jobs])
        return {(label, seed): res for (label, _setup, seed), res in zip(jobs, results)}


def simulated_curves(spec, setup: RunSetup, seeds, *, preset=None, params=None, penetration=None, executor=None,
                     store_dir=None, progress: Callable[[str], None] | bool = False) -> list[tuple]:
    """The force-depth records ``[(depth_mm, force_kN)]`` of ``setup`` on ``seeds``, run as the diagnosis
    runs them (``setup.reuse``: penetrating the specimen formed with the baseline ``preset`` /
    ``params``), sharing the diagnosis' store ``store_dir``. For planting effects in test recordings."""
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
        res = Runs(base, executor, store_dir, say).run([("planted", setup, int(s)) for s in seeds])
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
