"""The same seed gives the same bits under every CPU level this machine can emulate, and every
output says which versions and CPU level made it (taichi_cbr.io.provenance)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichi_cbr.engine import portable_math
from taichi_cbr.io.provenance import cpu_level, provenance, provenance_line

REPO = Path(__file__).resolve().parent.parent


def test_cpu_levels_follow_the_psabi_flags():
    v2 = {"cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"}
    v3 = v2 | {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe"}
    v4 = v3 | {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}
    assert cpu_level(set()) == "x86-64-v1"
    assert cpu_level(v2) == "x86-64-v2" and cpu_level(v3) == "x86-64-v3" and cpu_level(v4) == "x86-64-v4"
    assert cpu_level(v4 - {"fma"}) == "x86-64-v2"  # a level needs every flag of the levels below


def test_provenance_names_the_versions_and_the_cpu_level():
    p = provenance()
    assert p["package"] == "taichi_cbr" and p["versions"]["numpy"] == np.__version__
    assert p["versions"]["taichi"].startswith("1.7")
    assert p["cpu"]["level"] and p["cpu"]["numpy_level"]
    line = provenance_line()
    assert f"numpy {np.__version__}" in line and p["cpu"]["level"] in line


def test_portable_functions_are_exact_where_ieee_is_and_grid_rounded_elsewhere():
    x = np.array([0.1, 2.0, 3.7e-3])
    assert np.array_equal(portable_math.cube(x), x * x * x)
    assert portable_math.power(np.array([8.0]), 1.0 / 3.0)[0] == pytest.approx(2.0)
    cos, sin = portable_math.unit_circle(4)
    assert np.array_equal(cos, [1.0, 0.0, -1.0, 0.0]) and np.array_equal(sin, [0.0, 1.0, 0.0, -1.0])
    g = portable_math.round_to_grid(np.array([0.3]))[0]
    assert g * 2.0**portable_math.GRID_EXPONENT == round(g * 2.0**portable_math.GRID_EXPONENT)
    assert abs(g - 0.3) <= 2.0 ** -(portable_math.GRID_EXPONENT + 1)
    assert portable_math.round_scalar_to_grid(0.3) == g


def test_forming_and_a_crushing_penetration_are_bit_identical_under_every_emulated_cpu_level():
    """benchmarks/cpu_levels.py on a tiny specimen with crushing on (placement, walls, masses, the
    servo, the surcharge, the strengths drawn, and the fragments of the balls that crush: 3 of 270
    on this machine): each emulated level in its own process, its digests against the native run's."""
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    res = subprocess.run([sys.executable, str(REPO / "benchmarks" / "cpu_levels.py"), "--specimen", "single-9.5",
                          "--preset", "tiny", "--depth-mm", "5", "--crushing-sigma0", "2e6", "--json"],
                         capture_output=True, text=True, env=env, timeout=900)
    assert res.returncode in (0, 1), res.stderr[-3000:]
    report = json.loads(res.stdout.strip().splitlines()[-1])
    runs = report["runs"]
    if len(runs) == 1:  # decided in the benchmark's process, which runs without NPY_DISABLE_CPU_FEATURES
        pytest.skip("numpy runs at its baseline here: no lower level to emulate")
    assert runs[0]["cpu"].get("npy_disable_cpu_features") is None
    for run in runs[1:]:  # the emulation took effect: numpy ran below the native level
        assert run["cpu"]["numpy_level"] != runs[0]["cpu"]["numpy_level"]
    assert report["runs"][0]["cbr_percent"] > 0
    assert report["all_same"], [(r["level"], r["formed_digest"][:12], r["curve_digest"][:12]) for r in runs]
