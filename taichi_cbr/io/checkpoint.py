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
    """Return ``(snapshot, metadata)`` from a file written by :func:`save_checkpoint`.

    Every array is checked before it is returned (:func:`taichi_cbr.engine.snapshot_check.validate_snapshot`:
    keys, shapes, finite values, ranges). Raises :class:`CheckpointError` with the path and the
    problem: no such file, a folder, not an ``.npz``, an ``.npz`` that is no taichi_cbr checkpoint
    (no ``meta_json``), a single array (an ``.npy``, perhaps renamed), Python objects inside (never
    loaded), or an invalid snapshot. A formed specimen (metadata with ``forming``, not a layer
    checkpoint) is checked against its metadata too
    (:func:`taichi_cbr.engine.snapshot_check.validate_formed_specimen`: radii in their size classes, every
    ball inside the mould, no coincident or deeply overlapping balls, the recorded porosity), so a
    file no forming can have written is refused before any simulation starts.
    """
    from taichi_cbr.engine.snapshot_check import SnapshotInvalid, validate_formed_specimen, validate_snapshot

    path = Path(path)
    hint = "give a specimen.npz written by 'taichi-cbr run'"
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder, not a checkpoint file; {hint}")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file; {hint}") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the file ({exc.strerror or exc}); {hint}") from None
    if magic.startswith(b"\x93NUMPY"):
        raise CheckpointError(f"{path}: a single NumPy array (an .npy file{' renamed .npz' if path.suffix == '.npz' else ''}), "
                              f"not a taichi_cbr checkpoint (an .npz archive of the snapshot arrays and their metadata); "
                              f"{hint}")
    if not magic.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        raise CheckpointError(f"{path}: not a readable taichi_cbr checkpoint (not a NumPy .npz archive); {hint}")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise CheckpointError(f"{path}: a single NumPy array (.npy), not a taichi_cbr checkpoint; {hint}")
            if "meta_json" not in data.files:
                raise CheckpointError(f"{path}: an .npz archive without taichi_cbr's meta_json entry (it holds "
                                      f"{', '.join(sorted(data.files)[:6]) or 'nothing'}): not a taichi_cbr checkpoint; {hint}")
            meta = json.loads(bytes(data["meta_json"]).decode())
            snap = {k[len("snap__"):]: data[k] for k in data.files if k.startswith("snap__")}
    except CheckpointError:
        raise
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file; {hint}") from None
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise CheckpointError(f"{path}: holds Python objects, which are never loaded (a checkpoint holds only "
                                  f"numbers); {hint}") from None
        raise CheckpointError(f"{path}: not a readable taichi_cbr checkpoint ({exc}); {hint}") from None
    except Exception as exc:  # zip errors, bad JSON, unreadable file
        raise CheckpointError(f"{path}: not a readable taichi_cbr checkpoint ({type(exc).__name__}: {exc}); "
                              f"{hint}") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(f"{path}: unknown checkpoint format {got!r}; {hint}")
    if not isinstance(meta.get("snapshot_scalars"), dict):
        raise CheckpointError(f"{path}: the checkpoint's metadata has no snapshot_scalars; {hint}")
    snap.update(meta["snapshot_scalars"])
    metadata = meta.get("metadata", {})
    try:
        validate_snapshot(snap, str(path))
        if isinstance(metadata, dict) and not ("layer" in metadata and "key" in metadata):
            validate_formed_specimen(snap, metadata, str(path))  # a formed specimen: its balls against its metadata
    except SnapshotInvalid as exc:
        raise CheckpointError(str(exc)) from None
    if "body_roles" in snap:
        snap["body_roles"] = [str(r) for r in snap["body_roles"]]
    if isinstance(metadata, dict):
        from taichi_cbr.io.run_folder import foreign_file_warning

        warning = foreign_file_warning(path, metadata.get("run_id"))
        if warning:
            import warnings

            warnings.warn(warning, stacklevel=2)
    return snap, metadata
