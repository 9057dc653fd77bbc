"""Concealed-effect suite for ``taichi-cbr diagnose``: plant effects in recordings, diagnose each, score the sets.

    python benchmarks/diagnosis_suite.py --purpose scoring --preset tiny --n 19 --out runs/diagnosis-suite
    python benchmarks/diagnosis_suite.py --purpose choosing --preset tiny --n 6 --seeds 1 2 --out runs/suite-smoke

Each recording is made with the tool itself on a specimen seed the diagnosis does not use: one case
of CASES at a magnitude drawn from its range, then read like a lab (every 0.5 mm,
lab_like_recording, a seating offset of 0-0.15 mm, 2 % multiplicative noise). The cases, drawn in
the order of CASES for i = 0, 1, ... (``--effects`` picks some):

* ``in-family``: a candidate's own effect inside its grid (rolling, seating, crushing, frame
  compliance, wall friction, Hertz contacts, a denser specimen);
* ``beyond-grid``: a candidate's effect at a magnitude outside its grid (rolling friction 0.6-0.9,
  seating 2.5-3.5 mm, wall friction 0.02-0.06);
* ``two-effects``: rolling friction and wall friction changed together;
* ``outside``: an effect the candidate table lacks: ball-ball friction 0.2-0.35 (0.5 in the
  baseline), twisting friction 0.1-0.3 (off), shear-to-normal stiffness ratio 0.3-0.5 (1), particle
  density 2000-2300 kg/m^3 (2700) (each formed and penetrated with it), a coarser or a finer grading
  than the diagnosis is told, a lab's own force offset (5-15 % of the curve's largest force added
  from the first reading on);
* ``lab-reading``: no effect, read every 1 mm with 5 % noise (a coarser, noisier lab);
* ``effect-free``: no effect.

No case plants a faster indenter: a lab's rate is fixed by its standard (the speed candidate stays
in the table as "the virtual test too fast"). The answer key (``answer_key.json``, in the form
benchmarks/score_diagnoses.py reads) is written apart; the recordings under ``recordings/`` carry
no hint. Every recording is diagnosed with the same seeds and one shared cache, and scored with
taichi_cbr/studies/scoring.py on a fixed denominator: a recording whose planting or diagnosis
fails counts as a miss. Each planted curve has a twin, the same specimen seed without the effect:
the chi^2 of their difference under the diagnosis' covariance says whether the planted change lies
beyond the seeds' scatter (P < 0.01). With --twins every twin is also read like a lab and
diagnosed as an effect-free recording. With --with-porosity each diagnosis is given its recorded
specimen's formed porosity (a planted density is then no effect). With --replicates R each
recording is R replicate specimens (seeds ``--recording-seed`` + i + k n, k = 0 .. R-1), each read
with its own offset and noise, and the diagnosis is given all R files.

Every draw (its seeds, preset, specimen, cases) is recorded in benchmarks/diagnosis_draws.json
before it runs, with its purpose: ``choosing`` (looked at while choosing settings: its scores are
no result) or ``scoring`` (a result). A draw whose seeds a scoring draw used is refused for
choosing; a scoring draw needs seeds no draw used (without --recording-seed / --draw-seed fresh
ones are taken); a rerun of a recorded draw is allowed with a warning. A rerun into the same --out
reuses every simulation.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

# the project's internals the suite uses, all here (the run cache and the lab curve may move): Runs runs every
# planted curve and its twin as one batch and gives each specimen's formed porosity, which the public
# taichi_cbr.studies.diagnosis.simulated_curves (one setup at a time, curves only) does not
from taichi_cbr.studies import signatures as _sig  # noqa: E402
from taichi_cbr.studies.lab_curve import lab_like_recording as _lab_like_recording  # noqa: E402
from taichi_cbr.studies.lab_curve import sample_curve as _sample_curve  # noqa: E402
from taichi_cbr.studies.diagnosis_runs import Runs as _Runs  # noqa: E402

from taichi_cbr.studies import scoring  # noqa: E402

LEDGER = os.path.join(REPO, "benchmarks", "diagnosis_draws.json")
PURPOSES = ("choosing", "scoring")
NUISANCE_SHIFT_MM = (0.0, 0.15)
NOISE_FRACTION = 0.02
STEP_MM = 0.5
#: the grading a "coarser" / "finer" case records on, for the grading the diagnosis is told
GRADING_NEIGHBOURS = {"single-4.75": {"coarser": "single-9.5"},
                      "single-9.5": {"coarser": "single-13.2", "finer": "single-4.75"},
                      "single-13.2": {"finer": "single-9.5"}}


@dataclass(frozen=True)
class Case:
    """One kind of planted recording: ``name``; ``group`` (module docstring); ``truth`` as the answer
    key says it (``none``, a candidate's name, ``a+b``, ``outside``); ``draws``: (parameter, low,
    high, log) per drawn magnitude; ``step_mm`` / ``noise``: how the lab reads it."""

    name: str
    group: str
    truth: str
    draws: tuple = ()
    step_mm: float = STEP_MM
    noise: float = NOISE_FRACTION


CASES = (
    Case("none", "effect-free", "none"),
    Case("rolling", "in-family", "rolling", (("rolling_friction", 0.05, 0.4, True),)),
    Case("ball_friction", "outside", "outside", (("ball_friction", 0.2, 0.35, False),)),
    Case("rolling+wall_friction", "two-effects", "rolling+wall_friction",
         (("rolling_friction", 0.3, 0.45, False), ("wall_friction", 0.2, 0.4, False))),
    Case("coarser_grading", "outside", "outside"),
    Case("force_offset", "outside", "outside", (("offset_fraction_of_max_force", 0.05, 0.15, False),)),
    Case("seating", "in-family", "seating", (("shift_mm", 0.5, 1.5, False),)),
    Case("twisting_friction", "outside", "outside", (("twisting_friction", 0.1, 0.3, False),)),
    Case("coarse_noisy_reading", "lab-reading", "none", step_mm=1.0, noise=0.05),
    Case("crushing", "in-family", "crushing", (("sigma0_Pa", 1e6, 5e6, True),)),
    Case("shear_ratio", "outside", "outside", (("ball_shear_ratio", 0.3, 0.5, False),)),
    Case("rolling_beyond_grid", "beyond-grid", "rolling", (("rolling_friction", 0.6, 0.9, False),)),
    Case("wall_friction", "in-family", "wall_friction", (("wall_friction", 0.1, 0.3, False),)),
    Case("particle_density", "outside", "outside", (("density_kg_m3", 2000.0, 2300.0, False),)),
    Case("frame_compliance", "in-family", "frame_compliance", (("stretch_at_max_force_mm", 0.5, 1.5, False),)),
    Case("seating_beyond_grid", "beyond-grid", "seating", (("shift_mm", 2.5, 3.5, False),)),
    Case("hertz", "in-family", "hertz", (("shear_modulus_Pa", 2e9, 2e10, True),)),
    Case("finer_grading", "outside", "outside"),
    Case("density", "in-family", "density", (("porosity_offset", -0.03, -0.015, False),)),
    Case("wall_friction_beyond_grid", "beyond-grid", "wall_friction", (("wall_friction", 0.02, 0.06, False),)),
)
CASE_BY_NAME = {c.name: c for c in CASES}


def _draw(rng, spec) -> float:
    _, lo, hi, log = spec
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi))


# ----------------------------------------------------------------------------- the ledger of draws
def read_ledger(path: str = LEDGER) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as fh:
        data = json.load(fh)
    return list(data.get("draws", []))


def write_ledger(draws: list[dict], path: str = LEDGER) -> None:
    """The ledger as JSON, one draw a line (small diffs)."""
    about = ("every draw of benchmarks/diagnosis_suite.py: its seeds and what it was used for (choosing: seen while "
             "choosing settings, no result; scoring: a result); the script refuses to choose with a scoring draw's "
             "seeds and gives scoring draws fresh seeds")
    lines = ",\n".join("  " + json.dumps(d) for d in draws)
    with open(path, "w") as fh:
        fh.write(f'{{"about": {json.dumps(about)},\n "draws": [\n{lines}\n]}}\n')


def _identity(entry: dict) -> tuple:
    return (entry["preset"], entry["specimen"], entry["draw_seed"], tuple(entry["recording_seeds"]),
            tuple(entry.get("cases") or ()))


def fresh_seeds(draws: list[dict]) -> tuple[int, int]:
    """A draw seed and a first recording seed no recorded draw used (the recording seeds above every used one)."""
    used_draw = [d["draw_seed"] for d in draws] or [0]
    used_rec = [s for d in draws for s in d["recording_seeds"]] or [0]
    return max(used_draw) + 1, max(max(used_rec) + 1, 1001)


def check_draw(entry: dict, draws: list[dict]) -> tuple[str | None, dict | None]:
    """``(refusal or None, the earlier identical draw or None)`` for ``entry`` against the ledger."""
    same = next((d for d in draws if _identity(d) == _identity(entry)), None)
    seeds = set(entry["recording_seeds"])
    if entry["purpose"] == "choosing":
        for d in draws:
            if d["purpose"] == "scoring" and (seeds & set(d["recording_seeds"]) or d["draw_seed"] == entry["draw_seed"]):
                return (f"draw {d['draw_id']} is recorded as scoring (its draw seed {d['draw_seed']} or recording seeds "
                        f"overlap); choosing with it would tune to its scores: take other seeds"), same
        return None, same
    if same is not None:
        return None, same
    for d in draws:
        if seeds & set(d["recording_seeds"]) or d["draw_seed"] == entry["draw_seed"]:
            return (f"a scoring draw needs seeds no draw used: draw {d['draw_id']} ({d['purpose']}) used draw seed "
                    f"{d['draw_seed']} and recording seeds {_ranges(d['recording_seeds'])}; leave --recording-seed "
                    f"and --draw-seed out for fresh ones"), None
    return None, None


def _ranges(seeds) -> str:
    seeds = sorted(set(seeds))
    out, start = [], None
    for i, s in enumerate(seeds):
        start = s if start is None else start
        if i + 1 == len(seeds) or seeds[i + 1] != s + 1:
            out.append(f"{start}" if start == s else f"{start}-{s}")
            start = None
    return ", ".join(out)


def _commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ----------------------------------------------------------------------------- planting
def planted_setup(case: Case, values: dict, base, told_specimen: str, preset: str):
    """The RunSetup that plants ``case`` (None: the baseline's curve, changed after the run)."""
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.specimen import default_porosity
    from taichi_cbr.studies.candidates import RunSetup, get_candidates
    from taichi_cbr.studies.pairs import pair_setup

    if case.group in ("effect-free", "lab-reading") or case.name in ("seating", "seating_beyond_grid",
                                                                      "frame_compliance", "force_offset"):
        return None
    if case.name.endswith("_grading"):
        other = GRADING_NEIGHBOURS[told_specimen][case.name.split("_")[0]]
        spec = named_specimen(other, porosity=default_porosity(other, preset))
        return RunSetup(spec, base.protocol, base.params, base.penetration, base.crushing, False)
    if case.group == "outside":  # another physics: formed and penetrated with it
        params = base.params.with_values(values)
        return RunSetup(base.spec, base.protocol, params, base.penetration, base.crushing, False)
    if case.group == "two-effects":
        rolling, wall = get_candidates(["rolling", "wall_friction"])
        return pair_setup(rolling, values["rolling_friction"], wall, values["wall_friction"], base)
    (value,) = values.values()
    return get_candidates([case.truth])[0].setup(value, base)


def _after_the_run(case: Case, values: dict, d, f):
    """The changes made to the simulated curve after the run (the lab effects)."""
    from taichi_cbr.lab.transforms import FrameCompliance, Seating

    if case.name in ("seating", "seating_beyond_grid"):
        return Seating(values["shift_mm"], 0.5).apply(d, f)
    if case.name == "frame_compliance":
        return FrameCompliance(values["stretch_at_max_force_mm"] / max(float(np.max(f)), 1e-9)).apply(d, f)
    if case.name == "force_offset":
        return d, f + values["offset_fraction_of_max_force"] * float(np.max(f))
    return d, f


def plant_all(planned, base, cache, executor, progress, told_specimen, preset):
    """The planted records (depth mm, force kN) of all recordings, before the lab's reading, each
    with its twin (the same specimen seed without the effect), run as one batch. ``planned``:
    [(case, values, seeds)]. Returns per recording a list over its seeds of ``((d, f), twin,
    porosity)``, or the Exception that stopped one of them (planting it failed)."""
    from taichi_cbr.studies.candidates import RunSetup

    plain = RunSetup(base.spec, base.protocol, base.params, base.penetration, base.crushing, True)
    jobs, setups = [], []
    for i, (case, values, seeds) in enumerate(planned):
        try:
            setup = planted_setup(case, values, base, told_specimen, preset)
        except Exception as exc:  # a value the registry refuses: this recording fails, the others run
            setups.append(exc)
            continue
        setups.append(setup)
        for seed in seeds:
            jobs.append((f"twin-{i}", plain, seed))
            if setup is not None:
                jobs.append((f"planted-{i}", setup, seed))
    res = _Runs(base, executor, cache, progress).run(jobs)
    out = []
    for i, (case, values, seeds) in enumerate(planned):
        if isinstance(setups[i], Exception):
            out.append(setups[i])
            continue
        replicates = []
        for seed in seeds:
            twin = res[(f"twin-{i}", seed)]
            planted = res.get((f"planted-{i}", seed), twin)
            bad = next((r for r in (twin, planted) if isinstance(r, Exception)), None)
            if bad is not None:
                replicates = bad
                break
            porosity = {"specimen_porosity": (twin.get("forming") or {}).get("porosity"),
                        "planted_specimen_porosity": (planted.get("forming") or {}).get("porosity")}
            twin = (np.asarray(twin["depth_mm"], float), np.asarray(twin["force_kN"], float))
            d, f = _after_the_run(case, values, np.asarray(planted["depth_mm"], float),
                                  np.asarray(planted["force_kN"], float))
            replicates.append(((d, f), twin, porosity))
        out.append(replicates)
    return out


def read_like_a_lab(curve, shift_mm: float, rng, step_mm: float = STEP_MM, noise: float = NOISE_FRACTION):
    """A simulated curve read as a lab reads it: seated ``shift_mm`` late, sampled every ``step_mm``
    (lab_like_recording), with ``noise`` multiplicative noise drawn from ``rng``."""
    from taichi_cbr.lab.transforms import Seating

    d, f = Seating(shift_mm, 0.0).apply(np.maximum(curve[0], 0.0), curve[1])
    d, f = np.concatenate([[0.0], d]), np.concatenate([[0.0], f])
    depth, force = _lab_like_recording(d, f, step_mm=step_mm)
    force = np.maximum(force * (1 + rng.normal(0, noise, force.size)), 0.0)
    force[0] = 0.0
    return depth, force


def write_replicates(out, stem, curves, first_rng, other_rng, case: Case):
    """Read every replicate curve like a lab (the first with ``first_rng``, the others with
    ``other_rng``) and write ``stem.csv``, ``stem-r2.csv``, ...; returns ``(paths, seating shifts)``."""
    from taichi_cbr.lab.recording import write_curve_csv

    paths, shifts = [], []
    for k, curve in enumerate(curves):
        rng = first_rng if k == 0 else other_rng
        shift = float(rng.uniform(*NUISANCE_SHIFT_MM))
        depth, force = read_like_a_lab(curve, shift, rng, case.step_mm, case.noise)
        paths.append(os.path.join(out, "recordings", f"{stem}.csv" if k == 0 else f"{stem}-r{k + 1}.csv"))
        write_curve_csv(paths[-1], depth, force)
        shifts.append(shift)
    return paths, shifts


def planted_change(result, planted, twin, window_mm: float) -> dict:
    """How far the planted effect moves the curve, in the diagnosis' own units: chi^2 of the change
    (planted curve minus its twin at the counted depths; with replicates, the mean of the planted
    curves minus the mean of the twins) under the diagnosis' covariance, and its tail probability
    with n degrees of freedom. ``beyond_scatter``: P < 0.01, the level at which the diagnosis itself
    calls a misfit more than the scatter."""
    at = np.asarray(result.data["recording"]["counted_depths_mm"], float)
    env = _sig.seed_envelope(at, np.asarray(result.data["baseline"]["per_seed_kN"], float))
    noise = np.asarray(result.data["baseline"]["noise_kN"], float)
    f_twin = np.mean([_sample_curve(np.asarray(d), np.asarray(f), at, window_mm) for d, f in twin], axis=0)
    f_planted = np.mean([_sample_curve(np.asarray(d), np.asarray(f), at, window_mm) for d, f in planted], axis=0)
    cov = _sig.covariance(env, noise, level_ratio=_sig.level_ratio(env, f_twin))
    chi2 = _sig.chi2(f_planted - f_twin, cov)
    p = _sig.chi2_tail(chi2, at.size)
    return {"chi2": chi2, "n": int(at.size), "tail_probability": p, "beyond_scatter": bool(p < 0.01),
            "rms_change_percent": float(100 * np.sqrt(np.mean((f_planted - f_twin) ** 2)) / max(np.mean(f_twin), 1e-12))}


# ----------------------------------------------------------------------------- main
def _baseline_prior(text: str):
    """``--baseline-prior``: a number, or ``equal`` (every hypothesis class the same mass)."""
    if text == "equal":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a prior mass in (0, 1) or 'equal'") from None


def _parser():
    from taichi_cbr.lab.gradation import NAMED_SPECIMENS
    from taichi_cbr.studies.candidates import candidate_names
    from taichi_cbr.studies.diagnosis import HELD_OUT_RULES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--purpose", required=True, choices=PURPOSES,
                    help="what the draw is for (recorded in benchmarks/diagnosis_draws.json): choosing settings "
                         "(its scores are no result) or scoring")
    ap.add_argument("--preset", default="tiny", choices=("paper", "fast", "tiny"))
    ap.add_argument("--specimen", default="single-4.75", choices=NAMED_SPECIMENS,
                    help="the specimen the diagnosis is told (single-4.75: the smoothest curves of the tiny preset)")
    ap.add_argument("--speed", type=float, default=50.0, metavar="MM_PER_S",
                    help="indenter speed of every run, planted and diagnosed alike (0: the preset's quasi-static "
                         "default, about 15x the steps)")
    ap.add_argument("--n", type=int, default=len(CASES), help="number of recordings (cases drawn in the order of CASES)")
    ap.add_argument("--effects", nargs="+", choices=tuple(CASE_BY_NAME), help="cases to plant (default all)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="the diagnosis' seeds")
    ap.add_argument("--candidates", nargs="+", choices=candidate_names(),
                    help="the diagnosis' candidates (default: the default set, docs/diagnosis.md section 3; all: every "
                         "candidate; DiagnosisConfig.candidates)")
    ap.add_argument("--no-confirm", action="store_true",
                    help="do not confirm the set's members by simulation (DiagnosisConfig.confirm = False)")
    ap.add_argument("--recording-seed", type=int, help="specimen seed of the first recording (default: fresh)")
    ap.add_argument("--draw-seed", type=int, help="seed of the magnitudes, offsets and noise (default: fresh)")
    ap.add_argument("--out", default="runs/diagnosis-suite")
    ap.add_argument("--workers", type=int, default=1, help="local pool size (0: this process)")
    ap.add_argument("--threads", type=int, default=1, help="CPU threads per simulation")
    ap.add_argument("--held-out-rule", default="max", choices=HELD_OUT_RULES,
                    help="how the held-out seeds set the threshold (DiagnosisConfig.held_out_rule)")
    ap.add_argument("--baseline-prior", type=_baseline_prior, default=None, metavar="P",
                    help="the baseline's prior mass among the hypothesis classes (DiagnosisConfig.baseline_prior; "
                         "default: the diagnosis' default; 'equal': every class the same mass, as draws 7-10)")
    ap.add_argument("--null-seeds", type=int, nargs="*", default=[],
                    help="seeds of effect-free specimens that set the thresholds (DiagnosisConfig.null_seeds)")
    ap.add_argument("--twins", action="store_true",
                    help="also diagnose each planted recording's effect-free twin (its specimen seed without the "
                         "effect, read with its own offset and noise) as an effect-free recording")
    ap.add_argument("--replicates", type=int, default=1, metavar="R",
                    help="replicate specimens per recording (the same effect on R specimen seeds; the diagnosis gets "
                         "the R files)")
    ap.add_argument("--with-porosity", action="store_true",
                    help="give each diagnosis the recorded specimen's formed porosity, as a lab measures it "
                         "(DiagnosisConfig.recorded_porosity): density is then no candidate and no effect")
    ap.add_argument("--note", default="", help="a line recorded with the draw in the ledger")
    return ap


def main(argv=None) -> int:
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.penetration import PenetrationConfig
    from taichi_cbr.lab.specimen import default_porosity, get_protocol
    from taichi_cbr.studies.candidates import BaseSetup
    from taichi_cbr.studies.diagnosis import DiagnosisConfig, diagnose
    from taichi_cbr.studies.executor import get_executor

    ap = _parser()
    args = ap.parse_args(argv)
    if args.replicates < 1:
        ap.error(f"--replicates must be at least 1, got {args.replicates}")
    if args.n < 1:
        ap.error(f"--n must be at least 1, got {args.n}")
    cases = [CASE_BY_NAME[e] for e in args.effects] if args.effects else list(CASES)
    grading = GRADING_NEIGHBOURS.get(args.specimen, {})
    missing = [c.name for c in cases if c.name.endswith("_grading") and c.name.split("_")[0] not in grading]
    if missing and args.effects:
        ap.error(f"{', '.join(missing)}: no such grading beside {args.specimen} (GRADING_NEIGHBOURS)")
    cases = [c for c in cases if c.name not in missing]

    draws = read_ledger()
    n_seeds = args.n * args.replicates
    fresh_draw, fresh_recording = fresh_seeds(draws)
    draw_seed = fresh_draw if args.draw_seed is None else args.draw_seed
    first = fresh_recording if args.recording_seed is None else args.recording_seed
    recording_seeds = list(range(first, first + n_seeds))
    if set(args.seeds) & set(recording_seeds):
        ap.error("the recordings' seeds must differ from the diagnosis' seeds")
    if set(args.null_seeds) & (set(args.seeds) | set(recording_seeds)):
        ap.error("the null seeds must differ from the diagnosis' seeds and the recordings' seeds")
    planned_cases = [cases[i % len(cases)].name for i in range(args.n)]
    entry = {"draw_id": f"draw-{len(draws) + 1:04d}", "purpose": args.purpose, "draw_seed": draw_seed,
             "recording_seeds": recording_seeds, "preset": args.preset, "specimen": args.specimen,
             "cases": planned_cases, "replicates": args.replicates, "diagnosis_seeds": args.seeds,
             "settings": {"speed_mm_s": args.speed, "candidates": args.candidates, "confirm": not args.no_confirm,
                          "held_out_rule": args.held_out_rule, "null_seeds": args.null_seeds, "twins": args.twins,
                          "with_porosity": args.with_porosity, "baseline_prior": args.baseline_prior},
             "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%MZ"), "commit": _commit(),
             "out": args.out, "status": "started", "note": args.note}
    refusal, same = check_draw(entry, draws)
    if refusal:
        print(f"diagnosis_suite: {refusal}", file=sys.stderr)
        return 2
    if same is not None:
        entry["rerun_of"] = same["draw_id"]
        print(f"suite: WARNING: this draw was run before ({same['draw_id']}, {same['purpose']}, {same['date']}, "
              f"commit {same['commit']}): a rerun is no new draw", flush=True)
    draws.append(entry)
    write_ledger(draws)
    print(f"suite: {entry['draw_id']} ({args.purpose}): draw seed {draw_seed}, recording seeds "
          f"{_ranges(recording_seeds)}, recorded in {os.path.relpath(LEDGER, REPO)}", flush=True)

    variant = "" if args.held_out_rule == "max" else f"-{args.held_out_rule}"
    variant += "-null" if args.null_seeds else ""
    variant += "-twins" if args.twins else ""
    variant += "-porosity" if args.with_porosity else ""
    variant += f"-r{args.replicates}" if args.replicates > 1 else ""
    variant += "" if args.baseline_prior is None else f"-b{args.baseline_prior}"
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "recordings"), exist_ok=True)
    cache = os.path.join(out, "cache")
    spec = named_specimen(args.specimen, porosity=default_porosity(args.specimen, args.preset))
    pen = PenetrationConfig(speed_m_s=args.speed * 1e-3 if args.speed > 0 else None)
    base = BaseSetup(spec, get_protocol(args.preset), MicroParameters(), pen)
    rng = np.random.default_rng(draw_seed)
    executor = get_executor(None, args.workers, threads_per_task=args.threads)
    key, rows, t0 = {}, [], time.perf_counter()
    planted = {}  # recording name -> (planted curves, twin curves)
    try:
        planned = []
        for i, name in enumerate(planned_cases):  # every magnitude first, then every reading's offset and noise
            case = CASE_BY_NAME[name]
            values = {p[0]: _draw(rng, p) for p in case.draws}
            planned.append((case, values, [first + i + k * args.n for k in range(args.replicates)]))
        print(f"suite: planting {len(planned)} recordings (each with its effect-free twin)", flush=True)
        curves = plant_all(planned, base, cache, executor,
                           lambda m: print(m.replace("diagnose:", "suite: planting:"), flush=True),
                           args.specimen, args.preset)
        rng_replicates = np.random.default_rng([draw_seed, 2])  # replicate k > 0: the first is the recording of R = 1
        recordings = []
        for i, ((case, values, seeds), planted_curves) in enumerate(zip(planned, curves)):
            stem = f"rec-{i:02d}"
            truth = "none" if args.with_porosity and case.name == "density" else case.truth
            entry_key = {"truth": truth, "group": case.group, "case": case.name, "values": values,
                         "specimen_seeds": seeds}
            key[stem] = entry_key
            if isinstance(planted_curves, Exception):  # e.g. a specimen that cannot be formed: a miss
                entry_key["error"] = f"planting failed: {type(planted_curves).__name__}: {planted_curves}"
                print(f"suite: {stem}: planting {case.name} failed ({entry_key['error']}); it counts as a miss",
                      flush=True)
                continue
            paths, shifts = write_replicates(out, stem, [c[0] for c in planted_curves], rng, rng_replicates, case)
            planted[stem] = ([c[0] for c in planted_curves], [c[1] for c in planted_curves])
            porosity = {name: float(np.mean([c[2][name] for c in planted_curves]))
                        if all(c[2][name] is not None for c in planted_curves) else None
                        for name in ("specimen_porosity", "planted_specimen_porosity")}
            entry_key.update(nuisance_seating_shifts_mm=shifts, step_mm=case.step_mm, noise_fraction=case.noise,
                             **porosity)
            recordings.append((stem, paths))
            print(f"suite: planted {stem}: {case.name}"
                  + "".join(f" {k} = {v:.3g}" for k, v in values.items())
                  + f" (seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})", flush=True)
        if args.twins:  # drawn from their own streams, after every recording: the recordings stay the same
            rng_twins = np.random.default_rng([draw_seed, 1])
            rng_twin_replicates = np.random.default_rng([draw_seed, 3])
            for stem, _ in [r for r in recordings if key[r[0]]["truth"] != "none"]:
                name = "twin-" + stem[len("rec-"):]
                twins = planted[stem][1]
                paths, shifts = write_replicates(out, name, twins, rng_twins, rng_twin_replicates, CASE_BY_NAME["none"])
                planted[name] = (twins, twins)
                key[name] = {"truth": "none", "group": "twin", "case": "none", "values": {}, "twin_of": stem,
                             "specimen_seeds": key[stem]["specimen_seeds"], "nuisance_seating_shifts_mm": shifts,
                             "specimen_porosity": key[stem]["specimen_porosity"],
                             "planted_specimen_porosity": key[stem]["specimen_porosity"]}
                recordings.append((name, paths))
        t_plant = time.perf_counter() - t0
        diagnoses = {}
        config = dict(seeds=tuple(args.seeds), held_out_rule=args.held_out_rule, null_seeds=tuple(args.null_seeds),
                      candidates=tuple(args.candidates) if args.candidates else None, confirm=not args.no_confirm,
                      **({} if args.baseline_prior is None else
                         {"baseline_prior": None if args.baseline_prior == "equal" else args.baseline_prior}))
        for name, paths in recordings:
            t1 = time.perf_counter()
            try:
                res = diagnose(paths, spec, preset=args.preset, penetration=pen, executor=executor,
                               config=DiagnosisConfig(**config, recorded_porosity=key[name]["planted_specimen_porosity"]
                                                      if args.with_porosity else None),
                               out_dir=os.path.join(out, f"diagnoses{variant}", name), store_dir=cache,
                               progress=lambda m: None)
            except Exception as exc:  # a diagnosis that fails is a miss, not dropped
                key[name]["error"] = f"diagnosis failed: {type(exc).__name__}: {exc}"
                print(f"suite: {name}: {key[name]['error']}; it counts as a miss", flush=True)
                continue
            diagnoses[name] = res.data
            change = planted_change(res, *planted[name], DiagnosisConfig().window_mm)
            key[name]["beyond_scatter"] = change["beyond_scatter"] if key[name]["truth"] != "none" else None
            c = res.data["counts"]
            rows.append({"recording": name, "case": key[name]["case"], "truth": key[name]["truth"],
                         "verdict": res.verdict, "message": res.message, "planted_change": change,
                         "explanations": [{"name": h["name"], "probability": h["probability"],
                                           "fitted": h["fitted"]} for h in res.data["explanations"]],
                         "rmse_before_percent": res.data["rmse_before_percent"],
                         "rmse_after_percent": res.data["rmse_after_percent"],
                         "simulations_run": c["simulations_run"], "specimens_formed": c["specimens_formed"],
                         "wall_s": time.perf_counter() - t1})
            print(f"suite: {name}: planted {key[name]['case']} -> {res.message}", flush=True)
    except BaseException:
        entry["status"] = "stopped"
        write_ledger(draws)
        raise
    finally:
        executor.close()

    with open(os.path.join(out, "answer_key.json"), "w") as fh:
        json.dump(key, fh, indent=2, default=float)
    scores = scoring.score_diagnoses(scoring.read_answer_key(key), diagnoses)
    print()
    print(format_changes(rows, key))
    print(scoring.format_scores(scores))
    diag_wall = sum(r["wall_s"] for r in rows)
    print(f"cost: planting {t_plant:.0f} s; diagnoses {diag_wall:.0f} s, "
          f"{sum(r['simulations_run'] for r in rows)} simulations run and "
          f"{sum(r['specimens_formed'] for r in rows)} specimens formed over all recordings (shared cache)")
    if args.purpose == "choosing":
        print("(a choosing draw: these numbers choose settings at most; they are no result)")
    suite_name = f"suite{variant}.json"
    with open(os.path.join(out, suite_name), "w") as fh:
        json.dump({"draw": entry, "scores": scores, "rows": rows, "answer_key": key,
                   "planting_wall_s": t_plant, "diagnosis_wall_s": diag_wall}, fh, indent=2, default=float)
    entry["status"] = "finished"
    write_ledger(draws)
    print(f"\n{suite_name} and answer_key.json in {out}; score them again with "
          f"python benchmarks/score_diagnoses.py --key {os.path.join(args.out, 'answer_key.json')} "
          f"{os.path.join(args.out, 'diagnoses' + variant)}")
    return 0


def format_changes(rows: list[dict], key: dict) -> str:
    """Per diagnosed recording: the planted change (twin test) and the verdict."""
    lines = ["planted change (chi2 of planted minus twin under the diagnosis' covariance, beyond at P < 0.01):"]
    for r in rows:
        ch = r["planted_change"]
        values = ", ".join(f"{k} = {v:.3g}" for k, v in key[r["recording"]]["values"].items())
        lines.append(f"  {r['recording']}: {r['case']}{f' ({values})' if values else ''}: change "
                     f"{ch['rms_change_percent']:.1f} % rms, chi2 {ch['chi2']:.1f} over {ch['n']} depths "
                     f"(P = {ch['tail_probability']:.2g}){' beyond' if ch['beyond_scatter'] else ' within'}; "
                     f"{r['verdict']}; RMSE {r['rmse_before_percent']:.1f} -> {r['rmse_after_percent']:.1f} %")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
