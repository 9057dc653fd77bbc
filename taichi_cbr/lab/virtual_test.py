"""The whole virtual CBR test: form (or load) a specimen, penetrate it, write the outputs.

``run_virtual_cbr(...)`` writes into ``out_dir``:

* ``manifest.json`` - written first: the run id, the configuration and its key, the attempts
  (:mod:`taichi_cbr.io.run_folder`: outputs of another configuration are moved to
  ``superseded/<run id>/`` first, and every output carries the run id),
* ``specimen.npz`` - checkpoint of the formed specimen (reusable with ``--specimen-file``),
* ``forming_layer<k>.npz`` - checkpoint after each formed layer: running the same command
  again after an interruption resumes after the last finished layer,
* ``curve.csv``    - ``depth_mm,force_kN`` of the push (binned every 0.02 mm; parameters as # comments),
  then ``time_s,segment,surcharge_heave_mm,base_force_kN``; with segments
  (``PenetrationConfig.segments``) their rows follow, ``segment`` 1, 2, ... (docs/outputs.md),
* ``result.json``  - CBR values and forces, specimen summary, every parameter, seed, version;
  written last, so that its presence means the run finished,
* ``curve.png``    - force-depth plot with the 2.5 / 5 mm points and the standard curve,
* ``forming.gif``, ``penetration.gif``, ``specimen.png``, ``section.png`` unless snapshots are off,
* with ``export="vtk"``: ``vtk/*.pvd`` time series for ParaView and the tables below; with
  ``export="tables"`` only ``steps.csv``, ``balls_final.csv`` / ``.npz`` and ``export.json``
  (see :mod:`taichi_cbr.io.export`).
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.lab import registry
from taichi_cbr.lab.cbr import STANDARDS, compute_cbr
from taichi_cbr.io.checkpoint import load_checkpoint, save_checkpoint
from taichi_cbr.lab.gradation import SpecimenSpec
from taichi_cbr.lab.params import MicroParameters
from taichi_cbr.lab.penetration import PenetrationConfig, curve_table, force_at_depth, run_penetration
from taichi_cbr.lab.segments import measure_lines
from taichi_cbr.lab.recording import write_curve_csv
from taichi_cbr.lab.specimen import FormingProtocol, form_specimen, get_protocol, scaled_spec
from taichi_cbr.io.files import publish
from taichi_cbr.io.files import write_json
from taichi_cbr.io.provenance import provenance, provenance_line

NOT_A_PREDICTION = ("preset 'tiny' uses a mould of half the diameter, no vibration and mass scaling x100: "
                    "its CBR is a smoke test, not a prediction")


@dataclass
class VirtualTestOutcome:
    out_dir: Path
    result: dict
    curve_depth_mm: np.ndarray
    curve_force_kN: np.ndarray
    files: dict


def plot_curve(path: Path, depth_mm, force_kN, cbr, title: str, standard: str = "gbt50123",
               segments=()) -> None:
    """The push's force-depth curve with the CBR points and the standard curve; ``segments``:
    (label, depth_mm, force_kN) of the segments after the push, drawn thinner."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    std = STANDARDS[standard]
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    ax.plot(depth_mm, force_kN, color="#1f4e79", lw=1.4, label="virtual test")
    for k, (label, d, f) in enumerate(segments, start=1):
        ax.plot(d, f, lw=0.9, color=f"C{k % 10}", label=f"segment {k}: {label}")
    if cbr.seating_applied:
        ax.plot(cbr.corrected_depth_mm + cbr.seating_offset_mm, cbr.corrected_force_kN, ":", color="#1f4e79",
                lw=1, label=f"seating-corrected (offset {cbr.seating_offset_mm:.2f} mm)")
    std_force = [p * cbr.piston_area_mm2 * 1e-6 for p in std.standard_pressures_kPa]  # on the run's piston
    top = float(np.max(force_kN)) if len(force_kN) else 0.0
    off_scale = 0.0 < top < 0.2 * std_force[-1]
    std_label = f"standard (CBR 100 %, {std.name})"
    if off_scale:
        std_label += "\noff scale: " + ", ".join(f"{f:.2f} kN at {d:g} mm" for d, f in zip(std.depths_mm, std_force))
    ax.plot([0.0] + list(std.depths_mm), [0.0] + std_force, "--", color="#999999", label=std_label)
    for d, f, c in ((std.depths_mm[0], cbr.force_2_5_kN, cbr.cbr_2_5_percent),
                    (std.depths_mm[1], cbr.force_5_0_kN, cbr.cbr_5_0_percent)):
        if f is not None:
            ax.plot([d + cbr.seating_offset_mm], [f], "o", color="#c0392b")
            ax.annotate(f"{d:g} mm: {f:.2f} kN, CBR {c:.1f} %", (d + cbr.seating_offset_mm, f),
                        textcoords="offset points", xytext=(6, 6), fontsize=8)
    ax.set_xlabel("penetration depth (mm)")
    ax.set_ylabel("penetration force (kN)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    if off_scale:  # a weak curve: its own scale, the standard runs off the top
        ax.set_ylim(0.0, 1.25 * top)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".png")
    os.close(fd)
    fig.savefig(tmp)
    plt.close(fig)
    publish(tmp, path)


