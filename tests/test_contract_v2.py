"""Contract v2: plugins that cannot stop unrelated commands, costs checked against their own system,
build failures as one line, the autoload switches.

Third-party plugins are written as throw-away distributions on ``sys.path`` (``fake_plugins``).
"""

from __future__ import annotations

import json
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
QUICKSTART = REPO / "plugins" / "quickstart.yaml"

# A 4-state system (a cart with a pole-mass option that the build divides by) and a cost that reads
# x[3], the state only a 4-state system has.
FOUR_STATE_PLUGIN = """
import casadi as ca
import numpy as np

from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin, System, SystemPlugin


def build_cart(options):
    dt = 0.1
    inverse = 1.0 / (options["pole_mass"] - 0.5)  # ZeroDivisionError for pole_mass = 0.5
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    x_next = ca.vertcat(x[0] + dt * x[2], x[1] + dt * x[3], x[2] + dt * u[0], x[3] - dt * inverse * x[1])
    f = ca.Function("f", [x, u], [x_next])
    return System(
        name="cart4", state_names=("p", "q", "v", "w"), control_names=("f",), dt=dt, horizon=10,
        dynamics=f, end_effector=ca.Function("p", [x], [x[0:2]]),
        sampling_low=np.array([-1.0, -1.0, -1.0, 2.0]), sampling_high=np.array([1.0, 1.0, 1.0, 4.0]),
        state_scale=np.ones(4), control_max=np.ones(1),
    )


def build_speed_cost(system, options):
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    # x[3] exists only in a 4-state system; log(x[3] - shift) is NaN at the box centre for shift >= 3.
    log_w = ca.log(x[3] - options["shift"])
    running = ca.Function("l", [x, u], [log_w + ca.sumsqr(x) + ca.sumsqr(u)])
    return Cost("speed", running, ca.Function("l_T", [x], [log_w]))


@hookimpl
def cacto_register_systems():
    return [SystemPlugin("cart4", "a 4-state test system", {"pole_mass": 1.0}, build_cart)]


@hookimpl
def cacto_register_costs():
    return [CostPlugin("speed", "a cost that reads x[3]", {"shift": 0.0}, build_speed_cost)]
"""


def _system_plugin(name: str, label: str) -> str:
    return f"""
from cacto_cli import hookimpl
from cacto_cli.contracts import SystemPlugin


def build(options):
    raise AssertionError("never built in these tests")


@hookimpl
def cacto_register_systems():
    return [SystemPlugin({name!r}, "from {label}", {{}}, build)]
"""


@pytest.fixture(autouse=True)
def fresh_registry(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    monkeypatch.delenv("CACTO_DISABLE_PLUGINS", raising=False)
    before = set(sys.modules)
    plugins.clear_registry_cache()
    yield
    plugins.clear_registry_cache()
    for name in set(sys.modules) - before:
        if name.startswith("v2_"):
            del sys.modules[name]


def install(root: Path, monkeypatch: pytest.MonkeyPatch, source: str, module: str, entry: str) -> None:
    write_distribution(root, source, dist=f"{module}_dist", module=module, entry_name=entry)
    monkeypatch.syspath_prepend(str(root))
    plugins.clear_registry_cache()


def cli():
    from cacto_cli.app import app

    return app


def solve_quickstart() -> object:
    return CliRunner().invoke(
        cli(), ["solve", str(QUICKSTART), "--x0", "2,0,0,0", "--set", "system.horizon=10"]
    )


# --- a broken plugin stops nothing that does not use it -------------------------------------------


def test_a_plugin_that_fails_to_import_does_not_affect_the_builtins(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, "raise RuntimeError('half-installed')\n", "v2_broken", "broken")
    result = solve_quickstart()
    assert result.exit_code == 0, result.output
    listed = CliRunner().invoke(cli(), ["systems", "--json"])
    assert listed.exit_code == 0, listed.output
    rows = {row["name"]: row for row in json.loads(listed.stdout)}
    assert rows["broken"]["status"] == "broken: failed to import: RuntimeError: half-installed"
    assert rows["double_integrator"]["status"] == "ok"


def test_a_plugin_that_breaks_the_contract_does_not_affect_the_builtins_and_using_it_is_exit_2(
    tmp_path, monkeypatch
) -> None:
    source = FOUR_STATE_PLUGIN.replace("[x[0:2]]", "[x[0:3]]")  # a 3-D end effector is fine ...
    source = source.replace("x[3] - dt * inverse * x[1])", "x[3])[0:3]")
    assert "[0:3]" in source  # ... a 3-D x_next is not
    install(tmp_path, monkeypatch, source, "v2_bad", "bad")
    assert solve_quickstart().exit_code == 0
    config = tmp_path / "bad.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n")
    result = CliRunner().invoke(cli(), ["solve", str(config), "--x0", "0,0,0,3"])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0] == (
        f"error: {config}: system: plugin 'bad': system 'cart4' refused: dynamics output 0 must have "
        "shape (4, 1), got (3, 1)"
    )
    rows = {r["name"]: r for r in json.loads(CliRunner().invoke(cli(), ["systems", "--json"]).stdout)}
    assert rows["cart4"]["status"].startswith(
        "broken: plugin 'bad': system 'cart4' refused: dynamics output 0"
    )


# --- duplicate names name both providers ----------------------------------------------------------


