"""The DEM engine: Taichi state and kernels (state), the stepping and rebuild driver
(simulation), its configuration (config), Taichi start-up (runtime), host-side
reductions of a packing (quantities), snapshots and the editing of the ball set (snapshot)
and particle crushing (crushing).

:class:`Simulation` is the one owner of the Taichi fields of a model.
"""

from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.crushing import Crusher, CrushingConfig
from taichi_cbr.engine.snapshot import BallRenumbering
from taichi_cbr.engine.simulation import (
    SNAPSHOT_FORMAT,
    BodyInfo,
    BodyLoad,
    BufferOverflowError,
    Simulation,
    TimestepError,
)

__all__ = ["EngineConfig", "Simulation", "BodyInfo", "BodyLoad", "BufferOverflowError", "TimestepError",
           "SNAPSHOT_FORMAT", "BallRenumbering", "Crusher", "CrushingConfig"]