def _apply_ball_parameters(sim, snap, class_labels, params: MicroParameters, stored: MicroParameters) -> None:
    """Give a loaded specimen other ball stiffness (the penetration-stage calibration); the
    friction is set by :func:`_set_run_friction`."""
    from taichi_cbr.lab.gradation import table3_stiffness

    lower_mm = [float(label.split("-")[0]) for label in class_labels]
    k = params.ball_stiffness_N_per_m
    if k != stored.ball_stiffness_N_per_m or params.ball_shear_ratio != stored.ball_shear_ratio:
        if k is None:
            per_class = [table3_stiffness(d) for d in lower_mm]
        elif isinstance(k, (int, float)):
            per_class = [float(k)] * len(lower_mm)
        else:
            per_class = [float(k.get(d, k.get(str(d), table3_stiffness(d)))) for d in lower_mm]
        kn = np.asarray(per_class)[np.asarray(snap["ball_class"], dtype=int)]
        sim.set_ball_parameters(kn=kn, ks=kn * params.ball_shear_ratio)


def _set_run_friction(sim, params: MicroParameters) -> list[float]:
    """Give every ball the run's friction (``params.ball_friction``) unless all have it already
    (a specimen formed with FormingProtocol.forming_friction has it back from forming; one
    loaded from a file may have been formed with other parameters). Returns the distinct
    friction values on the balls afterwards."""
    friction = sim.snapshot()["ball_friction"]
    if np.any(friction != params.ball_friction):
        sim.set_ball_parameters(friction=params.ball_friction)
        friction = sim.snapshot()["ball_friction"]
    return sorted({float(mu) for mu in friction})


def _parameter_sources(params: MicroParameters, given, otherwise: str) -> dict:
    """``{name: "user" or otherwise}`` for every micro-parameter and contact-model parameter of ``params``."""
    names = [k for k in params.to_dict() if k != "contact_parameters"] + list(params.contact)
    return {name: "user" if name in given else otherwise for name in names}


def _check_formed_specimen(path, meta) -> None:
    """Refuse a checkpoint that is not a formed specimen (a layer checkpoint, another file's metadata)."""
    from taichi_cbr.io.checkpoint import CheckpointError
    from taichi_cbr.engine.snapshot_check import FORMED_SPECIMEN_KEYS

    if isinstance(meta, dict) and "layer" in meta and "key" in meta:
        raise CheckpointError(
            f"--specimen-file {path}: a checkpoint of forming layer {meta['layer']} (of an unfinished forming), not a "
            "formed specimen: give the run's specimen.npz, or run the forming command again into that folder to "
            "finish the specimen")
    missing = [k for k in FORMED_SPECIMEN_KEYS if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise CheckpointError(f"--specimen-file {path}: a checkpoint without the formed specimen's {', '.join(missing)}: "
                              "give a specimen.npz written by 'taichi-cbr run'")
    try:
        FormingProtocol(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["protocol"].items()})
        MicroParameters.from_dict(meta["params"])
        float(meta["forming"]["mould_radius_m"])
        list(meta["forming"]["classes"])
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise CheckpointError(f"--specimen-file {path}: its forming metadata is damaged ({type(exc).__name__}: {exc}); "
                              "form the specimen again") from None


SEED_SCATTER_FILE = "seed_scatter.json"  # in the package data: measured CBR of seeds 1-3, default settings


