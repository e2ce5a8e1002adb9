"""Every key of the schema against hostile values: each is accepted or refused in one line naming it.

The table is built from the schema itself (every framework setting, every ``task:`` key, every
option of every shipped system and cost plugin), not from a hand list, so a new key is covered the
day it is added. The whole table goes through the configuration loader and the plugins' build (what
``cacto train`` does before it makes a run directory); a deterministic sample of it goes through
``cacto train`` for one tiny iteration.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli import plugin_options
from cacto_cli.app import app
from cacto_cli.config import apply_overrides, build_problem_parts, read_yaml, resolve_settings
from cacto_cli.errors import UserInputError
from cacto_cli.plugins import get_registry
from cacto_cli.settings import iter_fields
from cacto_cli.task import TASK_KEYS

REPO = Path(__file__).resolve().parents[1]
BASE = str(REPO / "plugins" / "single_integrator_1d.yaml")

# What an attacker (or a typo) puts in: --set KEY=TEXT, parsed as the command line parses it.
HOSTILE = {
    "NaN": ".nan",
    "+inf": ".inf",
    "-inf": "-.inf",
    "-1": "-1",
    "0": "0",
    "1e308": "1e308",
    "1e23": "1e23",
    "a huge integer": "99999999999999999999999",
    "a string": "abc",
    "a bool": "true",
    "a list": "[1, 2]",
    "a dict": "{a: 1}",
}


@cache
def shipped_config_of() -> dict[tuple[str, str], str]:
    """(kind, plugin name) -> a shipped configuration that uses it."""
    out: dict[tuple[str, str], str] = {}
    for path in sorted((REPO / "plugins").glob("*.yaml")):
        data = read_yaml(path)
        for kind in ("system", "cost"):
            out.setdefault((kind, data[kind]["name"]), str(path))
    return out


def plugin_option_names(options: object) -> list[str]:
    """The option names a plugin declares (a schema's fields or a mapping's keys)."""
    if plugin_options.is_schema(options):
        return [spec.name for spec in plugin_options.describe(options)]  # type: ignore[arg-type]
    assert isinstance(options, dict)
    return list(options)


@cache
def schema_keys() -> list[tuple[str, str]]:
    """(configuration, key) for every key of the schema, each with a configuration it applies to."""
    keys = [(BASE, spec.key) for spec in iter_fields()]
    keys += [(BASE, f"task.{key}") for key in TASK_KEYS]
    registry = get_registry()
    configs = shipped_config_of()
    for kind, table in (("system", registry.systems), ("cost", registry.costs)):
        for name, entry in table.items():
            if entry.plugin is None or (kind, name) not in configs:
                continue  # not usable here, or no shipped configuration (checked below)
            keys += [
                (configs[kind, name], f"{kind}.{option}")
                for option in plugin_option_names(entry.plugin.options)
            ]
    return keys


def refusal(config: str, key: str, text: str) -> str | None:
    """None when ``--set KEY=TEXT`` resolves and builds, else the one-line error it gives."""
    data = apply_overrides(read_yaml(config), [f"{key}={text}"])
    try:
        settings = resolve_settings(data, config, notices=False)
        build_problem_parts(settings, config)
    except UserInputError as exc:
        return str(exc)
    return None


def test_every_shipped_plugin_has_a_configuration_in_the_table() -> None:
    registry = get_registry()
    builtin = {(kind, name) for kind, table in (("system", registry.systems), ("cost", registry.costs))
               for name, entry in table.items() if entry.module.startswith("cacto_plugins")
               and entry.plugin is not None and plugin_option_names(entry.plugin.options)}  # fmt: skip
    # urdf takes the options of manipulator_3dof and ur5 (one build_robot), which are in the table
    missing = builtin - set(shipped_config_of()) - {("system", "urdf")}
    assert not missing
    assert len(schema_keys()) > 80


@cache
def outcomes() -> dict[tuple[str, str, str], str | None]:
    return {(config, key, label): refusal(config, key, text)
            for config, key in schema_keys() for label, text in HOSTILE.items()}  # fmt: skip


def test_every_key_takes_or_refuses_every_hostile_value_in_one_line_naming_it() -> None:
    bad = []
    for (_config, key, label), message in outcomes().items():
        if message is None:
            continue
        named = key in message or key.rsplit(".", 1)[1] in message  # a pair of keys: "centers and depths"
        if "\n" in message or not named:
            bad.append(f"{key} = {label}: {message!r}")
    assert not bad, "\n".join(bad)


def test_no_number_beyond_its_bound_is_accepted() -> None:
    beyond = ("NaN", "+inf", "-inf", "1e308", "1e23", "a huge integer")
    accepted = [(key, label) for (_, key, label), message in outcomes().items()
                if message is None and label in beyond]  # fmt: skip
    assert not accepted


# Accepted values that would train a different thing than a tiny step on this machine: a compiled
# update (tens of seconds), a device or a cluster that may not be here.
NOT_TRAINED = ("training.compile", "training.device", "executor.kind", "executor.address")


def sample(cases: list[tuple[str, str, str]], count: int) -> list[tuple[str, str, str]]:
    """``count`` cases spread evenly over ``cases`` (deterministic: the same on every run)."""
    step = max(1, len(cases) // count)
    return cases[::step][:count]


def accepted_base_cases() -> list[tuple[str, str, str]]:
    return [(config, key, label) for (config, key, label), message in outcomes().items()
            if message is None and config == BASE and key not in NOT_TRAINED]  # fmt: skip


def refused_cases() -> list[tuple[str, str, str]]:
    return [case for case, message in outcomes().items() if message is not None]


def test_a_sample_of_the_accepted_values_trains_a_tiny_step(tmp_path: Path) -> None:
    cases = sample(accepted_base_cases(), 5)
    assert len(cases) == 5
    for i, (config, key, label) in enumerate(cases):
        run = tmp_path / f"run{i}"
        args = ["train", config, "--run-dir", str(run), "--iterations", "1"]
        for option in [*TINY_TOY, f"{key}={HOSTILE[label]}"]:
            args += ["--set", option]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, (key, label, result.output)
        assert (run / "checkpoints").is_dir() and any((run / "checkpoints").iterdir())


@pytest.mark.parametrize("index", range(8))
def test_a_sample_of_the_refused_values_exits_2_with_one_line_and_no_run(tmp_path: Path, index: int) -> None:
    config, key, label = sample(refused_cases(), 8)[index]
    run = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["train", config, "--run-dir", str(run), "--set", f"{key}={HOSTILE[label]}"]
    )
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and key.rsplit(".", 1)[1] in lines[0] and "Traceback" not in result.output
    assert not run.exists()
