"""Reliability (issue 11): every bad input is one line and exit 2, run directories survive kills,
one writer per run, and files written atomically.

The bad-input corpus runs each case through the real command line (CliRunner) and checks what a
user relies on: exit code 2, exactly one line on stderr that names the file and the key (or the
option), no traceback, and no run directory left behind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.config import MAX_DEPTH, dump_config, read_yaml
from cacto_cli.errors import UserInputError, brief
from cacto_cli.files import DirectoryLock, LockHeld, atomic_write_text
from cacto_cli.learning import loop as loop_module
from cacto_cli.learning.metrics import MetricsLog
from cacto_cli.run_dir import LOCK_FILE, RunDir

REPO = Path(__file__).resolve().parents[1]
TOY = str(REPO / "plugins" / "single_integrator_1d.yaml")
DI = str(REPO / "plugins" / "double_integrator.yaml")
HEAD_TOY = "system: {name: single_integrator_1d}\ncost: {name: three_minima}\n"
HEAD_DI = "system: {name: double_integrator}\ncost: {name: reach_avoid}\n"


def set_options(overrides: list[str]) -> list[str]:
    return [part for item in overrides for part in ("--set", item)]


def one_line_exit_2(args: list[str], progress: tuple[str, ...] = ()) -> str:
    """Run the CLI; assert exit 2 and one stderr line without a traceback; return the line.

    ``progress``: beginnings of progress lines that a command prints before it fails (not errors).
    """
    result = CliRunner().invoke(app, args)
    lines = [line for line in result.stderr.strip().splitlines() if not line.startswith(progress or "\0")]
    assert result.exit_code == 2, (args, result.exit_code, result.stderr, result.exception)
    assert len(lines) == 1, (args, result.stderr)
    assert "Traceback" not in result.output and "Traceback" not in result.stderr
    assert lines[0].startswith("error: "), lines
    return lines[0]


def alias_bomb(levels: int, indent: str = "    ") -> str:
    """A YAML list whose aliases expand to 9**levels values in a few lines."""
    text = "- &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
    for i in range(1, levels):
        text += f"{indent}- &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]\n"
    return text


def region(**changes: str) -> str:
    values = {"axes": "[x, y]", "low": "[0, 0]", "high": "[1, 1]", "mesh": "1"}
    values.update(changes)
    body = ", ".join(f"{k}: {v}" for k, v in values.items())
    return HEAD_DI + "evaluation:\n  regions:\n    r: {" + body + "}\n"


# --- the bad-input corpus: configuration files ------------------------------------------------------

# name -> (file bytes or text, command after the file ("show": config show; "solve": solve --x0),
#          the parts the one line must hold besides the file name)
CONFIG_CASES: dict[str, tuple[str | bytes, str, list[str]]] = {
    "utf16": ("system:\n  name: x\n".encode("utf-16"), "show", ["UTF-16"]),
    "latin1": (b"system:\n  name: \xe9t\xe9\n", "show", ["not UTF-8", "0xe9"]),
    "nul-byte-invalid-utf8": (b"\x00\xc3\x28", "show", ["not UTF-8"]),
    "nested-lists": ("a: " + "[" * 50000, "show", ["nested deeper than"]),
    "nested-mappings": ("a: " + "{b: " * 200 + "1" + "}" * 200, "show", ["nested deeper than"]),
    "nested-block": (
        "".join("  " * i + f"k{i}:\n" for i in range(100)) + "  " * 100 + "v\n",
        "show",
        ["nested deeper than"],
    ),
    "alias-bomb-updates": (
        HEAD_TOY + "training:\n  updates_per_iteration:\n    " + alias_bomb(9),
        "show",
        ["expands to more than", "line"],
    ),
    "alias-bomb-goal": (
        HEAD_DI.replace("cost: {name: reach_avoid}\n", "") + "cost:\n  name: reach_avoid\n"
        "  goal:\n    " + alias_bomb(7),
        "solve",
        ["expands to more than"],
    ),
    "alias-bomb-top-level": (
        "a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
        + "".join(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]\n" for i in range(1, 9)),
        "show",
        ["expands to more than"],
    ),
    "recursive-alias": ("a: &a [*a]\n", "show", ["alias refers to itself"]),
    "bad-date": ("a: 2020-13-45\n", "show", ["invalid YAML", "month"]),
    "not-a-mapping": ("- 1\n- 2\n", "show", ["top level must be a mapping"]),
    "tab-indent": ("system:\n\tname: x\n", "show", ["invalid YAML"]),
    "duplicate-anchor-undefined-alias": ("a: *nowhere\n", "show", ["invalid YAML"]),
    "strings-sampling-low": (
        HEAD_DI + "task: {sampling_low: [a, b, c, d]}\n",
        "solve",
        ["task.sampling_low[0]", "'a'"],
    ),
    "strings-centers": (
        "system: {name: single_integrator_1d}\ncost: {name: three_minima, centers: [a, b, c]}\n",
        "solve",
        ["cost.centers[0]", "'a'"],
    ),
    "bool-in-list": (
        "system: {name: single_integrator_1d}\ncost: {name: three_minima, depths: [1, true, 3]}\n",
        "solve",
        ["cost.depths[1]", "True"],
    ),
    "goal-nan": (
        HEAD_DI.replace("{name: reach_avoid}", "{name: reach_avoid, goal: [.nan, 0]}"),
        "solve",
        ["cost.goal[0]", "nan"],
    ),
    "goal-inf": (
        HEAD_DI.replace("{name: reach_avoid}", "{name: reach_avoid, goal: [0, .inf]}"),
        "solve",
        ["cost.goal[1]", "inf"],
    ),
    "obstacle-a-negative": (
        HEAD_DI.replace(
            "{name: reach_avoid}", "{name: reach_avoid, obstacles: [{center: [0, 0], a: -1, b: 1}]}"
        ),
        "solve",
        ["cost.obstacles[0].a", "-1"],
    ),
    "obstacle-b-nan": (
        HEAD_DI.replace(
            "{name: reach_avoid}", "{name: reach_avoid, obstacles: [{center: [0, 0], a: 1, b: .nan}]}"
        ),
        "solve",
        ["cost.obstacles[0].b"],
    ),
    "obstacle-center-nan": (
        HEAD_DI.replace(
            "{name: reach_avoid}", "{name: reach_avoid, obstacles: [{center: [.nan, 0], a: 1, b: 1}]}"
        ),
        "solve",
        ["cost.obstacles[0].center"],
    ),
    "urdf-missing": (
        "system: {name: double_integrator, urdf: /nonexistent.urdf}\ncost: {name: reach_avoid}\n",
        "solve",
        ["system.urdf", "/nonexistent.urdf", "not found"],
    ),
    "horizon-huge": (HEAD_TOY + "task: {horizon: 3000000}\n", "solve", ["task.horizon", "3000000", "10000"]),
    "region-mesh-nan": (region(mesh=".nan"), "solve", ["evaluation.regions.r.mesh", "nan"]),
    "region-mesh-zero": (region(mesh="0"), "solve", ["evaluation.regions.r.mesh", "> 0"]),
    "region-mesh-tiny": (region(mesh="1e-7"), "solve", ["evaluation.regions.r.mesh", "more than 100000"]),
    "region-low-nan": (region(low="[.nan, 0]"), "solve", ["evaluation.regions.r.low[0]", "nan"]),
    "region-high-inf": (region(high="[1, .inf]"), "solve", ["evaluation.regions.r.high[1]", "inf"]),
    "region-low-above-high": (region(low="[20, 0]"), "solve", ["evaluation.regions.r.high[0]", "low[0]"]),
    "region-low-short": (region(low="[0]"), "solve", ["evaluation.regions.r.low", "2 numbers"]),
    "region-low-strings": (region(low="[a, b]"), "solve", ["evaluation.regions.r.low[0]", "'a'"]),
    "region-t0-nan": (region(t0=".nan"), "solve", ["evaluation.regions.r.t0", "nan"]),
    "region-t0-off-grid": (region(t0="0.0123"), "solve", ["evaluation.regions.r.t0", "multiple of dt"]),
    "region-t0-past-horizon": (region(t0="1000.0"), "solve", ["evaluation.regions.r.t0", "multiple of dt"]),
    "region-seed-negative": (region(seed="-1"), "solve", ["evaluation.regions.r.seed", "-1"]),
    "region-seed-huge": (region(seed="99999999999999999999"), "solve", ["evaluation.regions.r.seed"]),
    "region-seed-float": (region(seed="1.5"), "solve", ["evaluation.regions.r.seed", "1.5"]),
    "region-axes-unknown": (region(axes="[x, q]"), "solve", ["evaluation.regions.r.axes[1]", "'q'"]),
    "region-axes-three": (region(axes="[x, y, vx]"), "solve", ["evaluation.regions.r.axes"]),
    "region-fixed-nan": (region(fixed="{vx: .nan}"), "solve", ["evaluation.regions.r.fixed.vx", "nan"]),
    "region-fixed-unknown": (region(fixed="{vz: 1}"), "solve", ["evaluation.regions.r.fixed", "'vz'"]),
    "region-sampled-reversed": (region(sampled="{vx: [1, 0]}"), "solve", ["evaluation.regions.r.sampled.vx"]),
    "region-unknown-key": (region(meshh="1"), "solve", ["evaluation.regions.r.meshh", "unknown key"]),
    "markup-close-key": (HEAD_DI + "training: {'[/]': 1}\n", "show", ["training.[/]", "unknown key"]),
    "markup-link-key": (
        HEAD_DI + "training: {'[link=http://x]a[/link]': 1}\n",
        "show",
        ["training.[link=http://x]a[/link]"],
    ),
    "markup-section": ("'[/b]': 1\n", "show", ["[/b]", "unknown section"]),
    "markup-value": (HEAD_DI + "to: {solver: '[/]'}\n", "show", ["to.solver", "'[/]'"]),
    "nan-list-shown": (
        HEAD_DI + "training: {updates_per_iteration: [.nan, 1]}\n",
        "show",
        ["training.updates_per_iteration", "[nan, 1]"],
    ),
    "huge-value-cut": (
        HEAD_DI + "training: {k_s: [" + ", ".join(["1"] * 2000) + "]}\n",
        "show",
        ["training.k_s", "..."],
    ),
    "seed-overflow": (
        HEAD_TOY + "training: {seed: 99999999999999999999}\n",
        "show",
        ["training.seed", "2**32"],
    ),
    "seed-negative": (HEAD_TOY + "training: {seed: -1}\n", "show", ["training.seed"]),
    "workers-huge": (HEAD_TOY + "executor: {workers: 100000}\n", "show", ["executor.workers", "1024"]),
    "workers-float": (HEAD_TOY + "executor: {workers: 1.5}\n", "show", ["executor.workers"]),
    "buffer-float": (HEAD_TOY + "training: {buffer_size: 1e12}\n", "show", ["training.buffer_size"]),
    "section-not-mapping": (HEAD_TOY + "training: 3\n", "show", ["training", "mapping"]),
    "unknown-section": (HEAD_TOY + "trainig: {}\n", "show", ["trainig", "did you mean 'training'"]),
    "empty-system": ("system: {}\ncost: {name: three_minima}\n", "show", ["system.name", "missing"]),
    "non-string-key": (HEAD_TOY + "training: {1: 2}\n", "show", ["training.1", "unknown key"]),
    "null-key": (HEAD_TOY + "training: {null: 2}\n", "show", ["training.None"]),
}
# More of each class: wrong types and ranges of every framework section, plugin options, overrides.
CONFIG_CASES.update(
    {
        "to-solver-unknown": (HEAD_TOY + "to: {solver: snopt}\n", "show", ["to.solver", "'snopt'"]),
        "to-tol-negative": (HEAD_TOY + "to: {tol: -1}\n", "show", ["to.tol", "> 0"]),
        "to-tol-nan": (HEAD_TOY + "to: {tol: .nan}\n", "show", ["to.tol", "nan"]),
        "to-max-iter-string": (HEAD_TOY + "to: {max_iter: many}\n", "show", ["to.max_iter", "'many'"]),
        "to-print-level-high": (HEAD_TOY + "to: {print_level: 99}\n", "show", ["to.print_level", "0..12"]),
        "to-max-seconds-inf": (HEAD_TOY + "to: {max_seconds: .inf}\n", "show", ["to.max_seconds", "inf"]),
        "training-tau-zero": (HEAD_TOY + "training: {tau: 0}\n", "show", ["training.tau", "(0, 1]"]),
        "training-updates-empty": (
            HEAD_TOY + "training: {updates_per_iteration: []}\n",
            "show",
            ["training.updates_per_iteration"],
        ),
        "training-updates-negative": (
            HEAD_TOY + "training: {updates_per_iteration: [10, -1]}\n",
            "show",
            ["training.updates_per_iteration", "positive integers"],
        ),
        "training-device-tpu": (HEAD_TOY + "training: {device: tpu}\n", "show", ["training.device", "'tpu'"]),
        "training-batch-bool": (HEAD_TOY + "training: {batch_size: true}\n", "show", ["training.batch_size"]),
        "training-fraction-above-one": (
            HEAD_TOY + "training: {full_horizon_fraction: 1.5}\n",
            "show",
            ["training.full_horizon_fraction", "[0, 1]"],
        ),
        "networks-hidden-zero": (
            HEAD_TOY + "networks: {critic_hidden: [16, 0]}\n",
            "show",
            ["networks.critic_hidden"],
        ),
        "networks-type-unknown": (
            HEAD_TOY + "networks: {critic_type: siren}\n",
            "show",
            ["networks.critic_type", "'siren'"],
        ),
        "evaluation-regions-list": (
            HEAD_TOY + "evaluation: {regions: [1, 2]}\n",
            "show",
            ["evaluation.regions", "a mapping"],
        ),
        "system-option-unknown": (
            HEAD_TOY.replace("{name: single_integrator_1d}", "{name: single_integrator_1d, dtt: 1}"),
            "show",
            ["system.dtt", "unknown key"],
        ),
        "task-dt-string": (HEAD_TOY + "task: {dt: x}\n", "show", ["task.dt", "'x'"]),
        "system-name-number": ("system: {name: 3}\ncost: {name: three_minima}\n", "show", ["system.name"]),
        "cost-unknown": (
            "system: {name: single_integrator_1d}\ncost: {name: reach}\n",
            "show",
            ["cost.name"],
        ),
        "cost-width-zero": (
            "system: {name: single_integrator_1d}\ncost: {name: three_minima, width: 0}\n",
            "solve",
            ["cost.width", "> 0"],
        ),
        "cost-lists-unequal": (
            "system: {name: single_integrator_1d}\ncost: {name: three_minima, "
            "centers: [1, 2], depths: [1, 2, 3]}\n",
            "solve",
            ["cost.depths"],
        ),
        "obstacles-not-list": (
            HEAD_DI.replace("{name: reach_avoid}", "{name: reach_avoid, obstacles: 3}"),
            "solve",
            ["cost.obstacles"],
        ),
        "obstacle-extra-key": (
            HEAD_DI.replace(
                "{name: reach_avoid}", "{name: reach_avoid, obstacles: [{center: [0, 0], a: 1, b: 1, c: 2}]}"
            ),
            "solve",
            ["cost.obstacles[0]"],
        ),
    }
)


@pytest.mark.parametrize("case", sorted(CONFIG_CASES))
def test_bad_config_is_one_line_naming_file_and_key(tmp_path: Path, case: str) -> None:
    content, command, expected = CONFIG_CASES[case]
    path = tmp_path / "bad.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    args = ["config", "show", str(path)] if command == "show" else ["solve", str(path), "--x0", "0,0,0,0"]
    line = one_line_exit_2(args)
    assert str(path) in line, line
    for part in expected:
        assert part in line, (case, line)
    assert len(line) < 700, (case, len(line))


def test_markup_in_a_file_name_is_printed_as_it_is(tmp_path: Path) -> None:
    folder = tmp_path / "["
    folder.mkdir()
    path = folder / "x].yaml"  # the path reads [/x].yaml
    path.write_text("system: 1\n")
    line = one_line_exit_2(["config", "show", str(path)])
    assert f"{tmp_path}/[/x].yaml" in line, line


def test_markup_in_region_names_shown_by_config_show(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(
        HEAD_DI + "evaluation:\n  regions:\n    '[/]': {axes: [x], low: [0], high: [1], mesh: 1}\n"
    )
    result = CliRunner().invoke(app, ["config", "show", str(path)])
    assert result.exit_code == 0, result.output
    assert "'[/]'" in result.stdout or "[/]" in result.stdout


# --- the bad-input corpus: options ------------------------------------------------------------------

OPTION_CASES: dict[str, tuple[list[str], list[str]]] = {
    "t0-not-a-number": (["solve", DI, "--x0", "0,0,0,0", "--t0", "abc"], ["'--t0'", "cacto solve --help"]),
    "unknown-option": (["solve", DI, "--bogus"], ["--bogus", "--help"]),
    "missing-argument": (["solve", DI, "--x0"], ["'--x0'", "requires an argument", "--help"]),
    "unknown-command": (["trian"], ["'trian'", "cacto --help"]),
    "seed-not-integer": (["train", TOY, "--seed", "x"], ["'--seed'", "cacto train --help"]),
    "workers-not-integer": (["grid-eval", DI, "--workers", "two"], ["'--workers'"]),
    "x0-markup": (["solve", DI, "--x0", "[/b],0,0,0"], ["--x0", "'[/b]'"]),
    "x0-nan": (["solve", DI, "--x0", "nan,0,0,0"], ["--x0", "finite"]),
    "x0-short": (["solve", DI, "--x0", "1,2"], ["--x0", "expected 4"]),
    "seed-overflow": (["train", TOY, "--seed", "99999999999999999999"], ["--seed", "2**32"]),
    "seed-negative": (["train", TOY, "--seed", "-1"], ["--seed"]),
    "workers-huge-train": (["train", TOY, "--workers", "100000"], ["--workers", "1024"]),
    "workers-huge-grid": (
        ["grid-eval", DI, "--region", "hard", "--workers", "100000"],
        ["--workers", "1024"],
    ),
    "workers-zero": (["grid-eval", DI, "--region", "hard", "--workers", "0"], ["--workers"]),
    "mesh-tiny": (["grid-eval", DI, "--region", "hard", "--mesh", "1e-7"], ["--mesh", "more than 100000"]),
    "mesh-nan": (["grid-eval", DI, "--region", "hard", "--mesh", "nan"], ["--mesh"]),
    "region-markup": (["grid-eval", DI, "--region", "[/]"], ["'[/]'", "--region"]),
    "set-no-equals": (["config", "show", DI, "--set", "training.k_s"], ["--set", "KEY=VALUE"]),
    "set-bomb-string": (
        ["config", "show", DI, "--set", "training.updates_per_iteration=" + "[" * 200],
        ["training.updates_per_iteration"],
    ),
    "set-horizon-huge": (["solve", TOY, "--x0", "0", "--set", "task.horizon=3000000"], ["task.horizon"]),
    "missing-config": (["config", "show", "/nonexistent/c.yaml"], ["/nonexistent/c.yaml", "not found"]),
    "config-is-dir": (["solve", "/", "--x0", "0"], ["/"]),
}


@pytest.mark.parametrize("case", sorted(OPTION_CASES))
def test_bad_option_is_one_line_naming_it(case: str) -> None:
    args, expected = OPTION_CASES[case]
    line = one_line_exit_2(args)
    for part in expected:
        assert part in line, (case, line)


def test_resource_bombs_are_refused_before_a_run_directory_exists(tmp_path: Path) -> None:
    cases = {
        "buffer": (["--set", "training.buffer_size=1000000000000"], "training.buffer_size"),
        "horizon": (["--set", "task.horizon=3000000"], "task.horizon"),
        "seed": (["--seed", "99999999999999999999"], "--seed"),
        "workers": (["--workers", "100000"], "--workers"),
    }
    for name, (extra, named) in cases.items():
        run = tmp_path / name
        line = one_line_exit_2(["train", TOY, "--run-dir", str(run), *extra])
        assert named in line, line
        assert not run.exists(), name


def test_a_run_directory_under_a_file_is_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    line = one_line_exit_2(["train", TOY, "--run-dir", str(blocker / "run"), *set_options(TINY_TOY)])
    assert str(blocker / "run") in line and "cannot create" in line, line


def test_an_unwritable_checkpoint_directory_is_refused_up_front(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)])
    assert result.exit_code == 0, result.output
    for entry in (run / "checkpoints").iterdir():
        entry.unlink()
    (run / "checkpoints").rmdir()
    (run / "checkpoints").write_text("")  # writing a checkpoint there would fail after a TO phase
    line = one_line_exit_2(["train", "--resume", str(run)])
    assert "checkpoints" in line and "not a directory" in line, line


def test_os_errors_during_a_command_are_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_args: object, **_kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(tmp_path / "x"))

    monkeypatch.setattr(loop_module, "train", refuse)
    run = tmp_path / "run"
    line = one_line_exit_2(["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)], ("run directory:",))
    assert line == f"error: {tmp_path / 'x'}: Permission denied"
    assert not run.exists()  # failed before its first checkpoint: nothing is left behind


def test_a_run_that_fails_before_its_first_checkpoint_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cacto_cli.errors import InternalFailure

    def fail(*_args: object, **_kwargs: object) -> None:
        raise InternalFailure("the TO workers could not start")

    monkeypatch.setattr(loop_module, "train", fail)
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)])
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1] == "internal error: the TO workers could not start"
    assert not run.exists()
    empty = tmp_path / "empty"
    empty.mkdir()  # a folder that existed before stays, emptied
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(empty), *set_options(TINY_TOY)])
    assert result.exit_code == 1 and empty.is_dir() and not any(empty.iterdir())


# --- brief values and the YAML bounds ----------------------------------------------------------------


def test_brief_bounds_any_value() -> None:
    nested: list[object] = [1] * 10
    for _ in range(9):
        nested = [nested] * 10  # 10**10 values through shared references
    assert len(brief(nested)) <= 80
    assert brief([float("nan"), 0]) == "[nan, 0]"
    assert len(brief("x" * 10**6)) <= 80


def test_yaml_depth_limit_is_just_above_what_configs_use(tmp_path: Path) -> None:
    ok = tmp_path / "ok.yaml"
    ok.write_text("a: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "\n")
    assert read_yaml(ok)["a"] is not None
    deep = tmp_path / "deep.yaml"
    deep.write_text("a: " + "[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1) + "\n")
    with pytest.raises(UserInputError, match="nested deeper than"):
        read_yaml(deep)


def test_yaml_aliases_within_the_bound_still_load(tmp_path: Path) -> None:
    path = tmp_path / "a.yaml"
    path.write_text("base: &b {x: 1}\nother: *b\nlist: [*b, *b]\n")
    assert read_yaml(path) == {"base": {"x": 1}, "other": {"x": 1}, "list": [{"x": 1}, {"x": 1}]}
    bom = tmp_path / "bom.yaml"
    bom.write_bytes(b"\xef\xbb\xbfa: 1\n")  # UTF-8 with a byte-order mark is UTF-8
    assert read_yaml(bom) == {"a": 1}


# --- atomic writes -------------------------------------------------------------------------------------


def test_an_interrupted_config_write_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "config.yaml"
    dump_config({"a": 1}, path)

    def killed(*_args: object) -> None:
        raise KeyboardInterrupt  # stands for the process dying between write and rename

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        dump_config({"a": 2}, path)
    monkeypatch.undo()
    assert read_yaml(path) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["config.yaml"]  # its temporary file is gone


def test_atomic_writes_never_follow_a_planted_symlink(tmp_path: Path) -> None:
    outside = tmp_path / "outside.txt"
    outside.write_text("precious")
    run = tmp_path / "run"
    run.mkdir()
    metrics = run / "metrics.jsonl"
    metrics.write_text('{"updates": 1, "to_episodes": 1}\n{"updates": 9, "to_episodes": 9}\n')
    for guess in ("metrics.jsonl.tmp", ".metrics.jsonl.tmp", "metrics.tmp"):
        (run / guess).symlink_to(outside)
    MetricsLog(metrics).truncate_after(5, 5)
    assert outside.read_text() == "precious"
    assert [json.loads(line)["updates"] for line in metrics.read_text().splitlines()] == [1]
    atomic_write_text(run / "summary.json", "{}")
    assert outside.read_text() == "precious"


def test_a_figure_replaces_its_file_whole(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """grid-eval's figures go through one save: written to a temporary file and renamed, so a
    reader (or a second evaluation into the same --out) never sees a half-written PNG."""
    from cacto_cli.evaluation import plotting

    target = tmp_path / "grid.png"
    target.write_bytes(b"old figure")
    seen: list[bytes] = []
    real = plotting.atomic_write_bytes

    def watching(path: Path, data: bytes) -> None:
        seen.append(Path(path).read_bytes())  # what a reader sees just before the replacement
        real(path, data)

    monkeypatch.setattr(plotting, "atomic_write_bytes", watching)
    fig = plotting.pyplot().figure()
    fig.gca().plot([0, 1], [1, 0])
    assert plotting.save(fig, target) == target
    assert seen == [b"old figure"]
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.png"]  # no temporary left


def test_taking_the_lock_removes_temporaries_of_killed_writes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    dump_config({"system": {}}, run / "config.yaml")
    leftovers = [run / ".buffer.h5.abc123.tmp", run / "checkpoints" / ".0000010.h5.x1y2.tmp"]
    for path in leftovers:
        path.write_bytes(b"partial")
    keep = run / "checkpoints" / "0000010.h5"
    keep.write_bytes(b"x")
    directory = RunDir(run, {}, None)  # type: ignore[arg-type]
    directory.lock()
    try:
        assert not any(path.exists() for path in leftovers)
        assert keep.exists()
    finally:
        directory.release()


# --- one writer per run ---------------------------------------------------------------------------------

HOLD_LOCK = textwrap.dedent(
    """
    import sys, time
    from cacto_cli.files import DirectoryLock
    DirectoryLock(sys.argv[1]).acquire("cacto train (test holder)")
    print("locked", flush=True)
    time.sleep(60)
    """
)


def test_a_second_writer_is_refused_naming_the_holder(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY),
                                      "--iterations", "1"])  # fmt: skip
    assert result.exit_code == 0, result.output
    config_before = (run / "config.yaml").read_bytes()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(run / LOCK_FILE)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        line = one_line_exit_2(["train", "--resume", str(run), "--set", "training.max_updates=20"])
        assert f"in use by process {holder.pid}" in line and str(run) in line, line
        assert (run / "config.yaml").read_bytes() == config_before  # the refused writer wrote nothing
    finally:
        holder.kill()
        holder.wait()
    # The holder died without cleaning up: its lock file stays, and the next writer takes it over.
    assert json.loads((run / LOCK_FILE).read_text())["pid"] == holder.pid
    result = CliRunner().invoke(app, ["train", "--resume", str(run)])
    assert result.exit_code == 0, result.output
    assert "finished: 40 updates" in result.output


def test_the_lock_is_exclusive_within_one_process_too(tmp_path: Path) -> None:
    first, second = DirectoryLock(tmp_path / "lock"), DirectoryLock(tmp_path / "lock")
    first.acquire("first")
    with pytest.raises(LockHeld, match=f"in use by process {os.getpid()}"):
        second.acquire("second")
    first.release()
    second.acquire("second")
    assert second.held
    second.release()


def test_resume_of_a_run_killed_before_its_first_checkpoint_starts_over(tmp_path: Path) -> None:
    run = tmp_path / "run"
    reference = tmp_path / "reference"
    args = [TOY, "--seed", "5", *set_options(TINY_TOY)]
    assert CliRunner().invoke(app, ["train", *args, "--run-dir", str(reference)]).exit_code == 0
    # What a kill -9 before the first checkpoint leaves: the config, a stale lock file, a partial
    # buffer and metrics, a temporary file.
    settings = RunDir.open(reference).settings
    created = RunDir.create(run, settings)
    created.release()
    (run / "buffer.h5").write_bytes(b"partial")
    (run / "metrics.jsonl").write_text('{"iteration": 1, "upd')
    (run / "checkpoints" / ".0000010.h5.abc.tmp").write_bytes(b"partial")
    line = one_line_exit_2(["train", *args, "--run-dir", str(run)])  # a new train is refused ...
    assert f"--resume {run}" in line
    result = CliRunner().invoke(app, ["train", "--resume", str(run)])  # ... and resume starts over
    assert result.exit_code == 0, result.output
    assert "no checkpoint yet" in result.output
    from cacto_cli.learning.checkpoint import load_checkpoint

    mine = load_checkpoint(run / "checkpoints" / "0000040.h5")
    theirs = load_checkpoint(reference / "checkpoints" / "0000040.h5")
    for name, tensor in theirs.actor.state_dict().items():
        assert (mine.actor.state_dict()[name] == tensor).all(), name


# --- crash consistency: SIGKILL at named write steps, each resumed to the end -----------------------


def _train(args: list[str], crash_at: str = "") -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    env.pop("CACTO_CRASH_AT", None)
    if crash_at:
        env["CACTO_CRASH_AT"] = crash_at
    return subprocess.run(
        [sys.executable, "-m", "cacto_cli", "train", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def _state_of(run: Path) -> dict[str, object]:
    """Everything a run's final state consists of, as comparable arrays and values."""
    import h5py
    import numpy as np

    from cacto_cli.learning.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(run / "checkpoints" / "0000040.h5")
    state: dict[str, object] = {"counters": checkpoint.counters}
    for name in ("actor", "critic", "target_critic"):
        for key, tensor in getattr(checkpoint, name).state_dict().items():
            state[f"{name}/{key}"] = tensor.numpy().tobytes()
    for name in ("actor_optimizer_state", "critic_optimizer_state"):
        for param, entry in getattr(checkpoint, name)["state"].items():
            for key, value in entry.items():
                state[f"{name}/{param}/{key}"] = value.numpy().tobytes() if hasattr(value, "numpy") else value
    rng = checkpoint.rng_states
    state["rng/python"] = rng["python"]
    state["rng/numpy"] = rng["numpy_global"][1].tobytes()
    state["rng/generator"] = json.dumps(rng["generator"], default=str)
    state["rng/torch"] = rng["torch"].numpy().tobytes()
    with h5py.File(run / "buffer.h5", "r") as handle:
        for name, dataset in handle.items():
            state[f"buffer/{name}"] = np.asarray(dataset[()]).tobytes()
        state["buffer/attrs"] = {k: str(v) for k, v in handle.attrs.items()}
    return state