def measured_seed_scatter(specimen_name: str, protocol, params: MicroParameters, penetration, crushing,
                          standard: str, porosity: float | None) -> dict | None:
    """The measured CBR of seeds 1-3 for this specimen and preset (package data
    :data:`SEED_SCATTER_FILE`), when the run uses the settings they were measured with: the
    default physics, porosity, protocol and penetration, no crushing, GB/T 50123. None otherwise."""
    import json
    from importlib import resources

    try:
        table = json.loads(resources.files("taichi_cbr").joinpath("data", SEED_SCATTER_FILE).read_text())
    except (OSError, ValueError):
        return None
    entry = table.get(f"{specimen_name}|{protocol.name}")
    if entry is None or crushing is not None or standard != "gbt50123":
        return None
    from taichi_cbr.lab.specimen import default_porosity

    defaults = (params == MicroParameters() and (penetration or PenetrationConfig()) == PenetrationConfig()
                and protocol == get_protocol(protocol.name)
                and porosity == default_porosity(specimen_name, protocol.name))
    return entry if defaults else None


def _check_given_density(specimen_file, meta, params: MicroParameters, params_given) -> None:
    """A density given for a formed specimen must be the one its stored masses were formed at."""
    stored = MicroParameters.from_dict(meta["params"])
    if "density_kg_m3" in params_given and params.density_kg_m3 != stored.density_kg_m3:
        raise ValueError(f"--density {params.density_kg_m3:g} cannot change the formed specimen of "
                         f"--specimen-file {specimen_file} (its balls were formed at {stored.density_kg_m3:g} "
                         "kg/m^3, the masses are stored): drop --density, or form a new specimen")


