"""The plugin registry: `cacto systems`, third-party entry points, refusal of bad plugins, autoload switch.

Third-party plugins are registered here without installing anything: a temporary directory holds a
module and a ``*.dist-info`` folder (METADATA, entry_points.txt with group ``cacto``, RECORD), and is
put on ``sys.path``. ``importlib.metadata`` then finds it exactly as it finds an installed wheel.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_plugins import write_distribution
from typer.testing import CliRunner

from cacto_cli import plugins
from cacto_cli.config import load_config
from cacto_cli.errors import UserInputError

REPO = Path(__file__).resolve().parents[1]
PENDULUM_EXAMPLE = REPO / "examples" / "plugin-pendulum"
BUILTIN_SYSTEMS = {"single_integrator_1d", "single_integrator", "double_integrator", "dubins"}
BUILTIN_COSTS = {"reach_avoid", "three_minima"}
FAKE_MODULE = "fake_cacto_plugin"


@pytest.fixture(autouse=True)
def fresh_registry(monkeypatch: pytest.MonkeyPatch):
    """Every test starts and ends with an empty registry cache and autoloading on."""
    monkeypatch.delenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    plugins.clear_registry_cache()
    yield
    plugins.clear_registry_cache()
    for name in [m for m in sys.modules if m == FAKE_MODULE or m.startswith(FAKE_MODULE + ".")]:
        del sys.modules[name]


def cli():
    from cacto_cli.app import app

    return app


def install_fake_distribution(
    root: Path,
    monkeypatch: pytest.MonkeyPatch,
    source: str,
    *,
    dist: str = "fake_dist",
    version: str = "0.1",
    entry_name: str = "fake",
    entry_value: str = FAKE_MODULE,
    module_file: str | None = FAKE_MODULE + ".py",
) -> None:
    """Put a module and its dist-info on sys.path; nothing is installed."""
    module = FAKE_MODULE if module_file is None else module_file.removesuffix(".py")
    write_distribution(
        root,
        None if module_file is None else source,
        dist=dist,
        module=module,
        entry_name=entry_name,
        entry_value=entry_value,
        version=version,
    )
    monkeypatch.syspath_prepend(str(root))
    plugins.clear_registry_cache()


GOOD_PLUGIN = """
import casadi as ca
import numpy as np

from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin, System, SystemPlugin


def build_system(options):
    dt = float(options["dt"])
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [{dynamics}])
    p = ca.Function("p", [x], [{end_effector}])
    return System(
        name="fake_system",
        state_names=("a", "b", "c"),
        control_names=("u",),
        dt=dt,
        horizon=10,
        dynamics=f,
        end_effector=p,
        sampling_low=-np.ones(3),
        sampling_high=np.ones(3),
        state_scale=np.ones(3),
        control_max=np.ones(1),
    )


def build_cost(system, options):
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    w = float(options["weight"])
    return Cost(
        "fake_cost",
        ca.Function("l", [x, u], [{running}]),
        ca.Function("l_T", [x], [w * ca.sumsqr(x)]),
    )


@hookimpl
def cacto_register_systems():
    return [SystemPlugin("{system_name}", "a throw-away test system", {{"dt": 0.1}}, build_system)]


@hookimpl
def cacto_register_costs():
    return [CostPlugin("fake_cost", "a throw-away test cost", {{"weight": 2.0}}, build_cost)]