def test_two_third_party_plugins_with_one_name_name_both(tmp_path, monkeypatch) -> None:
    install(tmp_path / "a", monkeypatch, _system_plugin("twin", "a"), "v2_twin_a", "twin_a")
    install(tmp_path / "b", monkeypatch, _system_plugin("twin", "b"), "v2_twin_b", "twin_b")
    registry = plugins.get_registry()
    with pytest.raises(UserInputError) as info:
        registry.system("twin")
    message = str(info.value)
    assert "system 'twin' cannot be used: system 'twin' is provided by both" in message
    assert "v2_twin_a (v2_twin_a_dist 0.1)" in message and "v2_twin_b (v2_twin_b_dist 0.1)" in message
    assert "CACTO_DISABLE_PLUGINS" in message
    # Leaving one of them out makes the other one the system of that name.
    monkeypatch.setenv("CACTO_DISABLE_PLUGINS", "twin_b")
    entry = plugins.get_registry().entry("system", "twin")
    assert entry.module == "v2_twin_a" and entry.problem == ""


def test_a_third_party_reusing_a_builtin_name_names_both_and_the_builtin_stays(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, _system_plugin("dubins", "x"), "v2_clash", "clash")
    registry = plugins.get_registry()
    assert registry.systems["dubins"].module == "cacto_plugins.systems"
    (refused,) = registry.refused
    assert refused.problem.startswith("system 'dubins' is provided by both cacto_plugins.systems (cacto ")
    assert "and v2_clash (v2_clash_dist 0.1); the built-in is used, this one is ignored" in refused.problem
    listed = json.loads(CliRunner().invoke(cli(), ["systems", "--json"]).stdout)
    statuses = [row["status"] for row in listed if row["name"] == "dubins"]
    assert statuses[0] == "ok" and statuses[1].startswith("broken: system 'dubins' is provided by both")


# --- a cost is built for and checked against the system it is paired with -------------------------


def test_a_cost_for_a_four_state_system_validates_against_that_system(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    config = tmp_path / "four.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n")
    loaded = load_config(config)
    x, u = np.array([0.1, 0.2, 0.3, 3.0]), np.array([0.5])
    expected = np.log(3.0) + float(x @ x) + 0.25
    assert float(loaded.cost.running(x, u)) == pytest.approx(expected, rel=1e-12)
    # The same cost with a built-in 4-state system works too ...
    config.write_text(
        "system:\n  name: double_integrator\n  horizon: 10\ncost:\n  name: speed\n  shift: -10.0\n"
    )
    assert load_config(config).system.n == 4
    # ... and with a 2-state one it is a one-line error naming the system it was paired with.
    config.write_text("system:\n  name: single_integrator\ncost:\n  name: speed\n")
    with pytest.raises(UserInputError) as info:
        load_config(config)
    message = str(info.value)
    assert message.startswith(f"{config}: cost: plugin 'four': cost 'speed' failed to build: ")
    assert "(building it for system 'single_integrator')" in message and "\n" not in message


def test_a_nan_cost_names_the_system_actually_used(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    config = tmp_path / "four.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n  shift: 3.5\n")
    with pytest.raises(UserInputError) as info:
        load_config(config)
    assert str(info.value) == (
        f"{config}: cost.shift: plugin 'four': cost 'speed' refused with shift=3.5: running cost is not "
        "finite at the sample point of system 'cart4' (p=0, q=0, v=0, w=3)"
    )


# --- every build failure is exit 2 with one line naming the plugin and the option -----------------


def test_a_build_that_raises_for_a_non_default_option_is_exit_2_naming_plugin_and_option(
    tmp_path, monkeypatch
) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    config = tmp_path / "four.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n")
    ok = CliRunner().invoke(cli(), ["solve", str(config), "--x0", "0,0,0,3"])
    assert ok.exit_code == 0, ok.output
    result = CliRunner().invoke(
        cli(), ["solve", str(config), "--x0", "0,0,0,3", "--set", "system.pole_mass=0.5"]
    )
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert lines == [
        f"error: {config}: system.pole_mass: plugin 'four': system 'cart4' failed to build with "
        "pole_mass=0.5: ZeroDivisionError: float division by zero"
    ]


# --- the autoload switches ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "loaded"), [("1", False), ("true", False), ("0", True), ("false", True), ("", True)]
)
def test_autoload_switch_values(tmp_path, monkeypatch, value: str, loaded: bool) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    monkeypatch.setenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", value)
    registry = plugins.get_registry()
    assert ("cart4" in registry.systems) is loaded
    assert ("four" in registry.skipped) is not loaded
    assert "dubins" in registry.systems


def test_an_unknown_autoload_value_is_exit_2(monkeypatch) -> None:
    monkeypatch.setenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", "maybe")
    result = CliRunner().invoke(cli(), ["systems"])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        "error: CACTO_DISABLE_PLUGIN_AUTOLOAD='maybe': expected 1 (only the built-in plugins) or 0 "
        "(every plugin)"
    )


def test_loading_the_registry_builds_no_system(tmp_path, monkeypatch) -> None:
    """No plugin is built (and no adam-robotics imported) until a command uses it."""
    install(tmp_path, monkeypatch, _system_plugin("never_built", "x"), "v2_lazy", "lazy")
    registry = plugins.get_registry()
    assert "never_built" in registry.systems and "ur5" in registry.systems
    assert registry.systems["never_built"].status == "ok"  # its build would raise
    load_config(QUICKSTART)


def test_a_builtin_config_does_not_import_the_robot_dependencies() -> None:
    import os
    import subprocess

    code = (
        "import sys; from cacto_cli.config import load_config; from cacto_cli.plugins import get_registry; "
        f"load_config({str(QUICKSTART)!r}); get_registry().systems['ur5']; "
        "print(sorted(m for m in ('adam', 'pinocchio.casadi', 'urdf_parser_py') if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"