def test_sigkill_at_every_write_step_resumes_bit_identically(tmp_path: Path) -> None:
    args = [TOY, "--seed", "11", *set_options(TINY_TOY)]
    reference, run = tmp_path / "reference", tmp_path / "run"
    assert _train([*args, "--run-dir", str(reference)]).returncode == 0
    # One run killed again and again; its saves come at 10, 15 (end of iteration 1), 20 (the first
    # after TO phase 2), 30 and 40 updates.
    killed = _train([*args, "--run-dir", str(run)], crash_at="buffer:1")  # before its first checkpoint
    assert killed.returncode == -9, killed.stderr
    assert not list((run / "checkpoints").glob("*.h5"))
    chain = [
        "write buffer.next.h5:2",  # during the buffer write at 15
        "write 0000020.h5:1",  # during the checkpoint write right after TO phase 2
        "rename:2",  # checkpoint 30 written, its buffer not yet renamed
        "between:1",  # buffer of 40 written, checkpoint not
        "saved:1",  # after the last save
    ]
    for point in chain:
        killed = _train(["--resume", str(run)], crash_at=point)
        assert killed.returncode == -9, (point, killed.stdout, killed.stderr)
    done = _train(["--resume", str(run)])
    assert done.returncode == 0, done.stderr
    assert "finished: 40 updates" in done.stdout
    assert not list(run.glob("*.tmp")) and not list((run / "checkpoints").glob("*.tmp"))
    assert not (run / "buffer.next.h5").exists()
    mine, theirs = _state_of(run), _state_of(reference)
    assert mine.keys() == theirs.keys()
    different = [key for key in theirs if mine[key] != theirs[key]]
    assert not different, different

    # The metrics log too: one row per iteration, each equal to the uninterrupted run's except for
    # wall-clock times (the rows of iterations resumed from inside, and the last one, killed after
    # the last save, included).
    def rows(path: Path) -> list[dict[str, object]]:
        lines = (path / "metrics.jsonl").read_text().splitlines()
        records = [json.loads(line) for line in lines]
        timing = ("seconds_", "ms_per_update")
        return [{k: v for k, v in r.items() if not k.startswith(timing)} for r in records]

    assert rows(run) == rows(reference)


