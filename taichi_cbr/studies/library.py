"""A library of runs per specimen: every run a diagnosis needs before its fit, built once.

Every run a diagnosis submits before its fit (the baseline on its seeds, every simulated
candidate's grid on the same seeds: :func:`~taichi_cbr.studies.diagnosis_runs.diagnosis_jobs`)
depends only on the specimen, the preset, the baseline's parameters, the penetration and crushing
settings and the seeds, never on the recording. A **library** holds them, so that a recording of
that specimen is diagnosed without a simulation (``taichi-cbr diagnose --library``).

Two forms, one manifest (:data:`MANIFEST`, ``library.json``):

* **a folder**: a run store (:mod:`taichi_cbr.studies.run_store`: ``runs/``, ``specimens/``,
  ``ledger.jsonl``) with ``library.json`` beside it. :func:`build_library` fills it through the
  executor and resumes where it stopped (the store keys every run by its inputs).
* **curves only** (:func:`pack_library`): one gzip-compressed JSON file, ``{"format", "manifest",
  "curves": {run key: result}}``, each result the run's force-depth curve and its few numbers (no
  specimen, no per-step record): small enough to send with a recording.

The manifest records the settings (:func:`library_settings`: specimen, preset, seeds, baseline
parameters, penetration, crushing, as the run store's keys record them), the candidates and their
grids, every run's key with its label and seed, the package version and
:data:`~taichi_cbr.studies.run_store.RESULTS_VERSION`, the build date, the machine (versions and CPU
level, :func:`taichi_cbr.io.provenance.provenance`) and the worker seconds of its runs from the
store's ledger. :meth:`Library.check` refuses a diagnosis whose settings differ, naming the
setting; :class:`LibraryRuns` serves a diagnosis' runs from the library and refuses a missing one.
"""

from __future__ import annotations

import datetime as _dt
import gzip
import json
import sys
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable

from taichi_cbr import __version__
from taichi_cbr.io.files import json_default, write_atomically, write_json
from taichi_cbr.io.provenance import provenance
from taichi_cbr.studies.candidates import BaseSetup
from taichi_cbr.studies.diagnosis_runs import Runs, candidate_grids, diagnosis_jobs, grid_label
from taichi_cbr.studies.errors import StudyError
from taichi_cbr.studies.run_store import RESULTS_VERSION, params_record, spec_record

__all__ = ["LIBRARY_FORMAT", "MANIFEST", "SHIPPED_DIR", "shipped_libraries", "shipped_library_for", "CURVE_KEYS", "LibraryError", "Library", "LibraryRuns", "build_library",
           "estimate_library", "library_settings", "open_library", "pack_library"]

LIBRARY_FORMAT = "taichi_cbr.library/1"
MANIFEST = "library.json"
#: what the curves-only form keeps of a run's result: the curve, the formed specimen's numbers, the
#: forces and CBR of the run, its cost (not the per-stage record of the penetration)
CURVE_KEYS = ("depth_mm", "force_kN", "forces_kN", "cbr", "forming", "dt_s", "wall_s")
#: the settings a library and a diagnosis must share, in the order they are checked
SETTINGS = ("specimen", "preset", "seeds", "null_seeds", "params", "penetration", "crushing")
#: the libraries that ship with the package (curves-only files, docs/diagnosis.md "The shipped library")
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "data" / "libraries"


class LibraryError(StudyError):
    """A library that cannot be built, read or used for a diagnosis; the message says why."""


