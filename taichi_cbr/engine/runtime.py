"""Taichi start-up: one place that calls ``ti.init``, lazily, never at import.

The engine calls :func:`ensure_taichi` when the first :class:`~taichi_cbr.engine.simulation.Simulation`
is created. Kernels take Taichi ndarrays, so they compile once per process and dtype,
whatever the specimen size, and Taichi's offline cache makes later starts fast.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from taichi_cbr.core.interrupts import raise_if_swallowed

_STATE: dict = {"arch": None, "threads": None}

SUPPORTED_ARCHS = ("cpu", "cuda")


@dataclass(frozen=True)
class RuntimeInfo:
    arch: str
    threads: int | None


def _default_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "taichi_cbr", "ti_offline_cache")


def ensure_taichi(arch: str = "cpu", threads: int | None = None) -> RuntimeInfo:
    """Initialise Taichi once per process (f64, offline cache on).

    ``arch``: ``"cpu"`` (default, x86 LLVM backend) or ``"cuda"``. ``threads``: CPU worker
    threads (``None`` = all cores). Once Taichi runs, a call for fewer threads than it has is
    answered with that number (a simulation then steps on a team of that size); one for another
    arch or for more threads is refused, because ``ti.init`` would discard every existing field
    and ndarray.
    """
    if arch not in SUPPORTED_ARCHS:
        raise ValueError(f"arch must be one of {SUPPORTED_ARCHS}, got {arch!r}")
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    if _STATE["arch"] is not None:
        running = _STATE["threads"]
        fewer = threads is None or threads == running or (
            threads < (running if running is not None else (os.cpu_count() or 1)) and arch == "cpu")
        if _STATE["arch"] != arch or not fewer:
            raise RuntimeError(
                f"Taichi is already running with arch={_STATE['arch']!r}, threads={running}; "
                f"one process can hold one configuration (asked for arch={arch!r}, threads={threads})"
            )
        return RuntimeInfo(_STATE["arch"], running if threads is None else threads)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    os.environ.setdefault("TI_OFFLINE_CACHE_FILE_PATH", _default_cache_dir())
    import taichi as ti

    kwargs = dict(
        default_fp=ti.f64,
        default_ip=ti.i32,
        offline_cache=True,
        fast_math=False,
        log_level=ti.WARN,
    )
    if arch == "cpu":
        if threads is not None:
            kwargs["cpu_max_num_threads"] = int(threads)
        ti.init(arch=ti.cpu, **kwargs)
    else:
        ti.init(arch=ti.cuda, **kwargs)
    raise_if_swallowed()  # a Ctrl-C during the import or ti.init can be caught inside taichi
    _STATE["arch"] = arch
    _STATE["threads"] = threads
    return RuntimeInfo(arch, threads)


def runtime_info() -> RuntimeInfo | None:
    if _STATE["arch"] is None:
        return None
    return RuntimeInfo(_STATE["arch"], _STATE["threads"])
