"""The DEM engine: Taichi state and kernels (state), the stepping and rebuild driver
(simulation), its configuration (config), Taichi start-up and Ctrl-C (runtime,
interrupts), host-side reductions of a packing (quantities), the snapshot format and the
editing of the ball set (snapshot), the checks of a snapshot read from a file
(snapshot_check), the stress servo of a wall (servo) and particle crushing (crushing).

:class:`Simulation` is the one owner of the Taichi fields of a model.
"""

from taichi_cbr.engine.config import EngineConfig
from taichi_cbr.engine.crushing import Crusher, CrushingConfig
from taichi_cbr.engine.servo import ServoConfig, StressServo
from taichi_cbr.engine.snapshot import SNAPSHOT_FORMAT, BallRenumbering
from taichi_cbr.engine.simulation import (
    BodyInfo,
    BodyLoad,
    BufferOverflowError,
    Simulation,
    TimestepError,
)

__all__ = ["EngineConfig", "Simulation", "BodyInfo", "BodyLoad", "BufferOverflowError", "TimestepError",
           "SNAPSHOT_FORMAT", "BallRenumbering", "Crusher", "CrushingConfig", "ServoConfig", "StressServo"]