def _say_default(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def library_settings(base: BaseSetup, seeds, null_seeds=()) -> dict:
    """The settings every run of a library depends on, as the run store's keys record them."""
    return {"specimen": spec_record(base.spec), "preset": asdict(base.protocol),
            "seeds": [int(s) for s in seeds], "null_seeds": [int(s) for s in null_seeds],
            "params": params_record(base.params),
            "penetration": replace(base.penetration, scale=base.protocol.diameter_scale).key_record(),
            "crushing": None if base.crushing is None else asdict(base.crushing)}


def _plain(value):
    """``value`` as JSON reads it back (tuples as lists, numpy numbers as numbers)."""
    return json.loads(json.dumps(value, default=json_default))


def _differences(ours, theirs, path: str) -> list[str]:
    """The fields where two plain records differ, as ``path.field: library X, diagnosis Y``."""
    if isinstance(ours, dict) and isinstance(theirs, dict):
        out = []
        for k in sorted(set(ours) | set(theirs), key=str):
            out += _differences(ours.get(k), theirs.get(k), f"{path}.{k}")
        return out
    return [] if ours == theirs else [f"{path}: the library's {ours!r}, the diagnosis' {theirs!r}"]


# ----------------------------------------------------------------------------- reading a library
class Library:
    """A library read from ``path`` (a folder with ``library.json``, or a curves-only ``.json.gz`` file)."""

    def __init__(self, path, manifest: dict, curves: dict | None):
        self.path = Path(path)
        self.manifest = manifest
        self._curves = curves  # curves-only: {key: result}; a folder: None (read from runs/ on demand)

    @property
    def form(self) -> str:
        return "folder" if self._curves is None else "curves only"

    @property
    def run_keys(self) -> set:
        return {r["key"] for r in self.manifest["runs"]}

    def result(self, key: str) -> dict | None:
        """The result of the run ``key`` (None: the library holds no such run)."""
        if self._curves is not None:
            return self._curves.get(key)
        path = self.path / "runs" / f"{key}.json"
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text())["result"]
        except (OSError, ValueError, KeyError) as exc:
            raise LibraryError(f"{path}: not a readable run of the library ({exc})") from None

    def specimen_bytes(self, forming_key: str) -> bytes | None:
        """A formed specimen of a folder library (None: none, or a curves-only library)."""
        if self._curves is not None:
            return None
        path = self.path / "specimens" / f"{forming_key}.npz"
        return path.read_bytes() if path.exists() else None

    def size_bytes(self) -> int:
        if self.path.is_file():
            return self.path.stat().st_size
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())

    def check(self, settings: dict, candidates=()) -> None:
        """Refuse (LibraryError) a diagnosis with other ``settings`` (:func:`library_settings`), other
        simulated ``candidates`` than the library's, or of another package version or RESULTS_VERSION."""
        m = self.manifest
        if m.get("package_version") != __version__:
            raise LibraryError(f"the library {self.path} was built by taichi_cbr {m.get('package_version')}, this is "
                               f"{__version__}: its runs may differ from this version's; build it again")
        if m.get("results_version") != RESULTS_VERSION:
            raise LibraryError(f"the library {self.path} holds results of RESULTS_VERSION {m.get('results_version')}, "
                               f"this package gives version {RESULTS_VERSION}: build it again")
        ours = _plain(settings)
        for name in SETTINGS:
            diff = _differences(m["settings"].get(name), ours.get(name), name)
            if diff:
                others = [d.partition(":")[0] for d in diff[1:]]
                more = (f" (and {', '.join(others[:3])}{', ...' if len(others) > 3 else ''})" if others else "")
                raise LibraryError(f"the library {self.path} was built with other {name} settings: {diff[0]}{more}; "
                                   f"diagnose with the library's settings (taichi-cbr library info {self.path}) or "
                                   f"build a library for these")
        held = set(m["candidates"])
        missing = [c.name for c in candidates if c.simulated and c.name not in held]
        if missing:
            raise LibraryError(f"the library {self.path} holds no runs of the candidate(s) {', '.join(missing)} (it "
                               f"holds {', '.join(held) or 'none'}): give --candidate for those it holds, or build "
                               f"it with these")

    def describe(self) -> list[str]:
        """What the library holds, a line each (``taichi-cbr library info``)."""
        m, s = self.manifest, self.manifest["settings"]
        p = s["params"]
        pen = s["penetration"]
        built = m.get("built", {})
        cpu = (built.get("made_with") or {}).get("cpu", {})
        failed = [r for r in m["runs"] if r.get("failure")]
        lines = [f"{self.path} ({self.form}, {self.size_bytes() / 1e6:.2f} MB)",
                 f"  specimen {s['specimen']['name']} (porosity {s['specimen']['porosity']:g}), preset "
                 f"{s['preset']['name']}, seeds {' '.join(map(str, s['seeds']))}"
                 + (f", null seeds {' '.join(map(str, s['null_seeds']))}" if s.get("null_seeds") else ""),
                 f"  baseline: contact model {p.get('contact_model')}, penetration speed "
                 f"{_speed_text(pen.get('speed_m_s'))}, crushing "
                 f"{'off' if s.get('crushing') is None else 'on'}",
                 f"  parameters: {_parameters_text(p)}",
                 "  candidates: " + (", ".join(f"{name} ({', '.join(f'{v:.3g}' for v in grid)})"
                                                for name, grid in m["candidates"].items()) or "none"),
                 f"  {len(m['runs'])} runs" + (f", {len(failed)} failed" if failed else "")
                 + f", {m.get('worker_s', 0.0):.0f} worker seconds",
                 f"  taichi_cbr {m['package_version']}, RESULTS_VERSION {m['results_version']}; built "
                 f"{built.get('date', '?')} on {cpu.get('model', '?')} (CPU level {cpu.get('level', '?')})"]
        return lines


