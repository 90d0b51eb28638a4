"""The packages form floors: each imports only the ones below it, and none imports in a loop.

Every import statement of every module (top-level or inside a function, as written in the
source, read with :mod:`ast`) is an edge from its package to the package it names. A lazy
registry entry ``"module:attr"`` is a string, not an import, and is not an edge.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Lowest first: a package may import only packages before it in this tuple.
LAYERS = ("harness", "plant", "analysis", "controllers", "sim", "learning", "scenarios")


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(path: Path) -> set[str]:
    """Fully qualified names of the modules ``path`` imports, anywhere in it."""
    package = _module_name(path).split(".")
    return imported_names(path.read_text(), package if path.name == "__init__.py" else package[:-1])


def imported_names(source: str, package: list[str]) -> set[str]:
    """Modules imported by ``source`` (a module of ``package``), relative imports resolved."""
    tree = ast.parse(source)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            names.add(".".join([*base, node.module] if node.module else base))
    return names


def _edges() -> dict[str, set[str]]:
    """Package -> the project packages its modules import (itself excluded)."""
    edges = {layer: set() for layer in LAYERS}
    for layer in LAYERS:
        for path in _modules(layer):
            for name in _imported(path):
                top = name.split(".")[0]
                if top in LAYERS and top != layer:
                    edges[layer].add(top)
    return edges


def test_every_layer_is_a_package_with_modules():
    for layer in LAYERS:
        assert (ROOT / layer / "__init__.py").is_file(), layer
    assert len(_modules("sim")) >= 3


@pytest.mark.parametrize("layer", LAYERS)
def test_no_package_imports_one_above_it(layer):
    below = set(LAYERS[: LAYERS.index(layer)])
    upward = {
        f"{_module_name(path)} imports {name}"
        for path in _modules(layer)
        for name in _imported(path)
        if name.split(".")[0] in LAYERS and name.split(".")[0] not in below | {layer}
    }
    assert not upward, f"{layer} may import only {sorted(below)}: " + "; ".join(sorted(upward))


def test_sim_needs_only_the_controller_contract():
    """The closed-loop core knows the controller contract, not any controller."""
    used = {
        name
        for path in _modules("sim")
        for name in _imported(path)
        if name.split(".")[0] == "controllers"
    }
    assert used <= {"controllers.base"}, sorted(used)


def test_package_graph_has_no_cycle():
    edges = _edges()
    done, on_path = set(), []

    def visit(node):
        if node in on_path:
            raise AssertionError("import cycle: " + " -> ".join([*on_path, node]))
        if node in done:
            return
        on_path.append(node)
        for nxt in sorted(edges[node]):
            visit(nxt)
        on_path.pop()
        done.add(node)

    for layer in LAYERS:
        visit(layer)


def test_module_graph_inside_each_package_has_no_cycle():
    """Top-level imports between modules form no loop (lazy in-function imports excluded)."""
    graph = {}
    for layer in LAYERS:
        for path in _modules(layer):
            tree = ast.parse(path.read_text())
            names = set()
            for node in tree.body:
                if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    names.add(node.module)
                elif isinstance(node, ast.Import):
                    names.update(alias.name for alias in node.names)
            graph[_module_name(path)] = {n for n in names if n.split(".")[0] in LAYERS}
    state: dict[str, int] = {}

    def visit(node, trail):
        if state.get(node) == 1:
            raise AssertionError("module import cycle: " + " -> ".join([*trail, node]))
        if state.get(node) == 2 or node not in graph:
            return
        state[node] = 1
        for nxt in sorted(graph[node]):
            visit(nxt, [*trail, node])
        state[node] = 2

    for module in sorted(graph):
        visit(module, [])


def test_the_walk_finds_lazy_and_relative_imports_but_not_registry_strings():
    """The checker must be able to fail: an import inside a function or a relative one
    counts, a ``"module:attr"`` string does not."""
    source = (
        "import plant.params\n"
        "ENTRY = 'learning.deploy.controller:td3'\n"
        "def f():\n"
        "    from scenarios.cli import run_cli\n"
        "    from ..analysis import trace\n"
        "    from . import base\n"
    )
    assert imported_names(source, ["controllers", "sub"]) == {
        "plant.params",
        "scenarios.cli",
        "controllers.analysis",
        "controllers.sub",
    }


#: The rooms of ``learning/``, lowest first; the command modules at its top sit above all.
LEARNING_ROOMS = ("env", "algos", "config", "deploy", "training")
LEARNING_COMMANDS = (
    "train",
    "export",
    "tune",
    "sweep",
    "curves",
    "evaluation",
    "integrity",
    "distill",
)


def _learning_room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_learning_is_laid_out_in_rooms_and_commands():
    """``learning/`` holds its rooms, the shared config and one thin module per command."""
    top = {p.stem for p in (ROOT / "learning").glob("*.py")}
    assert top == {"__init__", "config", *LEARNING_COMMANDS}
    for room in LEARNING_ROOMS[:2] + LEARNING_ROOMS[3:]:
        assert (ROOT / "learning" / room / "__init__.py").is_file(), room
    for command in LEARNING_COMMANDS:
        assert len((ROOT / "learning" / f"{command}.py").read_text().splitlines()) <= 10, command


@pytest.mark.parametrize("room", LEARNING_ROOMS)
def test_no_learning_room_imports_one_above_it(room):
    below = set(LEARNING_ROOMS[: LEARNING_ROOMS.index(room)])
    upward = {
        f"{_module_name(path)} imports {name}"
        for path in _modules("learning")
        if _learning_room(_module_name(path)) == room
        for name in _imported(path)
        if name.startswith("learning.") and _learning_room(name) not in below | {room}
    }
    assert not upward, f"learning.{room} may import only {sorted(below)}: " + "; ".join(
        sorted(upward)
    )


def test_harness_imports_no_other_package():
    used = {
        name
        for path in _modules("harness")
        for name in _imported(path)
        if name.split(".")[0] in LAYERS and name.split(".")[0] != "harness"
    }
    assert not used, sorted(used)


def test_module_paths_pickled_before_the_move_resolve_to_the_moved_modules():
    """Checkpoints trained before ``learning/`` was laid out by job pickled the recurrent
    policies' and the privileged critic's classes under their old module paths; unpickling
    one must give the class that lives at the new path, not a second copy of it."""
    import importlib
    import pickle

    import learning

    for old, new in learning.MOVED_MODULES.items():
        assert importlib.import_module(old) is importlib.import_module(new)
    from learning.algos.recurrent.policies import RecurrentTD3Policy

    pickled = pickle.dumps(RecurrentTD3Policy, protocol=2).replace(  # names as text
        b"learning.algos.recurrent.policies", b"learning.recurrent.policies"
    )
    assert b"learning.recurrent.policies" in pickled
    assert pickle.loads(pickled) is RecurrentTD3Policy
    assert learning.current_module_name("learning.recurrentish") is None