"""

GOOD = {
    "dynamics": "ca.vertcat(x[0] + dt * x[1], x[1] + dt * u[0], x[2])",
    "end_effector": "x[0:2]",
    "running": "w * (ca.sumsqr(x) + ca.sumsqr(u))",
    "system_name": "fake_system",
}


def plugin_source(**changes: str) -> str:
    return GOOD_PLUGIN.format(**{**GOOD, **changes})


# --- `cacto systems` -----------------------------------------------------------------------------


def test_systems_json_lists_builtins_with_module_and_distribution() -> None:
    import cacto_cli

    result = CliRunner().invoke(cli(), ["systems", "--json"])
    assert result.exit_code == 0, result.output
    rows = {row["name"]: row for row in json.loads(result.stdout)}
    assert set(rows) >= BUILTIN_SYSTEMS | BUILTIN_COSTS
    for name in BUILTIN_SYSTEMS:
        assert rows[name]["kind"] == "system"
        assert rows[name]["module"] == "cacto_plugins.systems"
        assert rows[name]["distribution"] == f"cacto {cacto_cli.__version__}"
    assert rows["reach_avoid"]["kind"] == "cost"
    assert rows["reach_avoid"]["module"] == "cacto_plugins.costs"
    assert rows["reach_avoid"]["distribution"] == f"cacto {cacto_cli.__version__}"
    assert rows["double_integrator"]["dimensions"] == "n=4 m=2 dt=0.05 T=200"
    assert rows["dubins"]["dimensions"] == "n=5 m=2 dt=0.05 T=500"
    assert rows["single_integrator_1d"]["dimensions"] == "n=1 m=1 dt=0.05 T=100"


def test_systems_table_lists_builtins() -> None:
    result = CliRunner().invoke(cli(), ["systems"])
    assert result.exit_code == 0, result.output
    for name in [*BUILTIN_SYSTEMS, "reach_avoid"]:
        assert name in result.stdout
    assert "cacto_plugins.systems" in result.stdout
    assert "cacto_plugins.costs" in result.stdout
    lines = {line.split("│")[1].strip(): line for line in result.stdout.splitlines() if line.count("│") > 2}
    assert "system" in lines["dubins"] and "n=5 m=2" in lines["dubins"]
    assert "cost" in lines["reach_avoid"]


def test_help_and_version() -> None:
    import cacto_cli

    result = CliRunner().invoke(cli(), ["--help"])
    assert result.exit_code == 0
    assert "systems" in result.stdout
    result = CliRunner().invoke(cli(), ["systems", "--help"])
    assert result.exit_code == 0
    assert "--json" in result.stdout and "CACTO_DISABLE_PLUGIN_AUTOLOAD" in result.stdout
    result = CliRunner().invoke(cli(), ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"cacto {cacto_cli.__version__}"


# --- a third-party plugin through the entry-point mechanism --------------------------------------


def test_entry_point_plugin_is_listed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    install_fake_distribution(tmp_path, monkeypatch, plugin_source())
    registry = plugins.get_registry()
    assert "fake_system" in registry.systems and "fake_cost" in registry.costs
    entry = registry.systems["fake_system"]
    assert (entry.module, entry.distribution, entry.version) == (FAKE_MODULE, "fake_dist", "0.1")
    assert set(registry.systems) >= BUILTIN_SYSTEMS

    result = CliRunner().invoke(cli(), ["systems", "--json"])
    assert result.exit_code == 0, result.output
    rows = {row["name"]: row for row in json.loads(result.stdout)}
    assert rows["fake_system"] == {
        "name": "fake_system",
        "kind": "system",
        "status": "ok",
        "dimensions": "n=3 m=1 dt=0.1 T=10",
        "description": "a throw-away test system",
        "module": FAKE_MODULE,
        "distribution": "fake_dist 0.1",
    }
    assert rows["fake_cost"]["kind"] == "cost"
    assert rows["fake_cost"]["distribution"] == "fake_dist 0.1"
    table = CliRunner().invoke(cli(), ["systems"])
    assert "fake_system" in table.stdout and "fake_dist 0.1" in table.stdout


def test_entry_point_plugin_is_usable_from_a_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    install_fake_distribution(tmp_path, monkeypatch, plugin_source())
    config = tmp_path / "fake.yaml"
    config.write_text("system:\n  name: fake_system\n  dt: 0.5\ncost:\n  name: fake_cost\n  weight: 3\n")
    loaded = load_config(config)
    assert loaded.system.dt == 0.5
    x, u = np.array([1.0, 2.0, 3.0]), np.array([4.0])
    np.testing.assert_allclose(np.asarray(loaded.system.dynamics(x, u)).ravel(), [2.0, 4.0, 3.0])
    assert float(loaded.cost.running(x, u)) == pytest.approx(3.0 * (14.0 + 16.0))
    # Its options are validated like the built-ins': unknown keys are named with the file.
    config.write_text("system:\n  name: fake_system\n  dtt: 0.5\ncost:\n  name: fake_cost\n")
    with pytest.raises(UserInputError, match=r"fake\.yaml: system\.dtt: unknown key \(did you mean 'dt'\?\)"):
        load_config(config)


def test_autoload_switch_hides_third_party_but_keeps_builtins(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    install_fake_distribution(tmp_path, monkeypatch, plugin_source())
    assert "fake_system" in plugins.get_registry().systems
    monkeypatch.setenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", "1")
    registry = plugins.get_registry()
    assert "fake_system" not in registry.systems
    assert "fake_cost" not in registry.costs
    assert set(registry.systems) >= BUILTIN_SYSTEMS
    assert set(registry.costs) >= BUILTIN_COSTS
    result = CliRunner().invoke(cli(), ["systems", "--json"])
    assert result.exit_code == 0, result.output
    names = {row["name"] for row in json.loads(result.stdout)}
    assert "fake_system" not in names
    assert BUILTIN_SYSTEMS | {"reach_avoid"} <= names
    monkeypatch.setenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", "0")
    assert "fake_system" in plugins.get_registry().systems


# --- plugins that break the contract are refused when used, naming the plugin --------------------

BAD_PLUGINS = {
    "dynamics-wrong-size": (
        {"dynamics": "ca.vertcat(x[0], x[1])"},
        "system 'fake_system' refused: dynamics output 0 must have shape (3, 1), got (2, 1)",
    ),
    "end-effector-not-a-column": (
        {"end_effector": "ca.horzcat(x[0:2], x[0:2])"},
        "system 'fake_system' refused: end_effector output 0 must be a column (k, 1), got (2, 2)",
    ),
    "dynamics-not-finite": (
        {"dynamics": "ca.vertcat(x[0] / (x[1] - x[1]), x[1], x[2])"},
        "system 'fake_system' refused: dynamics is not finite at the sample point",
    ),
    "dynamics-raises": (
        {"dynamics": "ca.vertcat(x[0], x[1], undefined_name)"},
        "system 'fake_system' failed to build: NameError",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_PLUGINS))
def test_bad_plugin_is_refused_naming_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, case: str) -> None:
    changes, expected = BAD_PLUGINS[case]
    install_fake_distribution(tmp_path, monkeypatch, plugin_source(**changes))
    registry = plugins.get_registry()  # loading the plugin builds nothing and fails nothing
    with pytest.raises(UserInputError) as info:
        registry.check_system("fake_system")
    message = str(info.value)
    assert message.startswith("plugin 'fake': "), message
    assert expected in message
    # A config using it says the same, as one line under its section.
    config = tmp_path / "fake.yaml"
    config.write_text("system:\n  name: fake_system\ncost:\n  name: fake_cost\n")
    with pytest.raises(UserInputError, match=r"fake\.yaml: system: plugin 'fake': ") as info:
        load_config(config)
    assert expected in str(info.value)
    # `cacto systems` lists it as broken with the reason, and exits 0.
    result = CliRunner().invoke(cli(), ["systems", "--json"])
    assert result.exit_code == 0, result.output
    rows = {row["name"]: row for row in json.loads(result.stdout)}
    assert rows["fake_system"]["status"].startswith("broken: plugin 'fake': ")
    assert expected in rows["fake_system"]["status"]
    assert rows["dubins"]["status"] == "ok"


def test_a_cost_that_breaks_the_contract_is_refused_for_its_system(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    install_fake_distribution(
        tmp_path, monkeypatch, plugin_source(running="ca.vertcat(ca.sumsqr(x), ca.sumsqr(u))")
    )
    config = tmp_path / "fake.yaml"
    config.write_text("system:\n  name: fake_system\ncost:\n  name: fake_cost\n")
    with pytest.raises(UserInputError) as info:
        load_config(config)
    assert str(info.value) == (
        f"{config}: cost: plugin 'fake': cost 'fake_cost' refused: running cost output 0 must have shape "
        "(1, 1), got (2, 1) (for system 'fake_system', n=3, m=1)"
    )


def with_angle_states(angles: str) -> str:
    """The good plugin's system, declaring ``angle_states`` (a Python expression)."""
    declared = f"        control_max=np.ones(1),\n        angle_states={angles},\n    )"
    return plugin_source().replace("        control_max=np.ones(1),\n    )", declared)