def run_virtual_cbr(spec: SpecimenSpec | None, *, preset: str | FormingProtocol = "fast",
                    params: MicroParameters | None = None, seed: int = 1, out_dir="runs/cbr",
                    penetration: PenetrationConfig | None = None, specimen_file=None, snapshots: bool = True,
                    snapshot_interval_s: float | None = None, frame_size: tuple[int, int] = (800, 600),
                    standard: str = "gbt50123", progress: bool = True,
                    arch: str = "cpu", threads: int | None = None, export: str | None = None,
                    crushing=None, estimate: dict | None = None, params_given=None) -> VirtualTestOutcome:
    """Run the virtual CBR test and write its outputs; see the module docstring.

    ``crushing``: a :class:`~taichi_cbr.engine.crushing.CrushingConfig` to crush balls during the
    penetration (:func:`~taichi_cbr.lab.penetration.run_penetration`); its counts go into
    ``result.json`` (``penetration.crushing``) and the per-step table (``crushed_balls``).

    ``params_given``: the names of the :class:`MicroParameters` fields the user gave (the CLI's
    flags); None = every field when ``params`` is given, none when it is not. With a
    ``specimen_file`` the given fields replace the file's values (ball stiffness and friction,
    wall stiffness and friction, on the mould too) and the others keep the file's; a given
    density other than the file's is refused (it is in the stored ball masses).
    ``result.json`` records under ``parameter_sources`` where each value came from: ``user``,
    ``specimen file`` or ``default``.
    """
    from taichi_cbr.engine.simulation import Simulation

    from taichi_cbr.io.run_folder import claim_run_folder, file_sha256

    out = Path(out_dir)
    protocol = get_protocol(preset) if isinstance(preset, str) else preset
    base_fields = [k for k in MicroParameters().to_dict() if k != "contact_parameters"]
    if params_given is None:
        params_given = set(base_fields) if params is not None else set()
    params_given = set(params_given)
    params = params or MicroParameters()
    unknown = params_given - set(base_fields) - set(params.contact)
    if unknown:
        raise ValueError(f"params_given names no parameter of MicroParameters or of contact model "
                         f"{params.contact_model!r}: {sorted(unknown)}")
    if specimen_file is not None and Path(specimen_file).resolve().parent == out.resolve():
        raise ValueError(f"--out {out} is the folder of --specimen-file {specimen_file}: the new run's outputs would "
                         "replace those of the run that formed it; give another --out")
    config = {"specimen": None if spec is None else asdict(spec), "preset": asdict(protocol),
              "params": params.to_dict(), "params_given": sorted(params_given), "seed": seed,
              "penetration": (penetration or PenetrationConfig()).key_record(),
              "standard": standard, "arch": arch,
              "specimen_file": None if specimen_file is None else {"path": str(specimen_file),
                                                                   "sha256": file_sha256(specimen_file)}}
    if specimen_file is not None:  # refused before the folder is claimed: an earlier run's outputs stay in place
        snap, meta = load_checkpoint(specimen_file)  # read once: checked here, used below
        _check_formed_specimen(specimen_file, meta)
        _check_given_density(specimen_file, meta, params, params_given)
    claim = claim_run_folder(out, config)
    t_start = time.perf_counter()
    observer = None
    snapshot_warning = None
    if snapshots:
        from taichi_cbr.io.render import RenderingUnavailable, SnapshotObserver, check_rendering_available

        try:
            check_rendering_available()
            from taichi_cbr.io.render import RenderOptions

            observer = SnapshotObserver(out, snapshot_interval_s or 0.02,
                                        options=RenderOptions(window_size=tuple(frame_size)))
        except RenderingUnavailable as exc:
            snapshot_warning = f"snapshots off: {exc}"
            print(f"taichi-cbr: warning: {snapshot_warning}")
    exporter = None
    if export is not None:
        from taichi_cbr.io.export import EXPORT_CHOICES, Exporter

        if export not in EXPORT_CHOICES:
            raise ValueError(f"export must be one of {EXPORT_CHOICES} or None, got {export!r}")
        exporter = Exporter(out, snapshot_interval_s or 0.02, vtk=export == "vtk",  # completed at the end
                            metadata={"preset": protocol.name, "seed": seed, "parameters": {"micro": params.to_dict()}})
    from taichi_cbr.io.export import combine_observers

    stage_observer = combine_observers(observer, exporter)
    files = {}
    if specimen_file is not None:
        forming = meta["forming"]
        protocol_dict = meta["protocol"]
        protocol = FormingProtocol(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in protocol_dict.items()})
        stored = MicroParameters.from_dict(meta["params"])
        given = {k: (getattr(params, k) if k in base_fields else params.contact[k]) for k in params_given}
        params = stored.with_values(given)
        sources = _parameter_sources(params, params_given, "specimen file")
        spec_info = meta["specimen"]
        if given.keys() & {"wall_stiffness_N_per_m", "wall_friction"}:  # the mould and base take them too
            used = np.array([bool(r) for r in snap["body_roles"]])
            for key, value in (("body_kn", params.wall_stiffness_N_per_m), ("body_ks", params.wall_stiffness_N_per_m),
                               ("body_friction", params.wall_friction)):
                snap[key] = np.where(used, value, np.asarray(snap[key], dtype=float))
        sim = Simulation.from_snapshot(snap, protocol.engine_config(params), arch=arch, threads=threads,
                                       facet_capacity=len(snap["facet_body"]) + 600)
        _apply_ball_parameters(sim, snap, forming["classes"], params, stored)
        seed = meta.get("seed", seed)
        files["specimen_checkpoint"] = str(specimen_file)
        forming_wall = 0.0
    else:
        if spec is None:
            raise ValueError("give a specimen (spec) or a specimen_file")
        sources = _parameter_sources(params, params_given, "default")
        sim, forming_result = form_specimen(spec, protocol, params, seed, observer=stage_observer, progress=progress,
                                            arch=arch, threads=threads, checkpoint_dir=out, run_id=claim.run_id)
        forming = forming_result.to_dict()
        forming_wall = forming_result.wall_time_s
        sspec = scaled_spec(spec, protocol)
        spec_info = {"name": spec.name, "gradation": {"name": spec.gradation.name, "sieve_mm": list(spec.gradation.sieve_mm),
                                                     "passing_percent": list(spec.gradation.passing_percent)},
                     "porosity_target": spec.porosity, "diameter_m": sspec.diameter_m, "height_m": sspec.height_m,
                     "density_kg_m3": spec.density_kg_m3}
        meta = {"forming": forming, "protocol": asdict(protocol), "params": params.to_dict(), "specimen": spec_info,
                "seed": seed, "package_version": __version__, "run_id": claim.run_id, "made_with": provenance()}
        path = save_checkpoint(out / "specimen.npz", sim.snapshot(), meta)
        files["specimen_checkpoint"] = str(path)
    pen_cfg = penetration or PenetrationConfig()
    pen_cfg = replace(pen_cfg, scale=protocol.diameter_scale)
    wall = dict(kn=params.wall_stiffness_N_per_m, ks=params.wall_stiffness_N_per_m, friction=params.wall_friction)
    if observer is not None:
        observer.still("specimen", sim.snapshot(), caption=f"{spec_info['name']} · formed specimen")
    penetration_friction = _set_run_friction(sim, params)  # before the surcharge
    reference = sim.positions().copy()
    if exporter is not None:
        exporter.set_reference(reference)
    pen = run_penetration(sim, pen_cfg, mould_radius_m=forming["mould_radius_m"], wall_params=wall,
                          observer=stage_observer, progress=progress, crushing=crushing)
    for renumbering in pen.renumberings:  # crushed balls: the ids changed
        reference = renumbering.carry_positions(reference)
    if exporter is not None:
        snap_end = sim.snapshot()
        if exporter.vtk:
            exporter.write_frame(snap_end, movie="penetration", stage="penetration",
                                 caption=f"penetration · depth {pen.depth_mm[-1]:.2f} mm · end")
        files["steps_csv"] = str(exporter.write_steps(pen.table))
        files["balls_final_csv"], files["balls_final_npz"] = (str(p) for p in exporter.write_balls(snap_end))
    curve = curve_table(pen, 0.02)
    first = curve["segment"] == 0
    depth, force = curve["depth_mm"][first], curve["force_kN"][first]
    cbr = compute_cbr(depth, force, standard=standard, piston_diameter_mm=pen_cfg.indenter_diameter_m * 1e3)
    notes = claim.notes() + list(cbr.notes)
    if forming.get("resumed_from_layer"):
        notes.insert(0, f"resumed: an earlier attempt of this run was interrupted; forming went on after layer "
                        f"{forming['resumed_from_layer']} (forming_layer{forming['resumed_from_layer']}.npz)")
    if snapshot_warning:
        notes.append(snapshot_warning)
    if protocol.name == "tiny":
        notes.append(NOT_A_PREDICTION)
    if protocol.density_scaling != 1.0:
        notes.append(f"particle masses scaled x{protocol.density_scaling:g} (quasi-static mass scaling)")
    if pen.inertial_number > 1e-2:
        notes.append(f"inertial number {pen.inertial_number:.2e} is ten times the quasi-static bound 1e-3: the result "
                     "is rate-dominated (much of the force is the balls' inertia) and is not the material's CBR; run "
                     "at the default --speed or slower")
    elif pen.inertial_number > 1e-3:
        notes.append(f"inertial number {pen.inertial_number:.2e} is above the usual quasi-static bound 1e-3: check "
                     "that half the --speed gives the same curve (at the default it did for gradation one, fast "
                     "preset: +5 % at 5 mm)")
    elif math.isnan(pen.inertial_number):
        notes.append("no force on the indenter at 5 mm: the specimen gave way (inertial number undefined)")
    if pen.static_fraction < 0.5:
        notes.append(f"with the indenter held still for {pen_cfg.hold_time_s * 1e3:g} ms the force fell from "
                     f"{pen.moving_force_kN:.3f} to {pen.held_force_kN:.3f} kN ({pen.static_fraction * 100:.0f} % held): the "
                     "specimen creeps under the indenter, so the curve is its resistance to penetration at this "
                     "speed, not a load it carries at rest")
    notes.extend(f"segment {seg['segment']} ({seg['label']}): {note}" for seg in pen.segments for note in seg["notes"])
    notes.extend(surcharge_stage_notes(pen.stages))
    notes.extend(surcharge_notes(pen.surcharge_check))
    render_seconds = None
    if observer is not None:
        from taichi_cbr.io.render import RenderOptions

        snap = sim.snapshot()
        observer.still("section_8mm", snap, options=RenderOptions(section=True, color_by="displacement", camera="side",
                                                                window_size=tuple(frame_size)),
                       caption=f"section at {pen_cfg.max_depth_mm:g} mm · displacement", reference_positions=reference)
        for p in observer.finish():
            files[Path(p).stem + "_movie"] = str(p)
        render_seconds = observer.seconds_per_frame
    forces = {f"force_at_{d:g}_mm_kN": force_at_depth(pen.depth_mm, pen.force_kN, d) for d in (2.5, 5.0, 8.0)}
    result = {
        "package": "taichi_cbr", "package_version": __version__,
        "run": {"run_id": claim.run_id, "config_key": claim.config_key, "attempt": claim.attempt,
                "resumed": claim.resumed, "superseded": None if claim.moved_aside is None else str(claim.moved_aside)},
        "specimen": spec_info, "preset": protocol.name, "seed": seed,
        "cbr": {k: v for k, v in cbr.to_dict().items() if k not in ("corrected_depth_mm", "corrected_force_kN")},
        "forces": forces,
        "penetration": {**pen.summary(), "ball_friction": penetration_friction},
        "forming": forming,
        "parameter_sources": sources,
        "parameters": {"protocol": asdict(protocol), "micro": params.to_dict(), "penetration": asdict(pen_cfg),
                       "crushing": crushing.to_dict() if crushing is not None else None,
                       "engine": sim.config.to_dict(), "dt_s": sim.dt, "standard": standard,
                       "arch": arch, "threads": threads, "snapshots": snapshots, "registry": registry.parameter_table(
                           params, {**registry.declared_values(protocol),
                                    **(registry.declared_values(crushing) if crushing is not None else {})},
                           sources=sources)},
        "estimate": estimate,
        "times": {"forming_wall_s": forming_wall, "penetration_wall_s": pen.wall_time_s,
                  "total_wall_s": time.perf_counter() - t_start, "render_s_per_frame": render_seconds},
        "notes": notes,
        "made_with": provenance(),
        "seed_scatter": None if spec is None else measured_seed_scatter(
            spec.name, protocol, params, penetration, crushing, standard, spec.porosity),
    }
    comments = {"package": f"taichi_cbr {__version__}", "run_id": claim.run_id, "specimen": spec_info["name"],
                "preset": protocol.name,
                "seed": seed, "cbr_percent": f"{cbr.cbr_percent:.2f}", "standard": standard,
                "made_with": provenance_line()}
    if pen.segments:
        comments["segments"] = " ".join([f"0=push:{pen_cfg.max_depth_mm:g}mm"]
                                        + [f"{seg['segment']}={seg['label']}" for seg in pen.segments])
    write_curve_csv(out / "curve.csv", curve["depth_mm"], curve["force_kN"], header_comments=comments,
                    columns={k: v for k, v in curve.items() if k not in ("depth_mm", "force_kN")})
    files["curve_csv"] = str(out / "curve.csv")
    plot_curve(out / "curve.png", depth, force, cbr,
               f"{spec_info['name']} · preset {protocol.name} · seed {seed} · CBR {cbr.cbr_percent:.1f} %", standard,
               segments=[(seg["label"], curve["depth_mm"][curve["segment"] == seg["segment"]],
                          curve["force_kN"][curve["segment"] == seg["segment"]]) for seg in pen.segments])
    files["curve_png"] = str(out / "curve.png")
    if exporter is not None:
        for p in exporter.finish({k: result[k] for k in ("specimen", "preset", "seed", "parameters")}):
            files[f"{p.stem}_pvd"] = str(p)
        files["export_json"] = str(out / "export.json")
    result["files"] = files
    write_json(out / "result.json", result, indent=2)
    return VirtualTestOutcome(out, result, depth, force, files)


