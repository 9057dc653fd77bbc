"""What made an output: the package and dependency versions and the CPU level.

Every result file records :func:`provenance` so that two results can be compared knowingly:
the engine gives the same bits for the same seed on any x86-64 CPU with the same versions
(docs/engine.md, "Same seed, same curve"), and a result made with other versions of taichi or
numpy is another trajectory of the same chaotic system.

The CPU level is the x86-64 micro-architecture level (x86-64-v1 .. v4, as the psABI defines
them) read from the CPU's flags; numpy's level is the highest of its SIMD targets it uses in
this process, which ``NPY_DISABLE_CPU_FEATURES`` can lower below the CPU's.
"""

from __future__ import annotations

import os
import platform
import sys
from functools import lru_cache
from importlib import metadata

#: CPU flags (as /proc/cpuinfo names them) each x86-64 level adds to the one below
#: (x86-64 psABI, "micro-architecture levels")
X86_64_LEVEL_FLAGS = {
    "x86-64-v2": ("cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"),
    "x86-64-v3": ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe"),
    "x86-64-v4": ("avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"),
}

#: numpy's names of the same levels (its dispatch targets)
NUMPY_LEVELS = {"X86_V2": "x86-64-v2", "X86_V3": "x86-64-v3", "X86_V4": "x86-64-v4"}

DEPENDENCIES = ("taichi", "numpy", "scipy", "pyvista", "vtk", "matplotlib", "imageio")


@lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str, frozenset]:
    model, flags = platform.processor() or platform.machine(), frozenset()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name":
                    model = value.strip()
                elif key == "flags":
                    flags = frozenset(value.split())
                if model and flags and key == "":
                    break
    except OSError:
        pass
    return model, flags


def cpu_level(flags=None) -> str:
    """The x86-64 level of this CPU ("x86-64-v4" for AVX-512, "x86-64-v3" for AVX2 + FMA, ...),
    or the machine's name where it is not x86-64 or its flags cannot be read."""
    if flags is None:
        if platform.machine() not in ("x86_64", "AMD64"):
            return platform.machine() or "unknown"
        flags = _cpuinfo()[1]
        if not flags:
            return "x86-64 (flags unknown)"
    level = "x86-64-v1"
    for name, needed in X86_64_LEVEL_FLAGS.items():
        if not all(f in flags for f in needed):
            break
        level = name
    return level


def numpy_level() -> str:
    """The highest x86-64 level whose SIMD code numpy uses in this process."""
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_baseline__, __cpu_features__
    level = None
    for name, label in NUMPY_LEVELS.items():
        if __cpu_features__.get(name) or name in __cpu_baseline__:
            level = label
    return level or "below x86-64-v2"


def _numpy_dispatch() -> tuple[list, dict]:
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return list(__cpu_dispatch__), dict(__cpu_features__)


def _target_level(target: str) -> int:
    """The x86-64 level (2, 3, 4) a numpy dispatch target needs: X86_V<n>, AVX512_* = 4."""
    if target.startswith("X86_V") and target[5:].isdigit():
        return int(target[5:])
    return 4 if target.startswith("AVX512") else 3


def emulated_cpu_levels() -> dict:
    """{level: NPY_DISABLE_CPU_FEATURES value} for each x86-64 level below the one numpy uses
    here, down to its baseline: with that value numpy takes the SIMD code a CPU of that level
    would run (each of its dispatch targets above the level, that this CPU has, switched off)."""
    dispatch, features = _numpy_dispatch()
    available = [t for t in dispatch if features.get(t)]
    out = {}
    for level in (3, 2):  # numpy's x86-64 baseline is level 2: nothing below it can be emulated
        above = [t for t in available if _target_level(t) > level]
        if above:
            out[f"x86-64-v{level}"] = " ".join(above)
    return out


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance() -> dict:
    """The package, Python and dependency versions and the CPU that made an output."""
    from taichi_cbr import __version__

    model, _ = _cpuinfo()
    out = {
        "package": "taichi_cbr", "package_version": __version__, "python": platform.python_version(),
        "versions": {name: _version(name) for name in DEPENDENCIES},
        "cpu": {"model": model, "level": cpu_level(), "numpy_level": numpy_level(),
                "cores": os.cpu_count()},
        "platform": f"{platform.system()} {platform.machine()}",
    }
    disabled = os.environ.get("NPY_DISABLE_CPU_FEATURES")
    if disabled:
        out["cpu"]["npy_disable_cpu_features"] = disabled
    return out


def provenance_line(p: dict | None = None) -> str:
    """One line for a CSV comment or a report: versions and CPU level (of ``p``, a
    :func:`provenance` dict read from a file; default: this process)."""
    p = provenance() if p is None else p
    v = p["versions"]
    return (f"taichi_cbr {p['package_version']}, Python {p['python']}, taichi {v['taichi']}, numpy {v['numpy']}; "
            f"CPU {p['cpu']['level']} (numpy {p['cpu']['numpy_level']})")


if __name__ == "__main__":  # pragma: no cover
    import json

    json.dump(provenance(), sys.stdout, indent=1)
    print()
