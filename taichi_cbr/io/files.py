"""Atomic output files: write to a temporary file in the target folder, then rename it.

Readers never see half a file, and a stopped run leaves only complete files behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish(tmp_path, path) -> Path:
    """Give ``tmp_path`` the usual file permissions (0666 minus the umask) and rename it to ``path``."""
    os.chmod(tmp_path, 0o666 & ~_umask())
    os.replace(tmp_path, path)
    return Path(path)


@contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """Yield a temporary path next to ``path``; on success it replaces ``path``, else it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        publish(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_atomically(path, write) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path`` (same suffix, so writers that
    pick the format from the name work), then publish it as ``path``."""
    path = Path(path)
    with atomic_path(path, suffix=path.suffix or ".tmp") as tmp:
        write(tmp)
    return path


def json_default(obj):
    """JSON encoder fallback for numpy scalars and arrays, paths and mappings."""
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return dict(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def finite_for_json(obj):
    """``obj`` with every NaN or infinite float (numpy's included) replaced by None: JSON has no
    such numbers, and a file with them is not JSON that other tools read."""
    import math

    import numpy as np

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return finite_for_json(obj.item())
    if isinstance(obj, np.ndarray):
        return finite_for_json(obj.tolist())
    if isinstance(obj, Mapping):
        return {k: finite_for_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_for_json(v) for v in obj]
    return obj


def write_json(path, data, indent: int = 1) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (numpy values allowed; a NaN or infinite
    number is written as null)."""
    clean = finite_for_json(data)

    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(clean, fh, indent=indent, default=json_default, allow_nan=False)
            fh.write("\n")

    return write_atomically(path, write)
