"""taichi_cbr: a virtual CBR laboratory for graded crushed stone (DEM on Taichi).

Importing the package never calls ``ti.init``; the engine initialises Taichi the
first time a :class:`~taichi_cbr.engine.Simulation` is created (see
:mod:`taichi_cbr.runtime`).
"""

__version__ = "0.1.0"
