"""The package's rooms, and the flat module names importing as aliases of the moved modules."""

import importlib

import pytest

import taichi_cbr


@pytest.mark.parametrize("old, new", sorted(taichi_cbr.MOVED_MODULES.items()))
def test_flat_module_names_are_aliases_of_the_moved_modules(old, new):
    assert importlib.import_module(f"taichi_cbr.{old}") is importlib.import_module(f"taichi_cbr.{new}")


def test_public_imports_users_have_keep_working():
    from taichi_cbr.engine import EngineConfig, Simulation  # noqa: F401
    from taichi_cbr.gradation import named_specimen
    from taichi_cbr.lab.gradation import named_specimen as same

    assert named_specimen is same


def test_sweep_and_calibration_do_not_import_each_other_at_module_level():
    import ast
    import pathlib

    root = pathlib.Path(taichi_cbr.__file__).parent / "studies"
    for name, other in (("sweep", "calibration"), ("calibration", "sweep")):
        tree = ast.parse((root / f"{name}.py").read_text())
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        assert not any(isinstance(n, ast.ImportFrom) and n.module and n.module.endswith(other) for n in top)
