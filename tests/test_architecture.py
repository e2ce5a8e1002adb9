"""The package's structure: layers, an acyclic import graph (TYPE_CHECKING imports included), the
roles of the evaluation modules, workers that build only their problem."""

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


def _imports_in(source: str, package: str, filename: str = "<source>") -> set[str]:
    """Every module a source imports: at the top, inside a function, or under ``TYPE_CHECKING``.

    A ``TYPE_CHECKING`` import is a dependency of the design even when it is not one at run time, so
    it counts. ``package`` is the package the source lives in, for relative imports.
    """
    tree = ast.parse(source, filename=filename)
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[: len(parts) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            found.add(module)
            # ``from package import module`` imports the module itself.
            found.update(f"{module}.{alias.name}" for alias in node.names)
    return found


def _imports(path: Path) -> set[str]:
    """Every module the file at ``path`` imports (see :func:`_imports_in`)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    return _imports_in(path.read_text(), package, str(path))


GRAPH = {name: {m for m in _imports(path) if m in MODULES and m != name} for name, path in MODULES.items()}


def _is_cli(name: str) -> bool:
    return name in CLI_LAYER or name == CLI_PACKAGE or name.startswith(CLI_PACKAGE + ".")


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as the path that closes it (first node repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for child in sorted(graph.get(node, ())):
            if state.get(child) == 1:
                return [*path[path.index(child) :], child]
            if child not in state:
                cycle = visit(child)
                if cycle:
                    return cycle
        path.pop()
        state[node] = 2
        return None

    for module in sorted(graph):
        if module not in state:
            cycle = visit(module)
            if cycle:
                return cycle
    return None


SAMPLE = """
from __future__ import annotations
import typing
from typing import TYPE_CHECKING
from pkg.low import thing
from . import sibling
from .. import uncle

if TYPE_CHECKING:
    from pkg.types_only import Type

if typing.TYPE_CHECKING:
    import pkg.also_types

def lazy():
    from pkg.inside import helper
"""


def test_the_parser_sees_every_kind_of_import() -> None:
    """Top-level, lazy, TYPE_CHECKING (either spelling) and relative imports are all edges."""
    found = _imports_in(SAMPLE, "pkg.sub")
    expected = {"pkg.low", "pkg.sub.sibling", "pkg.uncle", "pkg.types_only", "pkg.also_types", "pkg.inside"}
    assert expected <= found
    assert "pkg.low.thing" in found  # ``from x import y`` may import the module x.y


def test_the_graph_sees_the_imports_it_should() -> None:
    """Known edges of the package: lazy ones and TYPE_CHECKING-only ones included."""
    assert "cacto_cli.config" in GRAPH["cacto_cli.run_dir"]
    assert "cacto_cli.learning.checkpoint" in GRAPH["cacto_cli.run_dir"]  # imported inside a method
    assert "cacto_cli.commands.train" in GRAPH["cacto_cli.app"]  # ``from cacto_cli.commands import train``
    # commands/evaluate.py names EvaluateOutcome under TYPE_CHECKING only.
    assert "cacto_cli.evaluation.model" in GRAPH["cacto_cli.commands.evaluate"]
    assert len(MODULES) > 40


def test_the_cycle_finder_finds_a_cycle_through_type_checking_edges() -> None:
    """The circle the design had (curves -> outputs -> figures -> curves, the last two edges under
    TYPE_CHECKING) is found; the same graph without the back edge is not a cycle."""
    graph = {
        "curves": {"outputs", "run_eval"},
        "outputs": {"figures"},
        "figures": {"curves"},
        "run_eval": {"outputs"},
    }
    assert find_cycle(graph) == ["curves", "outputs", "figures", "curves"]
    assert find_cycle({**graph, "figures": set()}) is None


def test_import_graph_has_no_cycle() -> None:
    """No module imports itself through others (lazy and TYPE_CHECKING imports count too)."""
    cycle = find_cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_only_the_cli_layer_speaks_cli() -> None:
    """No module outside the CLI layer imports typer, the app or a command module (not even for types)."""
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
    "cacto_cli.migrate": 1,  # earlier shapes converted on load (config, building and run_dir use it)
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


# --- evaluation: results as data, computation, reporting (docs/architecture.md) ---------------------

EVALUATION = "cacto_cli.evaluation"
EVALUATION_ROLES = {
    # what an evaluation produced: grid results, curve points, the typed outcomes
    "data": {"results", "model"},
    # solving grids, comparing, caching, learning curves, the entry points of the commands
    "computation": {
        "grid",
        "comparison",
        "warm_starts",
        "cache",
        "pool",
        "run_eval",
        "curves",
        "evaluate",
        "config_eval",
    },
    # the files: CSV/JSON tables and figures, from results already computed
    "reporting": {"outputs", "figures", "toy_figures", "plotting"},
}
ROLE_MAY_IMPORT = {
    "data": {"data"},
    "reporting": {"data", "reporting"},
    "computation": {"data", "reporting", "computation"},
}
# Only reporting writes file formats of results and draws.
REPORTING_ONLY = ("csv", "matplotlib")


def role_of(module: str) -> str:
    """The role of an evaluation module (KeyError for one not in EVALUATION_ROLES)."""
    short = module.removeprefix(EVALUATION + ".")
    (role,) = [role for role, members in EVALUATION_ROLES.items() if short in members]
    return role


EVALUATION_MODULES = sorted(m for m in MODULES if m.startswith(EVALUATION + "."))


def test_every_evaluation_module_has_one_role() -> None:
    """A new module of evaluation/ is placed in EVALUATION_ROLES (and docs/architecture.md) first."""
    shorts = {m.removeprefix(EVALUATION + ".") for m in EVALUATION_MODULES}
    listed = [name for members in EVALUATION_ROLES.values() for name in members]
    assert len(listed) == len(set(listed)), "a module has two roles"
    assert shorts == set(listed), f"unplaced: {shorts - set(listed)}, gone: {set(listed) - shorts}"


def test_evaluation_data_and_reporting_import_no_computation() -> None:
    """Data imports only data; reporting only data and reporting; computation anything of evaluation."""
    wrong = []
    for name in EVALUATION_MODULES:
        mine = role_of(name)
        for imported in GRAPH[name]:
            if imported.startswith(EVALUATION + ".") and role_of(imported) not in ROLE_MAY_IMPORT[mine]:
                wrong.append(f"{name} ({mine}) imports {imported} ({role_of(imported)})")
    assert not wrong, wrong


def test_only_reporting_writes_tables_and_figures() -> None:
    """csv and matplotlib are imported by the reporting modules of evaluation only; data writes nothing."""
    wrong = []
    for name in EVALUATION_MODULES:
        imported = _imports(MODULES[name])
        if role_of(name) != "reporting":
            wrong += [f"{name} imports {m}" for m in imported if m.split(".")[0] in REPORTING_ONLY]
        if role_of(name) == "data":
            wrong += [f"{name} imports {m}" for m in imported if m == "cacto_cli.files"]
    assert not wrong, wrong


def test_the_architecture_page_names_every_evaluation_module() -> None:
    """docs/architecture.md's evaluation table lists each module of evaluation/ by its file name."""
    page = (REPO / "docs" / "architecture.md").read_text()
    missing = [m for m in EVALUATION_MODULES if f"`{m.rsplit('.', 1)[1]}.py`" not in page]
    assert not missing, missing
