"""What makes a virtual specimen bear like crushed stone: density x contact model, stiffness, seeds.

    python benchmarks/crushed_stone_study.py --stage a [--out runs/crushed_stone] [--workers 2]
    python benchmarks/crushed_stone_study.py --stage b
    python benchmarks/crushed_stone_study.py --stage c --finalists linear rolling-0.15
    python benchmarks/crushed_stone_study.py --table        # every stage found on disk, markdown + figure

Each stage is a sweep (taichi_cbr.studies.sweep) run through the executor (local pool, or a Dask
cluster with --scheduler), so a stage that is interrupted resumes from its task files:

(a) density (``loose``: the frictional forming of the paper, ball friction 0.5 throughout, at the
    porosities of :data:`LOOSE_POROSITY`; ``dense``: ball friction 0 while forming, :data:`DENSE_POROSITY`) x contact (linear; rolling with
    mu_r 0.05, 0.1, 0.15, 0.2, 0.4; hertz) at Table 3 stiffness on single-9.5 and gradation one, seed 1.
    Each specimen is formed once with the linear model and penetrated with each contact model.
(b) ball stiffness 2e5, 2e6, 2e7, 2e8 N/m for the linear model and the
    rolling default, dense, each specimen formed at its own stiffness (as the paper did).
(c) seeds 1, 2, 3 for the finalists (dense, Table 3).

Writes ``<out>/<stage>/sweep.csv`` per stage (the stages share the formed specimens of
``<out>/specimens``) and, with --table, ``<out>/study.md`` (F at 2.5 / 5 /
8 mm, CBR, linearity R^2 over 1-8 mm, static fraction, seed-to-seed coefficient of variation, wall
time) and ``<out>/study.png`` (the curves against the CBR 100 % standard curve).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SPECIMENS = ("single-9.5", "gradation-one")
#: target porosity (eq. 17) of the dense specimens, ball friction 0 while forming (preset fast)
DENSE_POROSITY = {"single-9.5": 0.42, "gradation-one": 0.41}
#: target porosity of the loose specimens: the lowest the frictional forming reaches (docs/porosities.md)
LOOSE_POROSITY = {"single-9.5": 0.50, "gradation-one": 0.49}
#: contact variants of stage (a): label -> task values
CONTACTS = {
    "linear": {"contact_model": "linear"},
    "rolling-0.05": {"contact_model": "rolling", "rolling_friction": 0.05},
    "rolling-0.1": {"contact_model": "rolling", "rolling_friction": 0.1},
    "rolling-0.15": {"contact_model": "rolling", "rolling_friction": 0.15},
    "rolling-0.2": {"contact_model": "rolling", "rolling_friction": 0.2},
    "rolling-0.4": {"contact_model": "rolling", "rolling_friction": 0.4},
    "hertz": {"contact_model": "hertz"},
}
STIFFNESSES = (2e5, 2e6, 2e7, 2e8)
#: stage (b) per specimen (gradation one at 2e8 N/m takes a 4.5x shorter time step than at Table 3:
#: about 15 minutes of forming and penetration on 2 cores with fast)
STAGE_B_STIFFNESSES = {"single-9.5": STIFFNESSES, "gradation-one": STIFFNESSES}
SEEDS = (1, 2, 3)


def density_values(specimen: str, density: str) -> dict:
    if density == "loose":
        return {"porosity": LOOSE_POROSITY[specimen], "forming_friction": None}
    return {"porosity": DENSE_POROSITY[specimen], "forming_friction": 0.0}


def stage_tasks(stage: str, preset: str, finalists=(), rolling_default: str = "rolling-0.15",
                contacts=tuple(CONTACTS), densities=("loose", "dense")) -> list[dict]:
    from taichi_cbr.studies.sweep import SWEEP_AXES

    tasks = []
    if stage == "a":
        for specimen in SPECIMENS:
            for density in densities:
                for label, contact in ((c, CONTACTS[c]) for c in contacts):
                    tasks.append({**SWEEP_AXES, "specimen": specimen, "preset": preset,
                                  **density_values(specimen, density), **contact,
                                  "form_with": {"contact_model": "linear"}})
    elif stage == "b":
        for specimen in SPECIMENS:
            for label in ("linear", rolling_default):
                for k in STAGE_B_STIFFNESSES[specimen]:
                    # formed at its own stiffness (lubricated linear spheres, shared by both contact models)
                    tasks.append({**SWEEP_AXES, "specimen": specimen, "preset": preset,
                                  **density_values(specimen, "dense"), **CONTACTS[label], "ball_stiffness": k,
                                  "form_with": {"contact_model": "linear", "ball_stiffness": k}})
    elif stage == "c":
        for specimen in SPECIMENS:
            for label in finalists:
                for seed in SEEDS:
                    tasks.append({**SWEEP_AXES, "specimen": specimen, "preset": preset, "seed": seed,
                                  **density_values(specimen, "dense"), **CONTACTS[label],
                                  "form_with": {"contact_model": "linear"}})
    else:
        raise ValueError(f"unknown stage {stage!r}")
    return tasks


def contact_label(task: dict) -> str:
    for label, contact in CONTACTS.items():
        if all(task.get(k) == v for k, v in contact.items()) and (
                task.get("contact_model") != "rolling" or task.get("rolling_friction") == contact.get("rolling_friction")):
            return label
    return str(task.get("contact_model"))


def density_label(task: dict) -> str:
    return "dense" if task.get("forming_friction") == 0.0 else "loose"


def _rows(out: Path):
    from taichi_cbr.studies.sweep import linearity_r2, read_task_file

    rows = []
    for stage in ("a", "b", "c"):
        for path in sorted((out / stage / "tasks").glob("*.json")) if (out / stage / "tasks").exists() else []:
            rec = read_task_file(path)
            if rec is None or rec.get("status") != "ok":
                continue
            t, r = rec["task"], rec["result"]
            cbr = r.get("cbr") or {}
            rows.append({
                "stage": stage, "specimen": t["specimen"], "density": density_label(t), "contact": contact_label(t),
                "stiffness": "Table 3" if t.get("ball_stiffness") is None else f"{t['ball_stiffness']:.0e}",
                "seed": t["seed"], "porosity": r["forming"]["porosity"],
                "coordination": r["forming"].get("coordination_number"),
                "F2.5": r["forces_kN"]["2.5"], "F5": r["forces_kN"]["5"], "F8": r["forces_kN"]["8"],
                "cbr": cbr.get("cbr_percent"), "r2": linearity_r2(r["depth_mm"], r["force_kN"]),
                "static": r["penetration"].get("static_fraction"),
                "forming_s": r["forming"]["wall_time_s"], "penetration_s": r["penetration"]["wall_time_s"],
                "curve": (r["depth_mm"], r["force_kN"]),
            })
    return rows


def _fmt(v, spec="{:.3g}"):
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else spec.format(v)


def write_table(out: Path) -> str:
    rows = _rows(out)
    lines = ["| stage | specimen | density | contact | k [N/m] | seed | porosity | coord. | F 2.5 / 5 / 8 mm [kN] | "
             "CBR [%] | R² 1-8 mm | static | CV of F5 | forming / penetration [s] |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    groups = {}
    for r in rows:
        groups.setdefault((r["specimen"], r["density"], r["contact"], r["stiffness"]), []).append(r)
    for r in sorted(rows, key=lambda r: (r["stage"], r["specimen"], r["density"], r["contact"], r["stiffness"], r["seed"])):
        same = groups[(r["specimen"], r["density"], r["contact"], r["stiffness"])]
        f5 = np.array([g["F5"] for g in same], dtype=float)
        cv = float(f5.std(ddof=1) / f5.mean()) if len({g["seed"] for g in same}) > 1 and f5.mean() > 0 else None
        lines.append(f"| {r['stage']} | {r['specimen']} | {r['density']} | {r['contact']} | {r['stiffness']} | {r['seed']} | "
                     f"{_fmt(r['porosity'], '{:.3f}')} | {_fmt(r['coordination'], '{:.2f}')} | "
                     f"{_fmt(r['F2.5'])} / {_fmt(r['F5'])} / {_fmt(r['F8'])} | {_fmt(r['cbr'])} | "
                     f"{_fmt(r['r2'], '{:.2f}')} | {_fmt(r['static'], '{:.2f}')} | {_fmt(cv, '{:.2f}')} | "
                     f"{_fmt(r['forming_s'], '{:.0f}')} / {_fmt(r['penetration_s'], '{:.0f}')} |")
    text = "\n".join(lines) + "\n"
    (out / "study.md").write_text(text)
    _plot(out / "study.png", rows)
    return text


def _plot(path: Path, rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_cbr.lab.cbr import STANDARD_CRUSHED_STONE_CURVE_MM_KN

    fig, axes = plt.subplots(1, len(SPECIMENS), figsize=(6 * len(SPECIMENS), 4.5), squeeze=False)
    std = np.array(STANDARD_CRUSHED_STONE_CURVE_MM_KN)
    colours = dict(zip(CONTACTS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, specimen in zip(axes[0], SPECIMENS):
        drawn = set()
        for r in sorted(rows, key=lambda r: (r["density"], list(CONTACTS).index(r["contact"])
                                             if r["contact"] in CONTACTS else 99)):
            key = (r["density"], r["contact"])
            if r["specimen"] != specimen or r["stage"] not in ("a", "c") or r["seed"] != 1 or key in drawn:
                continue
            drawn.add(key)
            d, f = r["curve"]
            ax.plot(d, f, lw=1.4 if r["density"] == "dense" else 0.8, color=colours.get(r["contact"]),
                    ls="-" if r["density"] == "dense" else ":", label=f"{r['density']} {r['contact']}")
        ax.plot(std[:, 0], std[:, 1], "ko--", label="CBR 100 % standard curve")
        ax.set_yscale("log")
        ax.set_xlim(0, 8.5)
        ax.set_xlabel("depth [mm]")
        ax.set_ylabel("force [kN]")
        ax.set_title(f"{specimen} · Table 3 stiffness · seed 1")
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stage", choices=("a", "b", "c"))
    ap.add_argument("--table", action="store_true", help="write study.md and study.png from what is on disk")
    ap.add_argument("--out", default="runs/crushed_stone")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--finalists", nargs="+", default=["linear", "rolling-0.15"], choices=tuple(CONTACTS))
    ap.add_argument("--rolling-default", default="rolling-0.15", choices=tuple(CONTACTS))
    ap.add_argument("--contacts", nargs="+", default=list(CONTACTS), choices=tuple(CONTACTS),
                    help="stage a: the contact variants to run (default all)")
    ap.add_argument("--densities", nargs="+", default=["loose", "dense"], choices=("loose", "dense"),
                    help="stage a: the densities to run (default both)")
    ap.add_argument("--specimens", nargs="+", default=list(SPECIMENS), choices=SPECIMENS,
                    help="only these specimens (default both)")
    ap.add_argument("--stiffnesses", type=float, nargs="+", default=None,
                    help="stage b: only these ball stiffnesses [N/m] (default all)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None)
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.stage:
        from taichi_cbr.studies.executor import get_executor
        from taichi_cbr.studies.sweep import run_sweep

        tasks = stage_tasks(args.stage, args.preset, args.finalists, args.rolling_default, args.contacts,
                            args.densities)
        tasks = [t for t in tasks if t["specimen"] in args.specimens
                 and (args.stiffnesses is None or t["ball_stiffness"] in args.stiffnesses)]
        with get_executor(args.scheduler, args.workers) as executor:
            result = run_sweep(tasks, out / args.stage, executor, store_dir=out / "store")
        print(json.dumps({"stage": args.stage, "tasks": len(tasks), "run": result.executed,
                          "from_disk": result.from_disk, "failed": result.failed, "wall_s": round(result.wall_s, 1)}))
    if args.table or not args.stage:
        print(write_table(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
