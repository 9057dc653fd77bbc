"""The package's layers: an import never runs back up them, and no modules import each other in a circle.

The layers, lowest first: ``core`` (declarations, units, Ctrl-C handling), ``contact``, ``engine``,
``io``, ``lab``, ``studies``, and on top the modules beside the sub-packages (``cli``,
``__main__``). A module may import from its own layer and the layers below it. Every import counts,
at module level or inside a function: read from the source (ast), nothing of the package or of Taichi
is imported here. From the package root only ``__version__`` may be imported (the package's identity);
a flat module name (``taichi_cbr.MOVED_MODULES``) counts as the module it is an alias of.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "taichi_cbr"
LAYERS = ("core", "contact", "engine", "io", "lab", "studies")
TOP = len(LAYERS)  # cli.py, report.py, __main__.py
ROOT_NAMES = {"__version__"}
#: package modules that may still import another by its flat alias, and why (remove an entry once
#: its import is gone; none should stay)
ALIAS_IMPORTS: set[tuple[str, str]] = set()


def _modules(root: Path, package: str) -> dict[str, Path]:
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules(PACKAGE, "taichi_cbr")


def _moved_modules() -> dict[str, str]:
    for node in ast.parse((PACKAGE / "__init__.py").read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "MOVED_MODULES" for t in node.targets):
            return {f"taichi_cbr.{k}": f"taichi_cbr.{v}" for k, v in ast.literal_eval(node.value).items()}
    raise AssertionError("taichi_cbr/__init__.py defines no MOVED_MODULES")


MOVED = _moved_modules()


def _imports(name: str, path: Path):
    """``(imported name as written, the module it loads, the root-package names it takes, line)`` for
    every import of the package in module ``name``."""
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "taichi_cbr":
                    yield alias.name, MOVED.get(alias.name, alias.name), (), node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module.split(".")[0] != "taichi_cbr":
                continue
            for alias in node.names:
                written = f"{module}.{alias.name}"
                target = MOVED.get(written, written)
                if target in MODULES:  # a module: ``from taichi_cbr.engine import portable_math``
                    yield written, target, (), node.lineno
                else:
                    yield module, MOVED.get(module, module), (alias.name,), node.lineno


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return -1  # the package root
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else TOP


def _graph() -> dict[str, set[str]]:
    return {name: {target for _w, target, _n, _l in _imports(name, path) if target != name}
            for name, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_module_is_in_a_layer():
    subpackages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    assert subpackages == set(LAYERS), "a sub-package without a layer (add it to LAYERS)"
    assert len(MODULES) > 50


def test_no_import_runs_back_up_the_layers():
    bad = []
    for name, path in MODULES.items():
        for written, target, names, line in _imports(name, path):
            where = f"{path.relative_to(REPO)}:{line}: {written}"
            if target not in MODULES:
                bad.append(f"{where} (no such module)")
            elif _layer(target) == -1:
                if name == "taichi_cbr" or not set(names) <= ROOT_NAMES:
                    bad.append(f"{where} import {', '.join(names) or '*'} (from the root only {ROOT_NAMES})")
            elif _layer(target) > _layer(name):
                bad.append(f"{where} (layer {target.split('.')[1] if _layer(target) < TOP else 'top'} "
                           f"above {name.split('.')[1] if _layer(name) < TOP else 'top'})")
    assert not bad, "imports that run back up the layers:\n" + "\n".join(bad)


def test_no_modules_import_each_other_in_a_circle():
    cycles = _cycles(_graph())
    assert not cycles, "import circles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_package_modules_import_each_other_by_their_own_names():
    used = {(name, written) for name, path in MODULES.items() for written, target, _n, _l in _imports(name, path)
            if written != target}
    assert used <= ALIAS_IMPORTS, f"flat alias imports in the package: {sorted(used - ALIAS_IMPORTS)}"


def test_the_checks_see_a_circle_and_an_import_up_the_layers():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _layer("taichi_cbr.engine.simulation") < _layer("taichi_cbr.lab.specimen") < _layer("taichi_cbr.cli")
    assert _layer("taichi_cbr.core.declarations") < _layer("taichi_cbr.contact.hertz")


@pytest.mark.parametrize("folder", ["benchmarks", "examples", "scripts"])
def test_scripts_do_not_import_each_other_in_a_circle(folder):
    """A script beside others (benchmarks/settle.py, ...) may use a sibling's code; never both ways."""
    root = REPO / folder
    if not root.is_dir():
        pytest.skip(f"no {folder}/")
    names = {p.stem for p in root.glob("*.py")}
    graph = {}
    for path in root.glob("*.py"):
        out = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                out |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                out.add(node.module.split(".")[0])
        graph[path.stem] = (out & names) - {path.stem}
    assert not _cycles(graph)