def _flip_byte_of_dataset(path: Path, dataset: str) -> None:
    import h5py

    with h5py.File(path, "r") as handle:
        offset = handle[dataset].id.get_offset()
    assert offset is not None
    with open(path, "r+b") as handle:
        handle.seek(offset + 3)
        byte = handle.read(1)
        handle.seek(offset + 3)
        handle.write(bytes([byte[0] ^ 0x10]))


def test_flipped_bytes_in_weights_and_buffer_are_refused_with_one_line(tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)])
    assert result.exit_code == 0, result.output
    pristine = tmp_path / "pristine"
    shutil.copytree(run, pristine)
    latest = run / "checkpoints" / "0000040.h5"
    _flip_byte_of_dataset(latest, "actor/linears.0.weight")
    line = one_line_exit_2(["export", str(run), "--format", "casadi"])
    assert str(latest) in line and "actor/linears.0.weight" in line and "damaged" in line, line
    line = one_line_exit_2(
        ["train", "--resume", str(run), "--set", "training.max_updates=50"], ("run directory",)
    )
    assert str(latest) in line and "damaged" in line, line
    shutil.rmtree(run)
    shutil.copytree(pristine, run)
    _flip_byte_of_dataset(run / "buffer.h5", "state")
    line = one_line_exit_2(
        ["train", "--resume", str(run), "--set", "training.max_updates=50"], ("run directory",)
    )
    assert str(run / "buffer.h5") in line, line