def _parameters_text(params: dict) -> str:
    """The baseline's micro-parameters as the fields that differ from ``MicroParameters()``."""
    from taichi_cbr.lab.params import MicroParameters

    default = _plain(params_record(MicroParameters()))
    changed = [f"{k}={v}" for k, v in params.items() if default.get(k) != v]
    return "the defaults" + (f" except {', '.join(changed)}" if changed else "")


def _speed_text(speed_m_s) -> str:
    return "quasi-static" if speed_m_s is None else f"{speed_m_s * 1e3:g} mm/s"


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else (f"{seconds / 60:.0f} min" if seconds < 7200
                                                     else f"{seconds / 3600:.1f} h")


def open_library(path) -> Library:
    """The library at ``path``: a folder with ``library.json`` or a curves-only ``.json.gz`` file."""
    path = Path(path)
    try:
        if path.is_dir():
            if not (path / MANIFEST).exists():
                raise LibraryError(f"{path}: not a library (no {MANIFEST}; taichi-cbr library build writes one)")
            manifest, curves = json.loads((path / MANIFEST).read_text()), None
        elif path.is_file():
            with gzip.open(path, "rt") as f:
                data = json.load(f)
            if not isinstance(data, dict) or data.get("format") != LIBRARY_FORMAT:
                raise LibraryError(f"{path}: not a curves-only library (format {LIBRARY_FORMAT})")
            manifest, curves = data["manifest"], data["curves"]
        else:
            raise LibraryError(f"{path}: no such library (a folder or a .json.gz file)")
    except LibraryError:
        raise
    except (OSError, ValueError, KeyError) as exc:
        raise LibraryError(f"{path}: not a library folder, nor a curves-only library file that can be read "
                           f"({exc})") from None
    if manifest.get("format") != LIBRARY_FORMAT:
        raise LibraryError(f"{path}: not a library manifest (format {LIBRARY_FORMAT}, got {manifest.get('format')!r})")
    return Library(path, manifest, curves)


def shipped_libraries() -> list[Path]:
    """The curves-only libraries in the package data (``SHIPPED_DIR``), by name."""
    return sorted(SHIPPED_DIR.glob("*.json.gz")) if SHIPPED_DIR.is_dir() else []


def shipped_library_for(settings: dict, candidates) -> Library | None:
    """The first shipped library that holds every run of a diagnosis with ``settings``
    (:func:`library_settings`) and ``candidates`` (:meth:`Library.check` passes), else None."""
    for path in shipped_libraries():
        try:
            lib = open_library(path)
            lib.check(settings, candidates)
        except LibraryError:
            continue
        return lib
    return None


# ----------------------------------------------------------------------------- building one
def estimate_library(base: BaseSetup, jobs, n_workers: int, done_keys=frozenset()) -> dict:
    """Cost of the ``jobs`` not yet in ``done_keys`` (:func:`~taichi_cbr.lab.estimate.estimate_run`:
    good to a factor of about 2): runs and formings to do, worker seconds, wall seconds on ``n_workers``."""
    from taichi_cbr.lab.estimate import estimate_run

    runs = Runs(base, None, None, lambda _m: None)
    forming_s, pen_s, formings, n_runs = 0.0, 0.0, set(), 0
    for _label, setup, seed in jobs:
        run = runs.as_run(setup, seed)
        if run.key in done_keys:
            continue
        n_runs += 1
        est = estimate_run(run.spec, run.protocol, run.params, run.penetration)
        per_step = est.wall_time_s / max(est.steps, 1)
        pen_s += per_step * est.penetration_steps * (1.0 if run.crushing is None else 2.0)
        if run.forming.key not in formings:
            formings.add(run.forming.key)
            forming_s += per_step * est.forming_steps
    worker_s = forming_s + pen_s
    return {"runs": n_runs, "formings_at_most": len(formings), "worker_s": worker_s,
            "wall_s": worker_s / max(int(n_workers), 1)}