def surcharge_stage_notes(stages: list) -> list[str]:
    """A note when the surcharge ring had not settled at its stress when the indenter started
    (the surcharge stage's record: ``held`` false)."""
    for st in stages:
        if isinstance(st, dict) and st.get("stage") == "surcharge" and st.get("held") is False:
            return [f"the surcharge ring had not settled when the indenter started: its mean stress over the last "
                    f"{st.get('stress_averaged_over_s', 0.0) * 1e3:.1f} ms was {st.get('stress_Pa', 0.0) / 1e3:.3f} kPa "
                    f"after {st.get('sim_time_s', 0.0) * 1e3:.0f} ms of settling (the penetration's own surcharge "
                    "check follows)"]
    return []


def surcharge_notes(check: dict) -> list[str]:
    """A note when the surcharge was not held within its tolerance (penetration.check_surcharge)."""
    if not check or check.get("held", True):
        return []
    w = check["worst_window"]
    where = (f"during segment {w['segment']} ({w['label']})" if "segment" in w else
             "during the hold" if w.get("hold") else f"over {w['from_mm']:.1f}-{w['to_mm']:.1f} mm")
    return [f"the surcharge was not held: its mean stress {where} was {w['mean_Pa'] / 1e3:.3f} kPa against "
            f"{check['target_Pa'] / 1e3:.3f} kPa ({check['worst_error']:.0%} off, tolerance {check['tolerance']:.0%}); "
            "the ring is kicked by the specimen (a slower --speed holds it better)"]


