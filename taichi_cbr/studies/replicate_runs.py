"""Parallel specimens: the same test on several seeds side by side, combined as the standard asks.

``run_parallel_specimens`` runs one virtual test per seed (each in its own folder
``specimen-<k>-seed-<seed>/`` under ``out_dir``, with every file a single run writes) through an
executor (the local pool or a Dask cluster), prints a line as each one finishes, and writes
``out_dir/result.json`` (format :data:`PARALLEL_FORMAT`): each specimen's CBR, forces, porosity
and dry density, and the combination of :func:`taichi_cbr.lab.parallel_specimens.combine`
(the mean, C_v, the rule applied and the rounded result).
"""

from __future__ import annotations

import time
from pathlib import Path

from taichi_cbr import __version__
from taichi_cbr.io.files import write_json
from taichi_cbr.io.provenance import provenance
from taichi_cbr.lab import parallel_specimens
from taichi_cbr.lab.parallel_specimens import PARALLEL_FORMAT
from taichi_cbr.studies.tasks import virtual_test_folder_task


def specimen_folder(out_dir, index: int, seed: int) -> Path:
    """The folder of parallel specimen ``index`` (0-based) of seed ``seed``."""
    return Path(out_dir) / f"specimen-{index + 1}-seed-{seed}"


def dry_density_g_cm3(result: dict) -> float:
    """A run's dry density [g/cm^3]: (1 - porosity) x particle density (the unscaled one: mass
    scaling is a numerical device, not a heavier stone)."""
    return (1.0 - float(result["forming"]["porosity"])) * float(result["specimen"]["density_kg_m3"]) / 1000.0


def run_parallel_specimens(spec, seeds, out_dir, *, executor, standard: str = "gbt50123", run_kwargs,
                           progress=print) -> dict:
    """Run the virtual test on each seed of ``seeds`` into its own folder and combine them.

    ``run_kwargs``: the keyword arguments of ``run_virtual_cbr`` other than the specimen, seed,
    folder and progress (preset, params, penetration, snapshots, ...), or a function of the
    seed that returns them (called here, not in the workers). Returns the dict written to
    ``out_dir/result.json``.
    """
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"the parallel specimens' seeds must differ, got {seeds}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    kwargs_for = run_kwargs if callable(run_kwargs) else (lambda seed: run_kwargs)
    futures = {executor.submit(virtual_test_folder_task, spec, seed, str(specimen_folder(out, k, seed)),
                               {**kwargs_for(seed), "standard": standard}): k
               for k, seed in enumerate(seeds)}
    done: dict[int, dict] = {}
    progress(f"{len(seeds)} parallel specimens (seeds {', '.join(map(str, seeds))}) on {executor.describe()}")
    for fut in executor.as_completed(list(futures)):
        k = futures[fut]
        done[k] = fut.result()
        r = done[k]["result"]
        progress(f"  specimen {k + 1} of {len(seeds)} (seed {seeds[k]}) done after {time.perf_counter() - t0:.0f} s: "
                 f"CBR {r['cbr']['cbr_percent']:.1f} %, porosity {r['forming']['porosity']:.3f}")
    specimens = []
    for k, seed in enumerate(seeds):
        r = done[k]["result"]
        specimens.append({
            "index": k + 1, "seed": seed, "folder": specimen_folder(out, k, seed).name,
            "cbr_percent": r["cbr"]["cbr_percent"], "cbr_2_5_percent": r["cbr"].get("cbr_2_5_percent"),
            "cbr_5_0_percent": r["cbr"].get("cbr_5_0_percent"), "governing_depth_mm": r["cbr"].get("governing_depth_mm"),
            "forces": r["forces"], "porosity": r["forming"]["porosity"], "dry_density_g_cm3": dry_density_g_cm3(r),
            "n_balls": r["forming"]["n_balls"], "notes": r["notes"], "summary": done[k]["summary"],
            "wall_s": r["times"]["total_wall_s"]})
    combined = parallel_specimens.combine([s["cbr_percent"] for s in specimens],
                                          [s["dry_density_g_cm3"] for s in specimens], standard)
    first = done[0]["result"]
    result = {
        "format": PARALLEL_FORMAT, "package": "taichi_cbr", "package_version": __version__, "made_with": provenance(),
        "specimen": first["specimen"], "preset": first["preset"], "seeds": seeds, "standard": standard,
        "specimens": specimens, "combined": combined.to_dict(),
        "parameters": first["parameters"], "executor": executor.describe(),
        "times": {"total_wall_s": time.perf_counter() - t0},
    }
    write_json(out / "result.json", result, indent=2)
    return result


def summary_lines(result: dict) -> list[str]:
    """The terminal's summary of parallel specimens."""
    seeds = result["seeds"]
    lines = [f"taichi-cbr {result['package_version']} · {result['specimen']['name']} · preset {result['preset']} · "
             f"{len(seeds)} parallel specimens, seeds {', '.join(map(str, seeds))}"]
    for s in result["specimens"]:
        lines.append(f"  specimen {s['index']} (seed {s['seed']}): CBR {s['cbr_percent']:.1f} % "
                     f"(at 2.5 mm {s['cbr_2_5_percent']:.1f} %, at 5 mm {s['cbr_5_0_percent']:.1f} %), porosity "
                     f"{s['porosity']:.3f}, dry density {s['dry_density_g_cm3']:.3f} g/cm3 · {s['folder']}/")
    lines += parallel_specimens.summary_lines(parallel_specimens.ParallelSpecimens(
        **{k: (tuple(v) if isinstance(v, list) else v) for k, v in result["combined"].items() if k != "rule_source"}))
    lines.append(f"  wall time {result['times']['total_wall_s']:.0f} s on {result['executor']}")
    return lines