def _ledger_worker_s(folder: Path, keys: set) -> float:
    """Worker seconds the store's ledger records for simulations and formings of ``keys`` (every build)."""
    path = folder / "ledger.jsonl"
    total = 0.0
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                e = json.loads(line)
            except ValueError:
                continue
            if e.get("key") in keys and not e.get("from_disk") and e.get("failure") is None:
                total += float(e.get("worker_s") or 0.0)
    return total


def build_library(base: BaseSetup, seeds, candidates, out_dir, executor, *, null_seeds=(),
                  say: Callable[[str], None] | None = None) -> Library:
    """Run (or read from ``out_dir``'s store) every run a diagnosis of ``base`` on ``seeds`` with the
    ``candidates`` submits before its fit, and write the manifest ``out_dir/library.json``.

    Prints the cost estimate first and a line per run; a build stopped part way resumes from the
    store. Runs that fail are listed in the manifest (``failure``); a diagnosis that needs one says so.
    """
    say = say or _say_default
    out = Path(out_dir)
    if out.is_file():
        raise LibraryError(f"--out {out}: a file, not a library folder")
    jobs = diagnosis_jobs(base, seeds, candidates, null_seeds)
    if (out / MANIFEST).exists():
        try:
            before = json.loads((out / MANIFEST).read_text()).get("settings")
        except (OSError, ValueError):
            before = None
        if before != _plain(library_settings(base, seeds, null_seeds)):
            say(f"library: {out} held a library of other settings: its manifest is replaced (the runs it listed stay "
                f"in the folder's store)")
    runs = Runs(base, executor, out, say, study="library")
    keys = {(label, seed): runs.as_run(setup, seed).key for label, setup, seed in jobs}
    done = {k for k in keys.values() if (out / "runs" / f"{k}.json").exists()}
    est = estimate_library(base, jobs, executor.n_workers, done)

    say(f"library: {base.spec.name} · preset {base.protocol.name} · seeds {' '.join(map(str, seeds))} · "
        f"{len(jobs)} runs ({len(done)} already in {out}) · on {executor.describe()}")
    say(f"library: estimate: {est['runs']} runs and up to {est['formings_at_most']} formings to do, about "
        f"{_duration(est['worker_s'])} of worker time, {_duration(est['wall_s'])} of wall time "
        f"(good to a factor of about 2)")
    results = runs.run(jobs)
    run_rows, failed = [], 0
    for label, setup, seed in jobs:
        res = results[(label, seed)]
        row = {"label": label, "seed": int(seed), "key": keys[(label, seed)]}
        if isinstance(res, Exception):
            row["failure"] = f"{type(res).__name__}: {res}"
            failed += 1
        run_rows.append(row)
    formings = {runs.forming(setup, seed).key for _label, setup, seed in jobs}
    manifest = {"format": LIBRARY_FORMAT, "settings": _plain(library_settings(base, seeds, null_seeds)),
                "specimen_name": base.spec.name, "preset_name": base.protocol.name,
                "candidates": {c.name: vals for c, vals in
                               ((c, candidate_grids(base, [c])[c.name]) for c in candidates if c.simulated)},
                "candidate_names": [c.name for c in candidates],
                "candidate_labels": {c.name: [grid_label(c, v) for v in c.values(base)]
                                     for c in candidates if c.simulated},
                "runs": run_rows, "package_version": __version__, "results_version": RESULTS_VERSION,
                "built": {"date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                          "made_with": provenance(), "executor": executor.describe()},
                "worker_s": _ledger_worker_s(out, set(keys.values()) | formings),
                "estimate": est}
    write_json(out / MANIFEST, manifest)
    say(f"library: {len(jobs) - failed} of {len(jobs)} runs in {out}"
        + (f"; {failed} failed (listed in {MANIFEST})" if failed else ""))
    return Library(out, manifest, None)


def pack_library(folder, out_file) -> Path:
    """Write the curves-only form of the folder library ``folder`` to ``out_file`` (gzip JSON)."""
    lib = open_library(folder)
    if lib.form != "folder":
        raise LibraryError(f"{folder}: already a curves-only library")
    curves = {}
    for r in lib.manifest["runs"]:
        res = None if r.get("failure") else lib.result(r["key"])
        if res is not None:
            curves[r["key"]] = {k: res[k] for k in CURVE_KEYS if k in res}
    data = {"format": LIBRARY_FORMAT, "manifest": lib.manifest, "curves": curves}
    text = json.dumps(data, default=json_default, separators=(",", ":"))

    def write(tmp):
        with gzip.open(tmp, "wt", compresslevel=9) as f:
            f.write(text)

    return write_atomically(Path(out_file), write)


# ----------------------------------------------------------------------------- a diagnosis' runs from it
class LibraryRuns:
    """A diagnosis' runs (the interface of :class:`~taichi_cbr.studies.diagnosis_runs.Runs`) read from
    ``library``. A run the library lacks is a LibraryError naming it, unless ``simulate`` (a Runs)
    is given and ``may_simulate(label)`` says so (the confirmations at fitted values, asked for):
    those run through ``simulate``'s store, on the library's formed specimens where it has them."""

    def __init__(self, library: Library, base: BaseSetup, simulate: Runs | None = None,
                 may_simulate: Callable[[str], bool] = lambda _label: False):
        self.library, self.simulate, self.may_simulate = library, simulate, may_simulate
        self._keys = Runs(base, None, None, lambda _m: None)
        self.read: list[str] = []  # the labels of the runs read from the library

    @property
    def base(self) -> BaseSetup:
        return self._keys.base

    @base.setter
    def base(self, value: BaseSetup) -> None:
        self._keys.base = value
        if self.simulate is not None:
            self.simulate.base = value

    def _from_library(self, label_prefix: str | None) -> int:
        return sum(1 for label in self.read if label_prefix is not None and label.startswith(label_prefix))

    @property
    def counts(self) -> dict:
        c = dict(self.simulate.counts) if self.simulate is not None else {
            "simulations_run": 0, "simulations_from_disk": 0, "specimens_formed": 0, "specimens_from_disk": 0,
            "simulation_wall_s": 0.0}
        c["simulations_from_disk"] += len(self.read)
        c["simulations_from_library"] = len(self.read)
        return c

    def cost_of(self, label_prefix: str | None) -> dict:
        c = dict(self.simulate.cost_of(label_prefix)) if self.simulate is not None else {
            "simulations_run": 0, "simulations_from_disk": 0, "specimens_formed": 0, "simulation_wall_s": 0.0}
        c["simulations_from_disk"] += self._from_library(label_prefix)
        return c

    def form(self, label: str, setup, seeds) -> dict:
        raise LibraryError(f"{label}: a library holds runs, not specimens formed to a new target: a recorded porosity "
                           f"cannot be matched from it; diagnose without --library")

    def run(self, jobs) -> dict:
        jobs = list(jobs)
        out, missing = {}, []
        for label, setup, seed in jobs:
            res = self.library.result(self._keys.as_run(setup, seed).key)
            if res is None:
                missing.append((label, setup, int(seed)))
            else:
                out[(label, int(seed))] = res
                self.read.append(label)
        cannot = [(label, seed) for label, _setup, seed in missing
                  if self.simulate is None or not self.may_simulate(label)]
        if cannot:
            names = ", ".join(f"{label} on seed {seed}" for label, seed in cannot[:4])
            more = f" and {len(cannot) - 4} more" if len(cannot) > 4 else ""
            raise LibraryError(f"the library {self.library.path} holds no run of {names}{more}, and a diagnosis from a "
                               f"library runs no simulation: build the library with these (taichi-cbr library build), "
                               f"or diagnose without --library")
        if missing:
            for _label, setup, seed in missing:  # the library's specimens: no forming where it has them
                forming = self.simulate.forming(setup, seed)
                data = self.library.specimen_bytes(forming.key)
                if data is not None:
                    self.simulate.store.keep_specimen(forming, data)
            out.update(self.simulate.run(missing))
        return out
