"""Floating-point functions whose results do not depend on the CPU that runs them.

IEEE 754 makes +, -, *, / and sqrt exact (correctly rounded), so numpy and the Taichi kernels
(compiled with ``fast_math=False``: no fused multiply-add, no reassociation) give the same bits
for them on every x86-64 CPU. numpy's float64 transcendental functions do not: it chooses SIMD
code by the CPU it finds (``np.show_runtime()``), and on an AVX-512 CPU (x86-64-v4) ``np.exp``,
``np.log``, ``np.power`` (``r**3`` included), ``np.arccos`` differ in the last bit from the
AVX2 paths; ``np.tanh`` differs again on SSE4 paths. A DEM trajectory is chaotic, so one such
bit in a ball's mass grows into another packing (docs/engine.md, "Same seed, same curve").

The functions here are what the engine and the lab use in place of those: powers with integer
exponents as products, the others through Python's :mod:`math` (the C library's scalar
``pow``/``log``/``cos``/``sin``, which numpy's SIMD dispatch does not touch). glibc picks an
FMA build of those on CPUs with FMA (every x86-64-v3 CPU); values that enter the geometry are
therefore also rounded to a binary grid (:func:`round_to_grid`), so that a last-bit difference
there changes nothing but in a rare tie.
"""

from __future__ import annotations

import math

import numpy as np

#: grid of :func:`round_to_grid`: 2**-40 (9.1e-13) of the value's unit, exact in binary
GRID_EXPONENT = 40
_SCALE = float(2 ** GRID_EXPONENT)


def cube(x) -> np.ndarray:
    """x**3 as the product x*x*x (exact operations only)."""
    x = np.asarray(x, dtype=np.float64)
    return x * x * x


def power(x, exponent: float) -> np.ndarray:
    """x**exponent element by element with the C library's scalar ``pow``."""
    x = np.asarray(x, dtype=np.float64)
    e = float(exponent)
    return np.array([math.pow(v, e) for v in x.reshape(-1)], dtype=np.float64).reshape(x.shape)


def log(x) -> np.ndarray:
    """Natural logarithm element by element with the C library's scalar ``log``."""
    x = np.asarray(x, dtype=np.float64)
    return np.array([math.log(v) for v in x.reshape(-1)], dtype=np.float64).reshape(x.shape)


def round_to_grid(x, exponent: int = GRID_EXPONENT) -> np.ndarray:
    """x rounded to the nearest multiple of 2**-exponent (ties to even): exact operations only
    (a scaling by a power of two, ``rint``), so the result is the same wherever x is."""
    scale = float(2 ** exponent)
    return np.rint(np.asarray(x, dtype=np.float64) * scale) / scale


def round_scalar_to_grid(x: float) -> float:
    """A Python float rounded to the nearest multiple of 2**-GRID_EXPONENT (ties to even), for
    loops that work on scalars; the same as :func:`round_to_grid`."""
    return round(x * _SCALE) / _SCALE


def unit_circle(n: int, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) of the angles phase + 2 pi k / n, k = 0 .. n-1, rounded to the grid."""
    angles = [phase + 2.0 * math.pi * k / n for k in range(int(n))]
    return (round_to_grid([math.cos(a) for a in angles]), round_to_grid([math.sin(a) for a in angles]))
