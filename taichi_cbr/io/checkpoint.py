"""Checkpoint files: one snapshot plus JSON metadata in a compressed ``.npz``, written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from taichi_cbr import __version__
from taichi_cbr.io.files import json_default as _json_default
from taichi_cbr.io.files import publish

CHECKPOINT_FORMAT = "taichi_cbr.checkpoint/1"


class CheckpointError(ValueError):
    pass


def save_checkpoint(path, snapshot: dict, metadata: dict | None = None) -> Path:
    """Write ``snapshot`` (engine snapshot dict) and ``metadata`` (JSON-able) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    scalars = {}
    for key, value in snapshot.items():
        if isinstance(value, np.ndarray):
            arrays["snap__" + key] = value
        else:
            scalars[key] = value
    meta = {"format": CHECKPOINT_FORMAT, "package_version": __version__, "snapshot_scalars": scalars,
            "metadata": metadata or {}}
    arrays["meta_json"] = np.frombuffer(json.dumps(meta, default=_json_default).encode(), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        publish(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_checkpoint(path) -> tuple[dict, dict]:
    """Return ``(snapshot, metadata)`` from a file written by :func:`save_checkpoint`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(bytes(data["meta_json"]).decode())
            snap = {k[len("snap__"):]: data[k] for k in data.files if k.startswith("snap__")}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    except Exception as exc:  # zip errors, missing keys, bad JSON
        raise CheckpointError(f"{path}: not a readable taichi_cbr checkpoint ({exc})") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: unknown checkpoint format {meta.get('format')!r}")
    snap.update(meta["snapshot_scalars"])
    if "body_roles" in snap:
        snap["body_roles"] = [str(r) for r in snap["body_roles"]]
    metadata = meta["metadata"]
    if isinstance(metadata, dict):
        from .run_folder import foreign_file_warning

        warning = foreign_file_warning(path, metadata.get("run_id"))
        if warning:
            import warnings

            warnings.warn(warning, stacklevel=2)
    return snap, metadata