def test_crafted_checkpoints_are_refused_with_one_line(tmp_path: Path) -> None:
    import shutil

    import h5py
    import numpy as np

    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)])
    assert result.exit_code == 0, result.output
    pristine = tmp_path / "pristine"
    shutil.copytree(run, pristine)
    latest = run / "checkpoints" / "0000040.h5"

    def crafted(edit, expected: str) -> None:  # type: ignore[no-untyped-def]
        shutil.rmtree(run)
        shutil.copytree(pristine, run)
        with h5py.File(latest, "r+") as handle:
            edit(handle)
        line = one_line_exit_2(
            ["train", "--resume", str(run), "--set", "training.max_updates=50"], ("run directory",)
        )
        assert str(latest) in line and expected in line, line

    def short_rng(handle: h5py.File) -> None:
        del handle["rng/torch_cpu"]
        handle["rng"].create_dataset("torch_cpu", data=np.zeros(7, dtype=np.uint8))

    def negative_counter(handle: h5py.File) -> None:
        counters = json.loads(handle.attrs["counters"])
        counters["updates"] = -5
        handle.attrs["counters"] = json.dumps(counters)

    def compressed_weights(handle: h5py.File) -> None:
        data = handle["actor/linears.0.weight"][()]
        del handle["actor/linears.0.weight"]
        handle["actor"].create_dataset("linears.0.weight", data=data, compression="gzip")

    def external_weights(handle: h5py.File) -> None:
        data = handle["actor/linears.0.weight"][()]
        del handle["actor/linears.0.weight"]
        outside = tmp_path / "outside.bin"
        outside.write_bytes(data.tobytes())
        handle["actor"].create_dataset("linears.0.weight", shape=data.shape, dtype=data.dtype,
                                       external=[(str(outside), 0, data.nbytes)])  # fmt: skip

    crafted(short_rng, "torch_cpu has 7 entries")
    crafted(negative_counter, "counter 'updates'")
    crafted(compressed_weights, "filtered")
    crafted(external_weights, "outside the file")


