"""The migration boundary: earlier shapes only in cacto_cli/migrate/, a hash that new settings leave
alone, and a run directory made by the previous release (tests/data/run_release) that still works."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cacto_cli import run_hash
from cacto_cli.app import app
from cacto_cli.config import load_config, read_yaml
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.migrate.absent_keys import changed_defaults
from cacto_cli.migrate.hashes import RELEASE_1_KEYS, release_1_hash
from cacto_cli.migrate.layout import LAYOUT_FILE, LAYOUT_VERSION
from cacto_cli.run_dir import RunDir, run_config_hash
from cacto_cli.settings import SCHEMA, TrainingSettings
from cacto_cli.storage import config_hash

REPO = Path(__file__).resolve().parents[1]
CORE = REPO / "cacto_cli"
RELEASE = REPO / "tests" / "data" / "run_release"
EXPECTED = json.loads((REPO / "tests" / "data" / "run_release.json").read_text())
TOY = REPO / "plugins" / "single_integrator_1d.yaml"

# Names that only code converting earlier shapes uses. ``legacy_task_options`` is a field of the
# plugin contract (SystemPlugin declares it for plugins to fill), the one place it may appear.
COMPATIBILITY_NAMES = re.compile(
    r"legacy_system|legacy_config_hash|split_legacy_keys|HASHED_WHEN_CHANGED|first_contract|"
    r"release_1|pre_task_hash|RELEASE_1|before the task section|contract v1 adapt|old layout|"
    r"\blegacy\b(?!=True| exporter)",
    re.IGNORECASE,
)
ALLOWED = {("contracts.py", "legacy_task_options: Mapping[str, str] = field(default_factory=dict)")}


def test_no_compatibility_names_outside_the_migration_boundary() -> None:
    found = []
    for path in sorted(CORE.rglob("*.py")):
        if "migrate" in path.relative_to(CORE).parts:
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if COMPATIBILITY_NAMES.search(line) and (path.name, line.strip()) not in ALLOWED:
                found.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not found, "compatibility code outside cacto_cli/migrate/:\n" + "\n".join(found)
    # The pattern finds what it is meant to (the test would pass on an empty pattern otherwise).
    boundary = "\n".join(p.read_text() for p in (CORE / "migrate").glob("*.py"))
    for name in ("legacy_task_options", "pre_task_hash", "RELEASE_1_KEYS", "before the task section"):
        assert name in boundary and (name == "legacy_task_options" or COMPATIBILITY_NAMES.search(name))


def test_every_setting_has_a_hash_baseline() -> None:
    for section, specs in SCHEMA.items():
        missing = sorted(set(specs) - set(run_hash.HASH_BASELINE[section]))
        assert not missing, f"add {section}.{missing} to cacto_cli/run_hash.py HASH_BASELINE"


def test_a_new_setting_with_a_default_leaves_the_hash_unchanged(monkeypatch: pytest.MonkeyPatch) -> None:
    """A field added to a settings dataclass (a subclass standing in for the next release) whose
    default reproduces the old behaviour: the runs made before it (their config.yaml lacks it) and
    the runs made after it at that default hash alike; another value changes the hash."""

    @dataclasses.dataclass(frozen=True)
    class NextTraining(TrainingSettings):
        entropy_bonus: float = 0.0

    resolved = load_config(TOY).data
    before = run_config_hash(resolved)
    spec = dataclasses.replace(SCHEMA["training"]["tau"], name="entropy_bonus", default=0.0)
    monkeypatch.setitem(SCHEMA, "training", {**SCHEMA["training"], "entropy_bonus": spec})
    with_field = copy.deepcopy(resolved)
    with_field["training"] = dataclasses.asdict(NextTraining(**_training_kwargs(resolved)))
    assert with_field["training"]["entropy_bonus"] == 0.0 and "entropy_bonus" not in resolved["training"]
    assert run_config_hash(with_field) == before
    assert release_1_hash(with_field) == release_1_hash(resolved)  # old checkpoints still match
    with_field["training"]["entropy_bonus"] = 0.01
    assert run_config_hash(with_field) != before
    # Any change of an existing key still changes the hash, its type included.
    for section, key, value in (("training", "k_s", 11.0), ("to", "tol", 1e-9), ("task", "horizon", 21)):
        changed = copy.deepcopy(resolved)
        changed[section][key] = value
        assert run_config_hash(changed) != before, key
    retyped = copy.deepcopy(resolved)
    retyped["training"]["batch_size"] = float(retyped["training"]["batch_size"])
    assert run_config_hash(retyped) != before


def _training_kwargs(resolved: dict) -> dict:
    values = dict(resolved["training"])
    values["updates_per_iteration"] = tuple(values["updates_per_iteration"])
    return values


def test_keys_at_their_baseline_are_left_out_and_resumable_keys_too() -> None:
    resolved = load_config(TOY).data
    hashed = run_hash.hashed_form(resolved)
    assert "keep_checkpoints" not in hashed["training"] and "max_updates" not in hashed["training"]
    assert "compare_naive" not in hashed["training"]  # at its baseline 0.0
    assert hashed["training"]["k_s"] == 10.0  # differs from its baseline 1000.0
    assert run_config_hash(resolved) == config_hash(hashed)
    resolved["training"]["keep_checkpoints"] = 1
    assert run_hash.hashed_form(resolved) == hashed


def copy_release(tmp_path: Path) -> Path:
    target = tmp_path / "run"
    shutil.copytree(RELEASE, target)
    return target


def test_the_release_run_opens_as_layout_1_with_its_hash(tmp_path: Path) -> None:
    run = RunDir.open(copy_release(tmp_path))
    assert run.layout.version == 1 and run.layout.system is None and not (run.path / LAYOUT_FILE).exists()
    for _, path in run.checkpoints():
        checkpoint = run.load_checkpoint(path)  # the hash release 1 gave it
        assert checkpoint.config_hash != run.config_hash and run.accepts_hash(checkpoint.config_hash)
        assert checkpoint.config_hash == release_1_hash(read_yaml(run.config_path))
    assert not run.accepts_hash("0" * 64)


def test_a_new_run_writes_its_layout_version(tmp_path: Path) -> None:
    settings = load_config(TOY).settings
    run = RunDir.create(tmp_path / "new", settings)
    run.release()
    assert json.loads((run.path / LAYOUT_FILE).read_text()) == {"layout_version": LAYOUT_VERSION}
    opened = RunDir.open(run.path)
    assert opened.layout.current and not opened.accepts_hash(release_1_hash(opened.resolved))
    (run.path / LAYOUT_FILE).write_text('{"layout_version": 99}')
    result = CliRunner().invoke(app, ["config", "show", str(run.path)])
    assert result.exit_code == 2 and "layout_version must be an integer 2..2, got 99" in result.output


def test_the_release_run_resumes_as_it_would_have(tmp_path: Path) -> None:
    """``cacto train --resume`` continues the release's run to 60 updates with the metrics the
    release itself logged (to rounding: the figures were recorded on another machine)."""
    folder = copy_release(tmp_path)
    result = CliRunner().invoke(app, ["train", "--resume", str(folder), "--set", "training.max_updates=60"])
    assert result.exit_code == 0, result.output
    assert "resumed from" in result.output and "0000040.h5" in result.output
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    new = rows[len((RELEASE / "metrics.jsonl").read_text().splitlines()) :]
    (expected,) = EXPECTED["resume"]["new_metrics"]
    (got,) = new
    for key, value in expected.items():
        if isinstance(value, float):
            assert got[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
        else:
            assert got[key] == value, key
    run = RunDir.open(folder)
    assert run.layout.version == 1  # the run keeps its layout on disk
    latest = load_checkpoint(run.checkpoints()[-1][1])
    assert latest.counters["updates"] == 65 and latest.config_hash == run.config_hash
    assert run.accepts_hash(load_checkpoint(run.checkpoint_path(40)).config_hash)


def test_the_release_run_grid_evals_from_its_cache_and_exports(tmp_path: Path) -> None:
    folder = copy_release(tmp_path)
    args = EXPECTED["learning_curve"]["args"]
    result = CliRunner().invoke(app, ["grid-eval", str(folder), *args, "--workers", "1", "--json"])
    assert result.exit_code == 0, result.output
    points = {p["checkpoint"]: p for p in json.loads(result.stdout)["points"]}
    assert set(points) == {"naive", "0000020", "0000040"}
    for name, figures in EXPECTED["learning_curve"]["points"].items():
        assert points[name]["cached"], name  # the release's cache entries are read, not re-solved
        assert points[name]["mean"] == figures["mean"] and points[name]["median"] == figures["median"]
    result = CliRunner().invoke(app, ["export", str(folder), "--format", "casadi"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((folder / "export" / "0000040" / "actor.casadi.json").read_text())
    assert manifest["config_hash"] == load_checkpoint(folder / "checkpoints" / "0000040.h5").config_hash


def test_cache_keys_leave_baseline_to_keys_out_and_find_earlier_entries(tmp_path: Path) -> None:
    """A TO setting at its baseline is not in today's cache key (so adding one keeps the keys); the
    key earlier code wrote is looked up only where the keys it lacked are at their baseline."""
    from cacto_cli.evaluation.cache import cache_key
    from cacto_cli.evaluation.grid import GridSpec
    from cacto_cli.migrate.cache_keys import earlier_keys

    run = RunDir.open(copy_release(tmp_path))
    key = cache_key(run.loaded, GridSpec("line", mesh=2.0), "naive")
    assert key["to"] == {"tol": 1e-08, "max_iter": 500}  # the rest at their baseline
    grid_to = {**run_hash.HASH_BASELINE["to"], "tol": 1e-08, "max_iter": 500}
    grid_to = {k: v for k, v in grid_to.items() if k not in ("solver_cache_mb", "fallback")}
    forms = earlier_keys(key, grid_to)
    # The keys of this code's first release's cache keys (a setting added since is at its baseline).
    known = {k: v for k, v in grid_to.items() if k in RELEASE_1_KEYS["to"]}
    assert [sorted(form["to"]) for form in forms] == [
        sorted(known),
        sorted(set(known) - {"codegen", "cache_dir"}),
    ]
    stored = json.loads(next((run.cache_dir / "line").glob("naive-*.json")).read_text())["key"]
    assert stored == forms[1]  # what the release wrote
    assert earlier_keys(key, {**grid_to, "codegen": "true"}) == [{**key, "to": {**known, "codegen": "true"}}]


def test_keys_a_stored_configuration_lacks_read_as_what_the_run_did(tmp_path: Path) -> None:
    # The release run predates to.stationary_retry (on by default now) and to.watchdog (off by
    # default now): it must go on computing as it did, not take today's defaults.
    stored = read_yaml(RELEASE / "config.yaml")
    assert "stationary_retry" not in stored["to"] and "watchdog" not in stored["to"]
    old = RunDir.open(copy_release(tmp_path)).settings.to
    assert old.stationary_retry is False and old.watchdog is True
    # The only defaults that differ from what runs did before their keys existed (a new entry here
    # is a behaviour change for new runs: say so in the CHANGELOG).
    assert changed_defaults() == {("to", "stationary_retry"): False, ("to", "watchdog"): True}
    fresh = load_config(REPO / "examples" / "plugin-pendulum" / "pendulum.yaml").settings.to
    assert fresh.stationary_retry is True and fresh.watchdog is False
    # A run written today stores both, and reads them back as written.
    run = RunDir.create(tmp_path / "new", load_config(REPO / "plugins" / "quickstart.yaml").settings)
    assert read_yaml(run.config_path)["to"]["watchdog"] is True  # pinned by the shipped config
    assert RunDir.open(run.path).settings.to.watchdog is True