@pytest.mark.parametrize(
    ("angles", "expected"),
    [
        (
            '("phi",)',
            "system 'fake_system' refused: angle_states names unknown state 'phi' (states: a, b, c)",
        ),
        ('("c", "c")', "system 'fake_system' refused: angle_states names a state twice"),
    ],
)
def test_unknown_angle_state_is_refused_naming_the_plugin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, angles: str, expected: str
) -> None:
    install_fake_distribution(tmp_path, monkeypatch, with_angle_states(angles))
    with pytest.raises(UserInputError) as info:
        plugins.get_registry().check_system("fake_system")
    assert str(info.value).startswith(f"plugin 'fake': {expected}"), str(info.value)


def test_declared_angle_state_is_accepted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    install_fake_distribution(tmp_path, monkeypatch, with_angle_states('("c",)'))
    system = plugins.get_registry().check_system("fake_system")
    assert system.angle_states == ("c",) and system.angle_indices == (2,)


def test_plugin_whose_build_returns_the_wrong_type(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source = plugin_source().replace("    return System(", "    return dict(")
    install_fake_distribution(tmp_path, monkeypatch, source)
    with pytest.raises(
        UserInputError, match=r"plugin 'fake': system 'fake_system' refused: build\(\) must return"
    ):
        plugins.get_registry().check_system("fake_system")


def test_plugin_that_fails_to_import_is_listed_as_broken(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    install_fake_distribution(tmp_path, monkeypatch, "import no_such_module_for_cacto\n")
    registry = plugins.get_registry()
    (broken,) = registry.broken
    assert broken.provider.label == "fake" and broken.provider.distribution == "fake_dist"
    assert broken.reason == "failed to import: No module named 'no_such_module_for_cacto'"
    assert set(registry.systems) >= BUILTIN_SYSTEMS
    # A name it may have provided is unknown, and the message points at the broken plugin.
    with pytest.raises(UserInputError, match=r"unknown system 'fake_system' .*failed to load.*'fake'"):
        registry.system("fake_system")
    result = CliRunner().invoke(cli(), ["systems", "--json"])
    assert result.exit_code == 0, result.output
    rows = {row["name"]: row for row in json.loads(result.stdout)}
    assert rows["fake"]["kind"] == "plugin"
    assert rows["fake"]["status"] == "broken: failed to import: No module named 'no_such_module_for_cacto'"


def test_plugin_hook_returning_a_non_list(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source = "from cacto_cli import hookimpl\n\n@hookimpl\ndef cacto_register_systems():\n    return 3\n"
    install_fake_distribution(tmp_path, monkeypatch, source)
    (broken,) = plugins.get_registry().broken
    assert broken.reason == "cacto_register_systems() must return a list of system plugins"


def test_plugin_hook_that_raises(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source = "from cacto_cli import hookimpl\n\n@hookimpl\ndef cacto_register_costs():\n    return 1 / 0\n"
    install_fake_distribution(tmp_path, monkeypatch, source)
    registry = plugins.get_registry()
    (broken,) = registry.broken
    assert broken.reason == "cacto_register_costs() raised ZeroDivisionError: division by zero"
    assert set(registry.costs) >= BUILTIN_COSTS


def test_bad_plugin_at_the_command_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Using it: exit 2, one line on stderr naming the plugin, no traceback; the rest works."""
    install_fake_distribution(tmp_path, monkeypatch, plugin_source(dynamics="ca.vertcat(x[0], x[1])"))
    config = tmp_path / "fake.yaml"
    config.write_text("system:\n  name: fake_system\ncost:\n  name: fake_cost\n")
    result = CliRunner().invoke(cli(), ["solve", str(config), "--x0", "0,0,0"])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(
        f"error: {config}: system: plugin 'fake': system 'fake_system' refused: dynamics output 0"
    )
    assert CliRunner().invoke(cli(), ["systems"]).exit_code == 0


# --- the example plugin package (examples/plugin-pendulum) ---------------------------------------


@pytest.fixture
def pendulum(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The example package on sys.path with its entry point, as `pip install` would make it."""
    monkeypatch.syspath_prepend(str(PENDULUM_EXAMPLE))
    # An installed copy of the example (site-packages) may have been imported already: use this tree's.
    for name in [m for m in sys.modules if m.startswith("cacto_pendulum")]:
        monkeypatch.delitem(sys.modules, name)
    install_fake_distribution(
        tmp_path,
        monkeypatch,
        "",
        dist="cacto_pendulum",
        version="0.1.0",
        entry_name="pendulum",
        entry_value="cacto_pendulum.plugin",
        module_file=None,
    )
    return plugins.get_registry()


def test_example_entry_point_matches_its_pyproject() -> None:
    text = (PENDULUM_EXAMPLE / "pyproject.toml").read_text()
    assert '[project.entry-points.cacto]\npendulum = "cacto_pendulum.plugin"' in text


def test_example_pendulum_is_listed(pendulum) -> None:
    assert "pendulum" in pendulum.systems
    assert "tip_target" in pendulum.costs
    assert pendulum.systems["pendulum"].module == "cacto_pendulum.plugin"


def pendulum_np(x, u, dt, m=1.0, length=1.0, g=9.81, b=0.1):
    theta, omega = x
    acceleration = (u[0] - b * omega - m * g * length * math.sin(theta)) / (m * length**2)
    omega_next = omega + dt * acceleration
    return np.array([theta + dt * omega_next, omega_next])


def test_example_pendulum_dynamics_and_cost(pendulum) -> None:
    loaded = load_config(PENDULUM_EXAMPLE / "pendulum.yaml")
    system, cost = loaded.system, loaded.cost
    assert (system.state_names, system.control_names) == (("theta", "omega"), ("tau",))
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = rng.uniform(system.sampling_low, system.sampling_high)
        u = rng.uniform(-5, 5, 1)
        np.testing.assert_allclose(
            np.asarray(system.dynamics(x, u)).ravel(), pendulum_np(x, u, system.dt), rtol=0, atol=1e-12
        )
        tip = np.array([math.sin(x[0]), -math.cos(x[0])])
        np.testing.assert_allclose(np.asarray(system.end_effector(x)).ravel(), tip, atol=1e-14)
        distance2 = float(np.sum((tip - [0.0, 1.0]) ** 2))
        ratio = u[0] / 5.0
        assert float(cost.running(x, u)) == pytest.approx(distance2 + 0.01 * ratio**2 + ratio**10, rel=1e-12)
        assert float(cost.terminal(x)) == pytest.approx(10.0 * distance2, rel=1e-12, abs=1e-14)
    assert loaded.regions["hard"].initial_states(system.state_names).shape == (13 * 9, 2)
