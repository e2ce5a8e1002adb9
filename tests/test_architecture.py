"""The package's structure: layers, an acyclic import graph, workers that build only their problem."""

from __future__ import annotations

import ast
import os
import sys
from pathlib import Path

import pytest
from fake_plugins import write_distribution

from cacto_cli import plugins
from cacto_cli.config import load_config

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "cacto_cli"
# The CLI layer: the console script and the command modules (with their shared app and parsers).
CLI_LAYER = {"cacto_cli.app", "cacto_cli.__main__"}
CLI_PACKAGE = "cacto_cli.commands"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(path: Path) -> set[str]:
    """Every module a file imports at run time (at the top or inside a function; not TYPE_CHECKING)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            skipped.update(id(child) for body in node.body for child in ast.walk(body))
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            # ``from package import module`` imports the module itself.
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


GRAPH = {name: {m for m in _imports(path) if m in MODULES and m != name} for name, path in MODULES.items()}


def _is_cli(name: str) -> bool:
    return name in CLI_LAYER or name == CLI_PACKAGE or name.startswith(CLI_PACKAGE + ".")


def test_the_graph_sees_the_imports_it_should() -> None:
    """The parser itself: known edges, lazy imports included, TYPE_CHECKING imports left out."""
    assert "cacto_cli.config" in GRAPH["cacto_cli.run_dir"]
    assert "cacto_cli.learning.checkpoint" in GRAPH["cacto_cli.run_dir"]  # imported inside a method
    assert "cacto_cli.commands.train" in GRAPH["cacto_cli.app"]  # ``from cacto_cli.commands import train``
    # outputs.py names CurvePoint under TYPE_CHECKING only.
    assert "cacto_cli.evaluation.curves" not in GRAPH["cacto_cli.evaluation.outputs"]
    assert len(MODULES) > 40


def test_import_graph_has_no_cycle() -> None:
    """No module imports itself through others (lazy imports in functions count too)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for child in sorted(GRAPH[node]):
            if state.get(child) == 1:
                return [*path[path.index(child) :], child]
            if child not in state:
                cycle = visit(child)
                if cycle:
                    return cycle
        path.pop()
        state[node] = 2
        return None

    for module in sorted(GRAPH):
        if module not in state:
            cycle = visit(module)
            assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_only_the_cli_layer_speaks_cli() -> None:
    """No module outside the CLI layer imports typer, the app or a command module."""
    offenders = []
    for name, path in MODULES.items():
        if _is_cli(name):
            continue
        for imported in _imports(path):
            if imported == "typer" or imported.startswith("typer.") or _is_cli(imported):
                offenders.append(f"{name} imports {imported}")
    assert not offenders, offenders


def test_the_typer_app_lives_in_a_leaf_module() -> None:
    """Command modules import the app from commands._app, which imports no command."""
    assert not {m for m in GRAPH["cacto_cli.commands._app"] if _is_cli(m)}
    for name in MODULES:
        if name.startswith(CLI_PACKAGE + ".") and not name.endswith(("_app", "options", "render")):
            assert "cacto_cli.commands._app" in GRAPH[name], name
            assert "cacto_cli.app" not in GRAPH[name], name


# --- a TO worker builds its own system and cost, nothing else --------------------------------------

# Loaded in every process that builds the plugin manager: inside a TO worker it wraps the build of
# every built-in system and cost so that each build appends a line "<kind> <name>" to the log file.
COUNTING_SOURCE = """
import multiprocessing
import os

import cacto_plugins.costs as costs
import cacto_plugins.systems as systems
from cacto_cli import hookimpl
from cacto_cli.contracts import CostPlugin, SystemPlugin


def _counted(kind, plugin):
    build = plugin.build

    def counted(*args, **kwargs):
        with open(os.environ["CACTO_TEST_BUILD_LOG"], "a") as handle:
            handle.write(f"{kind} {plugin.name}\\n")
        return build(*args, **kwargs)

    return counted


if multiprocessing.current_process().name == "cacto-to-worker":
    for module, kind, cls in ((systems, "system", SystemPlugin), (costs, "cost", CostPlugin)):
        for value in vars(module).values():
            if isinstance(value, cls):
                object.__setattr__(value, "build", _counted(kind, value))


@hookimpl
def cacto_register_systems():
    return []
"""


