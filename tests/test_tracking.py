"""Experiment tracking: TensorBoard events and MLflow metrics read back and compared to metrics.jsonl."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import RunDir
from cacto_cli.tracking import base as tracking_base
from cacto_cli.tracking.sink import configured_kind

TOY = Path(__file__).resolve().parents[1] / "plugins" / "single_integrator_1d.yaml"
QUIET = Reporter(quiet=True)
TIMINGS = ("seconds_", "ms_per_update")


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _scalars(row: dict) -> dict[str, float]:
    return {k: float(v) for k, v in row.items() if k != "type" and isinstance(v, (int, float))}


def _events(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    accumulator = EventAccumulator(str(folder))
    accumulator.Reload()
    return {
        tag: [(e.step, e.value) for e in accumulator.Scalars(tag)] for tag in accumulator.Tags()["scalars"]
    }


def _expected(rows: list[dict], axis: str, prefix: str = "") -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for row in rows:
        for key, value in _scalars(row).items():
            out.setdefault(prefix + key, []).append((int(row[axis]), value))
    return out


def _assert_same(
    found: dict[str, list[tuple[int, float]]], expected: dict[str, list[tuple[int, float]]]
) -> None:
    assert set(found) == set(expected)
    for tag, points in expected.items():
        assert [s for s, _ in found[tag]] == [s for s, _ in points], tag
        for (_, a), (_, b) in zip(found[tag], points, strict=True):
            assert math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9), (tag, a, b)  # events hold float32


pytest.importorskip("tensorboard")


def test_default_tracking_writes_tensorboard_events_equal_to_the_metrics(tmp_path: Path) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=0, overrides=TINY_TOY, reporter=QUIET)
    rows = _rows(run)
    assert len(rows) == 2 and RunDir.open(run).settings.training.tracking == "auto"
    _assert_same(_events(run / "tensorboard"), _expected(rows, "updates"))
    _assert_same(_events(run / "tensorboard" / "by_episode"), _expected(rows, "to_episodes", "by_episode/"))
    assert "critic_value_loss" in _events(run / "tensorboard")


def test_a_resume_after_a_kill_keeps_one_event_per_step(tmp_path: Path) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=1, overrides=TINY_TOY, reporter=QUIET)
    # As if killed after the checkpoint at 30 updates: the row at 40 is in the events already.
    for path in (run / "checkpoints").glob("*.h5"):
        if int(path.stem) > 30:
            path.unlink()
    start_training(None, resume=run, reporter=QUIET)
    rows = _rows(run)
    assert [r["updates"] for r in rows] == [15, 40]
    _assert_same(_events(run / "tensorboard"), _expected(rows, "updates"))
    _assert_same(_events(run / "tensorboard" / "by_episode"), _expected(rows, "to_episodes", "by_episode/"))


def test_resume_with_iterations_appends_to_the_same_stream(tmp_path: Path) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=2, overrides=TINY_TOY, iterations=1, reporter=QUIET)
    assert [s for s, _ in _events(run / "tensorboard")["actor_loss"]] == [15]
    start_training(None, resume=run, reporter=QUIET)
    _assert_same(_events(run / "tensorboard"), _expected(_rows(run), "updates"))


def test_tracking_none_writes_nothing_and_auto_without_tensorboard_is_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=0, overrides=[*TINY_TOY, "training.tracking=none"], reporter=QUIET)
    assert not (run / "tensorboard").exists() and not (run / "mlruns").exists()
    assert tracking_base.resolve_kind("auto") == "tensorboard"
    monkeypatch.setattr(tracking_base, "installed", lambda module: False)
    assert tracking_base.resolve_kind("auto") == "none"


def test_a_bad_tracking_value_is_one_line_and_exit_2(tmp_path: Path) -> None:
    args = ["train", str(TOY), "--run-dir", str(tmp_path / "r"), "--set", "training.tracking=wandb"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert (
        "training.tracking" in result.output and "wandb" in result.output and "Traceback" not in result.output
    )


def test_an_uninstalled_backend_is_a_config_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cacto_cli.errors import ConfigError
    from cacto_cli.tracking import sink

    (tmp_path / "config.yaml").write_text("training:\n  tracking: mlflow\n")
    monkeypatch.setattr(sink, "installed", lambda module: False)
    with pytest.raises(ConfigError, match=r"training.tracking: mlflow is not installed"):
        configured_kind(tmp_path)


def _mlflow_history(run: Path, key: str) -> list[tuple[int, float]]:
    from mlflow.tracking import MlflowClient

    stored = json.loads((run / "mlflow_run.json").read_text())
    client = MlflowClient(tracking_uri=stored["tracking_uri"])
    return sorted((int(m.step), float(m.value)) for m in client.get_metric_history(stored["run_id"], key))


def test_mlflow_logs_the_metrics_config_and_resumes_without_duplicates(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    run = tmp_path / "run"
    options = [*TINY_TOY, "training.tracking=mlflow"]
    start_training(TOY, run, seed=3, overrides=options, reporter=QUIET)
    for path in (run / "checkpoints").glob("*.h5"):
        if int(path.stem) > 30:
            path.unlink()
    start_training(None, resume=run, reporter=QUIET)
    rows = _rows(run)
    assert (run / "mlruns" / "mlflow.db").is_file()
    for key, points in _expected(rows, "updates").items():
        if key.startswith(TIMINGS):
            continue  # the row at 40 logged before the "kill" is kept: the same but for its timings
        assert _mlflow_history(run, key) == pytest.approx(points), key
    episodes = _expected(rows, "to_episodes")
    assert _mlflow_history(run, "by_episode/actor_loss") == pytest.approx(episodes["actor_loss"])
    stored = json.loads((run / "mlflow_run.json").read_text())
    client = MlflowClient(tracking_uri=stored["tracking_uri"])
    logged = client.get_run(stored["run_id"])
    assert logged.data.params["training.e_update"] == "6" and logged.data.params["system.name"] == (
        "single_integrator_1d"
    )
    assert [a.path for a in client.list_artifacts(stored["run_id"])] == ["config.yaml"]


def test_evaluate_sends_its_figures_to_the_tracker(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    planar = Path(__file__).resolve().parents[1] / "plugins" / "quickstart.yaml"
    run = tmp_path / "run"
    options = [*TINY_TOY, "task.horizon=10", "training.updates_per_iteration=[10]", "training.max_updates=10"]
    start_training(planar, run, seed=0, overrides=options, reporter=QUIET)
    args = ["evaluate", str(run), "--x0", "10,0,0,0", "--workers", "1", "--out", str(tmp_path / "eval")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    accumulator = EventAccumulator(str(run / "tensorboard"), size_guidance={"images": 0})
    accumulator.Reload()
    images = accumulator.Tags()["images"]
    assert {"evaluation/trajectories", "evaluation/x0_0"} <= set(images)
    (event,) = accumulator.Images("evaluation/trajectories")
    assert event.step == 10 and event.width > 100 and event.height > 100


def test_mlflow_runs_of_a_study_share_its_store_and_experiment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    from cacto_cli.tracking.sink import RunTracking

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    study = tmp_path / "my_study"
    study.mkdir()
    (study / "study.json").write_text("{}")
    for variant, seed in (("ks-0", 0), ("ks-1000", 1)):
        run = study / variant / f"s{seed}"
        run.mkdir(parents=True)
        (run / "config.yaml").write_text("training:\n  tracking: mlflow\n  e_update: 4\n")
        tracking = RunTracking(run)
        tracking.log_row({"type": "iteration", "updates": 10, "to_episodes": 4, "actor_loss": 0.5 + seed})
    client = MlflowClient(tracking_uri=f"sqlite:///{study / 'mlruns' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("my_study")
    assert experiment is not None
    found = client.search_runs([experiment.experiment_id])
    assert sorted(r.info.run_name for r in found) == ["ks-0/s0", "ks-1000/s1"]
    by_name = {r.info.run_name: r for r in found}
    assert (
        by_name["ks-1000/s1"].data.tags["variant"] == "ks-1000"
        and by_name["ks-1000/s1"].data.tags["seed"] == "1"
    )
    assert by_name["ks-1000/s1"].data.metrics["actor_loss"] == 1.5
    assert not (study / "ks-0" / "s0" / "mlruns").exists()  # the study's store, not one per run