def test_an_edited_config_is_refused_by_evaluation_and_export(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)])
    assert result.exit_code == 0, result.output
    config = run / "config.yaml"
    config.write_text(config.read_text().replace("k_s: 10.0", "k_s: 11.0"))
    for args in (["export", str(run), "--format", "casadi"], ["grid-eval", str(run), "--region", "line"]):
        line = one_line_exit_2(args)
        assert "different configuration" in line and str(config) in line, line


def test_nan_weights_do_not_export(tmp_path: Path) -> None:
    import h5py

    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), *set_options(TINY_TOY)])
    assert result.exit_code == 0, result.output
    latest = run / "checkpoints" / "0000040.h5"
    with h5py.File(latest, "r+") as handle:
        dataset = handle["actor/linears.0.weight"]
        data = dataset[()]
        data[0, 0] = float("nan")
        dataset[...] = data
        del dataset.attrs["sha256"]  # as if written so
    line = one_line_exit_2(["export", str(run), "--format", "casadi"])
    assert "not all finite" in line and str(latest) in line, line


def test_a_stored_buffer_capacity_beyond_memory_is_refused(tmp_path: Path) -> None:
    import h5py

    from cacto_cli.learning.replay_buffer import ReplayBuffer

    path = tmp_path / "buffer.h5"
    ReplayBuffer(8, 1).save(path)
    with h5py.File(path, "r+") as handle:
        handle.attrs["capacity"] = 10**12
    with pytest.raises(
        UserInputError, match=r"buffer\.h5: not a valid replay buffer file \(10+ records need"
    ):
        ReplayBuffer.load(path)
