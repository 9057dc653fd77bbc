"""The DEM engine: Taichi state and kernels (state), the stepping and rebuild driver
(simulation), its configuration (config), Taichi start-up (runtime) and host-side
reductions of a packing (quantities).

:class:`Simulation` is the one owner of the Taichi fields of a model.
"""

from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.simulation import (
    SNAPSHOT_FORMAT,
    BodyInfo,
    BodyLoad,
    BufferOverflowError,
    Simulation,
    TimestepError,
)

__all__ = ["EngineConfig", "Simulation", "BodyInfo", "BodyLoad", "BufferOverflowError", "TimestepError",
           "SNAPSHOT_FORMAT"]