def summary_lines(outcome: VirtualTestOutcome) -> list[str]:
    r = outcome.result
    c = r["cbr"]
    f = r["forces"]
    fm = r["forming"]
    t = r["times"]
    pen = r["penetration"]
    lines = [
        f"taichi-cbr {r['package_version']} · {r['specimen']['name']} · preset {r['preset']} · seed {r['seed']}",
        f"  CBR {c['cbr_percent']:.1f} % (at 2.5 mm {c['cbr_2_5_percent']:.1f} %, at 5 mm "
        + (f"{c['cbr_5_0_percent']:.1f} %" if c['cbr_5_0_percent'] is not None else "n/a")
        + f"; governing {c['governing_depth_mm']:g} mm; seating offset {c['seating_offset_mm']:.2f} mm)",
        f"  force at 2.5 / 5 / 8 mm: {f['force_at_2.5_mm_kN']:.3f} / {f['force_at_5_mm_kN']:.3f} / "
        f"{f['force_at_8_mm_kN']:.3f} kN",
        f"  specimen: {fm['n_balls']} balls, porosity {fm['porosity']:.3f} (target {fm['target_porosity']:.3f}), "
        f"coordination {fm['coordination_number']:.2f}; compaction by {fm.get('compaction', 'stress')}"
        + ("" if fm.get("forming_friction") is None else f", forming friction {fm['forming_friction']:g}"),
        f"  penetration speed {pen['speed_m_s'] * 1e3:.3g} mm/s, inertial number "
        + ("undefined" if pen["inertial_number"] is None else f"{pen['inertial_number']:.1e}")
        + ("" if pen["static_fraction"] is None else f", static fraction {pen['static_fraction']:.2f}")
        + f"; time step {r['parameters']['dt_s']:.2e} s",
        *([f"  surcharge {pen['surcharge_check']['mean_Pa'] / 1e3:.3f} kPa on average (target "
           f"{pen['surcharge_check']['target_Pa'] / 1e3:.3f} kPa), every {pen['surcharge_check']['window_mm']:g} mm "
           f"within {pen['surcharge_check']['worst_error']:.1%}: "
           + ("held" if pen['surcharge_check']['held'] else "NOT held")] if pen.get("surcharge_check") else []),
        f"  wall time: forming {t['forming_wall_s']:.1f} s, penetration {t['penetration_wall_s']:.1f} s, "
        f"total {t['total_wall_s']:.1f} s" + (f", {t['render_s_per_frame']:.2f} s per frame"
                                               if t.get("render_s_per_frame") else ""),
    ]
    lines += ["  " + line for line in measure_lines(pen.get("segments") or [])]
    crushed = pen.get("crushing")
    if crushed:
        lines.append(f"  crushing: {crushed['crushed_balls']} balls crushed in {crushed['crushing_events']} of "
                     f"{crushed['checks']} checks ({crushed['balls_before']} -> {crushed['balls_after']} balls, "
                     f"{crushed['wall_s']:.1f} s)")
    scatter = r.get("seed_scatter")
    if scatter:
        cbrs = " / ".join(f"{v:.1f}" for v in scatter["cbr_percent"].values())
        lines.append(f"  other seeds: seeds {', '.join(scatter['cbr_percent'])} gave CBR {cbrs} % ({scatter['measured']}); "
                     "another seed, or this seed with other versions of taichi or numpy, lands within that scatter")
    if r.get("made_with"):
        lines.append(f"  made with: {provenance_line(r['made_with'])}")
    lines += [f"  note: {n}" for n in r["notes"]]
    lines.append(f"  outputs in {outcome.out_dir}/")
    return lines
