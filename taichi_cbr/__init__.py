"""taichi_cbr: a virtual CBR laboratory for graded crushed stone (DEM on Taichi).

Importing the package never calls ``ti.init``; the engine initialises Taichi the
first time a :class:`~taichi_cbr.engine.Simulation` is created (see
:mod:`taichi_cbr.engine.runtime`).

Layout, in layers, each importing only from the layers before it: ``core`` (parameter
declarations, units, Ctrl-C handling), ``contact`` (contact models and geometry), ``engine``
(Taichi state, kernels, stepping, snapshots, the servo, crushing), ``io`` (checkpoints,
exports, rendering, run folders), ``lab`` (the stages of the virtual test, the parameter
registry, the cost estimate), ``studies`` (sweeps, calibration, diagnosis, the report page of an output
folder), then ``cli`` on top (tests/test_layers.py checks it). The flat module names
(``taichi_cbr.gradation``, ``taichi_cbr.state``, ...) import as aliases of the modules in
the sub-packages (:data:`MOVED_MODULES`).
"""

import importlib
import importlib.abc
import importlib.util
import sys

__version__ = "0.1.0"

# flat module name -> module in a sub-package
MOVED_MODULES = {
    "state": "engine.state", "config": "engine.config", "runtime": "engine.runtime",
    "quantities": "engine.quantities", "laws": "contact",
    "gradation": "lab.gradation", "placement": "lab.placement", "specimen": "lab.specimen",
    "penetration": "lab.penetration", "servo": "engine.servo", "cbr": "lab.cbr", "recording": "lab.recording",
    "walls": "lab.walls", "params": "lab.params", "virtual_test": "lab.virtual_test",
    "executor": "studies.executor", "sweep": "studies.sweep", "calibration": "studies.calibration",
    "render": "io.render", "export": "io.export", "checkpoint": "io.checkpoint", "files": "io.files",
    "progress": "io.progress", "run_folder": "io.run_folder",
    "declarations": "core.declarations", "units": "core.units", "interrupts": "core.interrupts",
    "snapshot_check": "engine.snapshot_check", "registry": "lab.registry", "estimate": "lab.estimate",
    "report": "studies.report",
}


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``taichi_cbr.<flat name>`` as the module it moved to (the same module object)."""

    def find_spec(self, fullname, path=None, target=None):
        prefix, _, name = fullname.partition(".")
        if prefix != __name__ or name not in MOVED_MODULES:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        return importlib.import_module(f"{__name__}.{MOVED_MODULES[spec.name.split('.', 1)[1]]}")

    def exec_module(self, module):
        pass


if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModuleFinder())