def test_a_to_worker_builds_exactly_one_system_and_one_cost(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cacto_cli.to.runner import OCPTask, TOPool

    root = write_distribution(
        tmp_path / "counting",
        COUNTING_SOURCE,
        dist="build_counter",
        module="build_counter",
        entry_name="counter",
    )
    log = tmp_path / "builds.log"
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("CACTO_TEST_BUILD_LOG", str(log))
    plugins.clear_registry_cache()
    try:
        loaded = load_config(REPO / "plugins" / "double_integrator.yaml", ["task.horizon=10"])
        with TOPool(loaded.problem_spec, 1, progress="off") as pool:
            (result,) = pool.solve_all([OCPTask(loaded.system.sampling_low * 0 + 1.0, 10)])
    finally:
        plugins.clear_registry_cache()
        sys.modules.pop("build_counter", None)
    assert result.success
    # The parent built every registered system and cost to check them; the worker only its two.
    assert log.read_text().splitlines() == ["system double_integrator", "cost reach_avoid"]


# --- layers: a module imports only from its own layer or below (docs/architecture.md) ---------------

LAYERS = {
    # 0: foundations, importing nothing of cacto but each other
    "cacto_cli": 0,
    "cacto_cli.errors": 0,
    "cacto_cli.settings": 0,
    "cacto_cli.contracts": 0,
    "cacto_cli.plugin_options": 0,
    "cacto_cli.cost_terms": 0,
    "cacto_cli.storage": 0,
    "cacto_cli.progress": 0,
    "cacto_cli.files": 0,
    "cacto_cli.task": 0,
    "cacto_cli.integrators": 0,
    # 1: plugins, configuration, the optimal control problem
    "cacto_cli.hookspecs": 1,
    "cacto_cli.plugins": 1,
    "cacto_cli.building": 1,
    "cacto_cli.composing": 1,
    "cacto_cli.config": 1,
    "cacto_cli.casadi_torch": 1,
    "cacto_cli.problem": 1,
    # 2: engines: trajectory optimization, networks and their data
    "cacto_cli.to": 2,
    "cacto_cli.learning": 2,
    "cacto_cli.tracking": 2,  # experiment tracking, which the metrics log feeds
    # 3: the run directory
    "cacto_cli.run_dir": 3,
    # 4: use cases: training, evaluation, export
    "cacto_cli.learning.loop": 4,
    "cacto_cli.learning.persistence": 4,
    "cacto_cli.learning.start": 4,
    "cacto_cli.testing": 4,
    "cacto_cli.evaluation": 4,
    "cacto_cli.export": 4,
    "cacto_cli.study": 4,
    "cacto_cli.visuals": 4,  # drawing, animations, time plots
    "cacto_cli.simulation": 4,  # closed-loop simulation
    # 5: the command line
    "cacto_cli.commands": 5,
    "cacto_cli.app": 5,
    "cacto_cli.__main__": 5,
}


def layer_of(module: str) -> int:
    """The layer of the longest LAYERS prefix of ``module``."""
    parts = module.split(".")
    for end in range(len(parts), 0, -1):
        prefix = ".".join(parts[:end])
        if prefix in LAYERS:
            return LAYERS[prefix]
    raise KeyError(module)


def test_every_module_has_a_layer_and_imports_only_downwards() -> None:
    upward = []
    for name in MODULES:
        mine = layer_of(name)
        for imported in GRAPH[name]:
            if layer_of(imported) > mine:
                upward.append(f"{name} (layer {mine}) imports {imported} (layer {layer_of(imported)})")
    assert not upward, upward
