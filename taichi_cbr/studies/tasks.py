"""The tasks every study submits to an executor: form a specimen, penetrate a formed one,
run a whole virtual test; and checkpoints as bytes to ship between processes.

Module-level functions of plain arguments that return plain Python data (lists, dicts,
bytes), so that a local process pool or a Dask cluster can run them. The run store
(:mod:`taichi_cbr.studies.run_store`) submits them for every study.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from taichi_cbr import __version__


# ----------------------------------------------------------------------------- checkpoints as bytes
def checkpoint_to_bytes(snapshot: dict, metadata: dict | None = None) -> bytes:
    """A checkpoint file (see :mod:`taichi_cbr.io.checkpoint`) as bytes, to ship between processes."""
    from taichi_cbr.io.checkpoint import save_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        path = save_checkpoint(Path(tmp) / "specimen.npz", snapshot, metadata)
        return path.read_bytes()


def checkpoint_from_bytes(data: bytes) -> tuple[dict, dict]:
    """``(snapshot, metadata)`` from :func:`checkpoint_to_bytes` output (or a checkpoint file's bytes)."""
    from taichi_cbr.io.checkpoint import load_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "specimen.npz"
        path.write_bytes(data)
        return load_checkpoint(path)


# ----------------------------------------------------------------------------- task functions
def _protocol(preset):
    from taichi_cbr.lab.specimen import get_protocol

    return get_protocol(preset) if isinstance(preset, str) else preset


def form_specimen_task(spec, preset, params, seed: int) -> dict:
    """Form one specimen; returns ``{"checkpoint": bytes, "forming": dict, "wall_s": float}``."""
    from taichi_cbr.lab.specimen import form_specimen, scaled_spec

    t0 = time.perf_counter()
    protocol = _protocol(preset)
    sim, result = form_specimen(spec, protocol, params, seed, progress=False)
    sspec = scaled_spec(spec, protocol)
    meta = {"forming": result.to_dict(), "protocol": asdict(protocol), "params": params.to_dict(),
            "specimen": {"name": spec.name, "porosity_target": spec.porosity, "diameter_m": sspec.diameter_m,
                         "height_m": sspec.height_m, "density_kg_m3": spec.density_kg_m3},
            "seed": seed, "package_version": __version__}
    return {"checkpoint": checkpoint_to_bytes(sim.snapshot(), meta), "forming": result.to_dict(),
            "wall_s": time.perf_counter() - t0}


def put_ball_parameters(sim, spec, params) -> None:
    """Give every ball of a formed specimen the kn, ks and friction of ``params``: kn per size class
    of ``spec`` (a stiffness mapping, or Table 3), ks = kn x ``ball_shear_ratio``, the ball friction."""
    classes = spec.size_classes(stiffness=params.ball_stiffness_N_per_m, friction=params.ball_friction)
    cls = np.asarray(sim.snapshot()["ball_class"], dtype=int)
    kn = np.array([c.kn_N_per_m for c in classes])[cls]
    sim.set_ball_parameters(kn=kn, ks=kn * params.ball_shear_ratio, friction=params.ball_friction)


def _penetrate(sim, spec, protocol, params, mould_radius_m: float, penetration, crushing=None) -> dict:
    """Surcharge and penetration of the formed specimen ``sim``, its balls given ``params`` first
    (:func:`put_ball_parameters`: a no-op on a specimen just formed with them)."""
    from taichi_cbr.lab.penetration import PenetrationConfig, binned_curve, force_at_depth, run_penetration

    t0 = time.perf_counter()
    put_ball_parameters(sim, spec, params)
    cfg = replace(penetration or PenetrationConfig(), scale=protocol.diameter_scale)
    wall = dict(kn=params.wall_stiffness_N_per_m, ks=params.wall_stiffness_N_per_m, friction=params.wall_friction)
    pen = run_penetration(sim, cfg, mould_radius_m=mould_radius_m, wall_params=wall, progress=False,
                          crushing=crushing)
    depth, force = binned_curve(pen.depth_mm, pen.force_kN, 0.02)
    forces = {f"{d:g}": force_at_depth(pen.depth_mm, pen.force_kN, d) for d in (2.5, 5.0, 8.0)}
    cbr = None
    try:
        from taichi_cbr.lab.cbr import compute_cbr

        cbr = {k: v for k, v in compute_cbr(depth, force).to_dict().items()
               if k not in ("corrected_depth_mm", "corrected_force_kN")}
    except ValueError as exc:  # a curve the CBR rules refuse (e.g. zero force): report, do not fail
        cbr = {"error": str(exc)}
    return {"depth_mm": depth.tolist(), "force_kN": force.tolist(), "forces_kN": forces, "cbr": cbr,
            "penetration": pen.summary(), "dt_s": sim.dt, "wall_s": time.perf_counter() - t0}


def penetrate_task(checkpoint: bytes, spec, preset, params, penetration=None, crushing=None) -> dict:
    """Surcharge + penetration on a formed specimen (checkpoint bytes) with ``params``.

    The balls' kn, ks and friction are set from ``params`` before the surcharge (per size class
    for a stiffness mapping), so one formed specimen serves every trial stiffness.
    """
    from taichi_cbr.engine.simulation import Simulation

    snap, meta = checkpoint_from_bytes(checkpoint)
    protocol = _protocol(preset)
    sim = Simulation.from_snapshot(snap, protocol.engine_config(params), facet_capacity=len(snap["facet_body"]) + 600)
    out = _penetrate(sim, spec, protocol, params, meta["forming"]["mould_radius_m"], penetration, crushing)
    out["forming"] = {k: meta["forming"][k] for k in ("n_balls", "porosity", "coordination_number", "wall_time_s")}
    return out


def virtual_test_task(spec, preset, params, seed: int, penetration=None, crushing=None) -> dict:
    """Form a specimen and penetrate it (no files); returns the penetration result and forming summary.
    ``crushing``: a :class:`~taichi_cbr.engine.crushing.CrushingConfig` (None: no crushing)."""
    from taichi_cbr.lab.specimen import form_specimen

    protocol = _protocol(preset)
    sim, result = form_specimen(spec, protocol, params, seed, progress=False)
    out = _penetrate(sim, spec, protocol, params, result.mould_radius_m, penetration, crushing)
    out["forming"] = {"n_balls": result.n_balls, "porosity": result.porosity,
                      "coordination_number": result.coordination_number, "wall_time_s": result.wall_time_s}
    return out


def virtual_test_folder_task(spec, seed: int, out_dir: str, run_kwargs: dict) -> dict:
    """A whole virtual test written into its own folder (``run_virtual_cbr``: curve, result.json,
    specimen.npz, pictures); returns result.json's content and the run's summary lines. The
    folder must be on a file system the caller reads (the local pool; a Dask cluster's shared disk)."""
    from taichi_cbr.lab.virtual_test import run_virtual_cbr, summary_lines

    outcome = run_virtual_cbr(spec, seed=seed, out_dir=out_dir, progress=False, **run_kwargs)
    return {"result": outcome.result, "summary": summary_lines(outcome)}
