"""YAML configuration: shipped files, defaults, ``--set`` overrides and one-line errors (exit 2)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from cacto_cli.config import (
    SCHEMA,
    apply_overrides,
    dump_config,
    load_config,
    load_resolved,
    parse_override,
    read_yaml,
)
from cacto_cli.errors import UserInputError
from cacto_cli.plugins import get_registry

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "plugins").glob("*.yaml"))


def write(tmp_path: Path, text: str, name: str = "config.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


MINIMAL = "system:\n  name: double_integrator\ncost:\n  name: reach_avoid\n"


# --- shipped files and defaults ------------------------------------------------------------------


def test_the_expected_configs_are_shipped() -> None:
    names = {p.name for p in SHIPPED}
    assert {"single_integrator_1d.yaml", "double_integrator.yaml", "dubins.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_each_shipped_yaml_loads(path: Path) -> None:
    loaded = load_config(path)
    assert loaded.system.name == loaded.data["system"]["name"]
    assert loaded.cost.name == loaded.data["cost"]["name"]
    assert set(loaded.data) == {"system", "task", "cost", *SCHEMA}
    for section, fields in SCHEMA.items():
        assert set(loaded.data[section]) == set(fields), section
    # Every key the file states is kept as written.
    raw = read_yaml(path)
    for section, table in raw.items():
        for key, value in table.items():
            resolved = loaded.data[section][key]
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                assert resolved == pytest.approx(value), f"{section}.{key}"
            else:
                assert resolved == value, f"{section}.{key}"


def test_double_integrator_yaml_carries_reference_defaults() -> None:
    data = load_config(REPO / "plugins" / "double_integrator.yaml").data
    assert data["task"]["dt"] == 0.05
    assert data["task"]["horizon"] == 200
    assert data["task"]["sampling_low"] == [-15.0, -15.0, -6.0, -6.0]
    assert data["task"]["control_max"] == [2.0, 2.0]
    training = data["training"]
    assert training["e_update"] == 200
    assert training["updates_per_iteration"] == list(range(1000, 16001, 3000))
    assert training["max_updates"] == 50000
    assert training["batch_size"] == 128
    assert training["buffer_size"] == 2**16
    assert training["lr_critic"] == 5e-4
    assert training["lr_actor"] == 1e-3
    assert training["tau"] == 1e-3
    assert training["td_steps"] == 50
    # Four deliberate departures from the reference, measured in docs/results.md: k_s 10 instead
    # of 1000 (the k_s sweep), no actor regularization (1e-2 collapses the actor), SIREN omega0
    # 10 (30 leaves the critic unfit) and the naive warm start as a challenger in every TO phase.
    assert training["k_s"] == 10.0
    assert training["compare_naive"] == 1.0
    assert training["reg_l1"] == training["reg_l2"] == 0.0
    assert data["networks"]["critic_type"] == "sine"
    assert data["networks"]["critic_hidden"] == [64, 64, 128, 128]
    assert data["networks"]["omega0"] == 10.0
    assert data["networks"]["actor_hidden"] == [256, 256]


def test_dubins_yaml_carries_reference_defaults() -> None:
    data = load_config(REPO / "plugins" / "dubins.yaml").data
    assert data["task"]["horizon"] == 500
    assert data["task"]["control_max"] == [2.0, 1.0]
    assert data["task"]["sampling_low"][2] == pytest.approx(-math.pi)
    training = data["training"]
    assert training["e_update"] == 250
    # The paper's ramp capped at 15,000, stopped at 95,000 updates = its ninth iteration's end.
    assert training["updates_per_iteration"] == [1000, 4000, 7000, 10000, 13000, 15000]
    assert training["max_updates"] == 95000 == sum(training["updates_per_iteration"]) + 3 * 15000
    assert training["buffer_size"] == 262144
    assert training["batch_size"] == 64
    assert training["td_steps"] == 125


def test_defaults_fill_in(tmp_path: Path) -> None:
    loaded = load_config(write(tmp_path, MINIMAL))
    data = loaded.data
    for section, fields in SCHEMA.items():
        for key, spec in fields.items():
            assert data[section][key] == spec.default, f"{section}.{key}"
    registry = get_registry()
    assert data["system"] == {"name": "double_integrator", **registry.system("double_integrator").defaults()}
    assert data["cost"] == {"name": "reach_avoid", **registry.cost("reach_avoid").defaults()}
    assert loaded.system.horizon == 200
    assert "hard" in loaded.regions


def test_empty_sections_and_numbers_are_normalized(tmp_path: Path) -> None:
    text = MINIMAL + "training:\n  k_s: 0\n  lr_actor: 1e-3\nto:\n"
    data = load_config(write(tmp_path, text)).data
    assert data["training"]["k_s"] == 0.0 and isinstance(data["training"]["k_s"], float)
    # YAML 1.1 would read 1e-3 as a string; the loader reads it as the number a user means.
    assert data["training"]["lr_actor"] == 1e-3
    assert data["to"]["solver"] == "fatrop"


def test_resolved_config_round_trips(tmp_path: Path) -> None:
    loaded = load_config(REPO / "plugins" / "dubins.yaml", ["training.k_s=0"])
    out = tmp_path / "config.yaml"
    dump_config(loaded.data, out)
    again = load_config(out)
    assert again.data == loaded.data
    assert load_resolved(copy.deepcopy(loaded.data)).data == loaded.data


def test_config_regions_are_added(tmp_path: Path) -> None:
    text = MINIMAL + (
        "evaluation:\n  regions:\n    corner:\n      axes: [x, y]\n      low: [10, 10]\n"
        "      high: [12, 11]\n      mesh: 0.5\n      fixed: {vx: 1.0}\n"
    )
    loaded = load_config(write(tmp_path, text))
    region = loaded.regions["corner"]
    states = region.initial_states(loaded.system.state_names)
    assert states.shape == (5 * 3, 4)
    np.testing.assert_array_equal(states[:, 2], 1.0)
    assert "hard" in loaded.regions


# --- --set overrides -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "parts", "value"),
    [
        ("training.k_s=0", ["training", "k_s"], 0),
        ("training.lr_critic=1e-3", ["training", "lr_critic"], 1e-3),
        ("training.tau=0.5", ["training", "tau"], 0.5),
        ("training.monte_carlo=true", ["training", "monte_carlo"], True),
        ("to.solver=ipopt", ["to", "solver"], "ipopt"),
        ("cost.goal=[1, 2.5]", ["cost", "goal"], [1, 2.5]),
        ("cost.obstacles=[]", ["cost", "obstacles"], []),
        ("system.urdf=", ["system", "urdf"], ""),
        ("evaluation.regions.box.mesh=0.5", ["evaluation", "regions", "box", "mesh"], 0.5),
        ("x=a=b", ["x"], "a=b"),
    ],
)
def test_parse_override_types(text: str, parts: list[str], value) -> None:
    got_parts, got_value = parse_override(text)
    assert got_parts == parts
    assert got_value == value
    assert type(got_value) is type(value)


@pytest.mark.parametrize("text", ["training.k_s", ".k_s=1", "training..k_s=1"])
def test_parse_override_refuses_malformed(text: str) -> None:
    with pytest.raises(UserInputError) as info:
        parse_override(text)
    assert "--set" in str(info.value)
    assert "\n" not in str(info.value)


def test_apply_overrides_nested_keys() -> None:
    data = {"training": {"k_s": 1000.0, "tau": 0.001}, "system": {"name": "dubins"}}
    out = apply_overrides(data, ["training.k_s=0", "evaluation.regions.box.mesh=0.5", "system.horizon=50"])
    assert out["training"] == {"k_s": 0, "tau": 0.001}
    assert out["evaluation"] == {"regions": {"box": {"mesh": 0.5}}}
    assert out["system"] == {"name": "dubins", "horizon": 50}
    # The input is not modified.
    assert data == {"training": {"k_s": 1000.0, "tau": 0.001}, "system": {"name": "dubins"}}


def test_apply_overrides_refuses_descending_into_a_value() -> None:
    with pytest.raises(UserInputError) as info:
        apply_overrides({"training": {"k_s": 1.0}}, ["training.k_s.x=1"])
    assert "'k_s' is not a section" in str(info.value)


def test_overrides_through_load_config() -> None:
    path = REPO / "plugins" / "double_integrator.yaml"
    # system.dt: the name before the task section, read as task.dt.
    loaded = load_config(path, ["task.horizon=60", "training.k_s=0", "cost.goal=[1, 2]", "system.dt=0.1"])
    assert loaded.system.horizon == 60
    assert loaded.system.dt == 0.1
    assert loaded.data["task"]["dt"] == 0.1 and "dt" not in loaded.data["system"]
    assert loaded.data["training"]["k_s"] == 0.0
    assert loaded.data["cost"]["goal"] == [1, 2]
    # The goal moved: the terminal cost is lowest near (1, 2) now, not near (-7, 0).
    near_new = float(loaded.cost.terminal(np.array([1.0, 2.0, 0, 0])))
    near_old = float(loaded.cost.terminal(np.array([-7.0, 0.0, 0, 0])))
    assert near_new < near_old
    swapped = load_config(
        REPO / "plugins" / "single_integrator_1d.yaml", ["system.name=single_integrator_1d"]
    )
    assert swapped.system.n == 1


def test_override_of_unknown_key_names_file_and_key() -> None:
    path = REPO / "plugins" / "double_integrator.yaml"
    with pytest.raises(UserInputError) as info:
        load_config(path, ["training.k_S=0"])
    assert str(info.value) == f"{path}: training.k_S: unknown key (did you mean 'k_s'?)"


# --- bad configurations: one line naming the file and the key ------------------------------------

BAD_CASES = {
    "unknown-key": ("training:\n  k_S: 0\n", ["training.k_S", "did you mean 'k_s'"]),
    "unknown-plugin-key": ("cost:\n  w_dd: 1.0\n", ["cost.w_dd", "did you mean 'w_d'"]),
    "unknown-section": ("trainig:\n  k_s: 0\n", ["trainig", "did you mean 'training'"]),
    "wrong-type-int": ("training:\n  batch_size: big\n", ["training.batch_size", "integer"]),
    "wrong-type-bool": ("training:\n  k_s: true\n", ["training.k_s", "number"]),
    "wrong-type-list": ("training:\n  updates_per_iteration: 5\n", ["training.updates_per_iteration"]),
    "wrong-type-plugin": ("system:\n  urdf: 3\n", ["system.urdf", "string"]),
    "wrong-type-task": ("task:\n  dt: fast\n", ["task.dt", "number"]),
    "wrong-type-int-task": ("task:\n  horizon: 1.5\n", ["task.horizon", "integer"]),
    "task-unknown-key": ("task:\n  dtt: 0.1\n", ["task.dtt", "did you mean 'dt'"]),
    "task-horizon-zero": ("task:\n  horizon: 0\n", ["task.horizon", "integer in 2..10000"]),
    "task-sampling-order": (
        "task:\n  sampling_low: [0, 0, 0, 0]\n  sampling_high: [1, -1, 1, 1]\n",
        ["task.sampling_high[1]", "greater than sampling_low[1] = 0"],
    ),
    "task-sampling-length": (
        "task:\n  sampling_low: [0, 0, 0]\n  sampling_high: [1, 1, 1]\n",
        ["task.sampling_low", "expected 4 numbers (one per state: x, y, vx, vy), got 3"],
    ),
    "task-control-length": ("task:\n  control_max: [1]\n", ["task.control_max", "one per control: ax, ay"]),
    "task-control-negative": ("task:\n  control_max: [1, -1]\n", ["task.control_max[1]", "> 0"]),
    "task-scale-zero": ("task:\n  state_scale: [1, 1, 0, 1]\n", ["task.state_scale[2]", "> 0"]),
    "task-integrator-unknown": ("task:\n  integrator: rk5\n", ["task.integrator", "did you mean 'rk4'"]),
    "task-integrator-discrete": ("task:\n  integrator: rk4\n", ["task.integrator", "discrete dynamics"]),
    "task-evaluation-rows": (
        "task:\n  evaluation_states: [[1, 2]]\n",
        ["task.evaluation_states", "rows of 4 numbers"],
    ),
    "task-region": (
        "task:\n  regions:\n    corner: {axes: [x, q], low: [0, 0], high: [1, 1], mesh: 1}\n",
        ["task.regions.corner.axes[1]", "'q'"],
    ),
    "task-key-twice": ("system:\n  dt: 0.1\ntask:\n  dt: 0.2\n", ["system.dt", "also given as task.dt"]),
    "wrong-type-section": ("to: 3\n", ["to", "mapping"]),
    "out-of-range": ("training:\n  tau: 2\n", ["training.tau", "(0, 1]"]),
    "out-of-range-int": ("executor:\n  workers: -1\n", ["executor.workers", "in 0..1024"]),
    "out-of-range-fraction": (
        "training:\n  full_horizon_fraction: 1.5\n",
        ["training.full_horizon_fraction", "[0, 1]"],
    ),
    "out-of-range-task": ("task:\n  dt: -0.1\n", ["task.dt", "> 0"]),
    "out-of-range-list": (
        "training:\n  updates_per_iteration: [10, -1]\n",
        ["training.updates_per_iteration"],
    ),
    "wrong-type-bool-flag": ("networks:\n  embed_angles: 1\n", ["networks.embed_angles", "true or false"]),
    "bad-choice": ("networks:\n  critic_type: sin\n", ["networks.critic_type", "did you mean 'sine'"]),
    "bad-plugin-value": ("cost:\n  goal: [1]\n", ["cost.goal", "a list of 2 numbers"]),
    "unknown-system": ("system:\n  name: double_integrater\n", ["system.name", "'double_integrator'"]),
    "unknown-cost": ("cost:\n  name: reach_avoud\n", ["cost.name", "did you mean 'reach_avoid'"]),
    "malformed-region": (
        "evaluation:\n  regions:\n    corner: {axes: [x, y], low: 0, high: [1, 1], mesh: 1}\n",
        ["evaluation.regions.corner.low", "a list of 2 numbers"],
    ),
    "region-not-mapping": ("evaluation:\n  regions:\n    corner: [1, 2]\n", ["evaluation.regions.corner"]),
    "region-unknown-state": (
        "evaluation:\n  regions:\n    corner: {axes: [x, q], low: [0, 0], high: [1, 1], mesh: 1}\n",
        ["evaluation.regions.corner", "'q'"],
    ),
    "region-missing-mesh": (
        "evaluation:\n  regions:\n    corner: {axes: [x, y], low: [0, 0], high: [1, 1]}\n",
        ["evaluation.regions.corner.mesh", "missing"],
    ),
    "region-unknown-key": (
        "evaluation:\n  regions:\n    corner: {axes: [x], low: [0], high: [1], mesh: 1, meshh: 2}\n",
        ["evaluation.regions.corner.meshh", "did you mean 'mesh'"],
    ),
}


def bad_config_text(fragment: str) -> str:
    """MINIMAL merged with a fragment that may replace the system/cost section's keys."""
    system = {"name": "double_integrator"}
    cost = {"name": "reach_avoid"}
    lines = []
    current = None
    for line in fragment.splitlines():
        if line in ("system:", "cost:"):
            current = system if line == "system:" else cost
            continue
        if current is not None and line.startswith("  "):
            key, _, value = line.strip().partition(": ")
            current[key] = value
            continue
        current = None
        lines.append(line)
    head = "system:\n" + "".join(f"  {k}: {v}\n" for k, v in system.items())
    head += "cost:\n" + "".join(f"  {k}: {v}\n" for k, v in cost.items())
    return head + "\n".join(lines) + "\n"


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_config_is_one_line_naming_file_and_key(tmp_path: Path, case: str) -> None:
    fragment, expected = BAD_CASES[case]
    path = write(tmp_path, bad_config_text(fragment))
    with pytest.raises(UserInputError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    for part in expected:
        assert part in message, (case, message)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    with pytest.raises(UserInputError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: file not found"


def test_invalid_yaml_names_file_and_line(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + "training:\n  k_s: [1, 2\n  tau: 0.1\n")
    with pytest.raises(UserInputError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: invalid YAML (line ")


def test_top_level_must_be_a_mapping(tmp_path: Path) -> None:
    path = write(tmp_path, "- system\n- cost\n")
    with pytest.raises(UserInputError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ")


def test_missing_system_name(tmp_path: Path) -> None:
    path = write(tmp_path, "system:\n  dt: 0.1\ncost:\n  name: reach_avoid\n")
    with pytest.raises(UserInputError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: system.name: missing")


# --- the same errors at the command line: exit 2, one line on stderr, no traceback ---------------


@pytest.fixture
def solve_app() -> typer.Typer:
    """The Typer app, for tests that run ``cacto solve`` (skipped until that command exists)."""
    from cacto_cli.app import app

    if "solve" not in typer.main.get_command(app).commands:  # type: ignore[attr-defined]
        pytest.skip("`cacto solve` is not there yet")
    return app


CLI_CASES = [
    "unknown-key",
    "unknown-section",
    "wrong-type-int",
    "out-of-range",
    "out-of-range-task",
    "task-sampling-length",
    "unknown-system",
    "unknown-cost",
    "malformed-region",
]


def assert_one_line_exit_2(result, *parts: str) -> None:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    for part in parts:
        assert part in lines[0], (part, lines[0])


@pytest.mark.parametrize("case", CLI_CASES)
def test_cli_bad_config_exit_2(solve_app: typer.Typer, tmp_path: Path, case: str) -> None:
    fragment, expected = BAD_CASES[case]
    path = write(tmp_path, bad_config_text(fragment))
    result = CliRunner().invoke(solve_app, ["solve", str(path), "--x0", "0,0,0,0"])
    assert_one_line_exit_2(result, str(path), *expected)


def test_cli_missing_file_exit_2(solve_app: typer.Typer, tmp_path: Path) -> None:
    path = tmp_path / "missing.yaml"
    result = CliRunner().invoke(solve_app, ["solve", str(path), "--x0", "0,0,0,0"])
    assert_one_line_exit_2(result, str(path))


def test_cli_invalid_yaml_exit_2(solve_app: typer.Typer, tmp_path: Path) -> None:
    path = write(tmp_path, "system: [unclosed\n")
    result = CliRunner().invoke(solve_app, ["solve", str(path), "--x0", "0,0,0,0"])
    assert_one_line_exit_2(result, str(path), "invalid YAML")
