"""MLflow: one MLflow run per cacto run, in a local store (``mlruns/`` of the run directory, or of
its study) unless ``MLFLOW_TRACKING_URI`` names another.

The local store is SQLite (``mlruns/mlflow.db``, artifacts in ``mlruns/artifacts``): MLflow 3 refuses
the plain file store. The MLflow run's id is kept in the run directory so that a resume continues it;
rows at or before the last step already logged are not logged again.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cacto_cli.files import atomic_write_text
from cacto_cli.tracking.base import BY_EPISODE, scalars_of, steps_of

STORE_DIR = "mlruns"
RUN_ID_FILE = "mlflow_run.json"
DEFAULT_EXPERIMENT = "cacto"
# MLflow logs its database migrations at INFO on every new store.
QUIET_LOGGERS = ("mlflow", "alembic")


def tracking_uri(store_parent: Path) -> str:
    """``MLFLOW_TRACKING_URI`` if set, else the SQLite store under ``store_parent/mlruns``."""
    configured = os.environ.get("MLFLOW_TRACKING_URI", "")
    if configured:
        return configured
    store = store_parent / STORE_DIR
    store.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{store.resolve() / 'mlflow.db'}"


class MlflowTracker:
    """A :class:`~cacto_cli.tracking.base.Tracker` logging to one MLflow run."""

    def __init__(
        self,
        run_path: Path,
        experiment: str = DEFAULT_EXPERIMENT,
        run_name: str = "",
        store_parent: Path | None = None,
        tags: Mapping[str, str] | None = None,
    ) -> None:
        for name in QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.WARNING)
        from mlflow.tracking import MlflowClient

        store_parent = store_parent or run_path
        uri = tracking_uri(store_parent)
        self.client = MlflowClient(tracking_uri=uri)
        self.id_file = run_path / RUN_ID_FILE
        found = self.client.get_experiment_by_name(experiment)
        if found is not None:
            experiment_id = found.experiment_id
        else:
            local = uri.startswith("sqlite:") and not os.environ.get("MLFLOW_TRACKING_URI")
            artifacts = (store_parent / STORE_DIR / "artifacts").resolve().as_uri() if local else None
            experiment_id = self.client.create_experiment(experiment, artifact_location=artifacts)
        self.run_id = self._existing_run_id(uri)
        self.resumed = self.run_id is not None
        if self.run_id is None:
            run = self.client.create_run(
                experiment_id, run_name=run_name or run_path.name, tags=dict(tags or {})
            )
            self.run_id = run.info.run_id
            atomic_write_text(self.id_file, json.dumps({"run_id": self.run_id, "tracking_uri": uri}) + "\n")
        else:
            self.client.update_run(self.run_id, status="RUNNING")
        self.last_updates = self._last_logged_step()

    def _existing_run_id(self, uri: str) -> str | None:
        if not self.id_file.is_file():
            return None
        try:
            stored = json.loads(self.id_file.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if stored.get("tracking_uri") != uri:
            return None  # another store: a new MLflow run there
        return str(stored.get("run_id")) or None

    def _last_logged_step(self) -> int:
        history = self.client.get_metric_history(str(self.run_id), "updates") if self.resumed else []
        return max((int(m.step) for m in history), default=-1)

    def log_row(self, record: Mapping[str, Any]) -> None:
        """Every scalar at ``updates`` and as ``by_episode/<key>`` at ``to_episodes`` (once per step)."""
        from mlflow.entities import Metric

        updates, episodes = steps_of(record)
        if updates <= self.last_updates:
            return  # logged before the resume: the resumed run recomputes the same row
        stamp = int(time.time() * 1000)
        metrics = []
        for key, value in scalars_of(record).items():
            metrics.append(Metric(key, value, stamp, updates))
            metrics.append(Metric(f"{BY_EPISODE}/{key}", value, stamp, episodes))
        self.client.log_batch(str(self.run_id), metrics=metrics)
        self.last_updates = updates

    def log_config(self, text: str, step: int = 0) -> None:
        """The config as the artifact ``config.yaml`` and, on a new MLflow run, as flat params."""
        import yaml

        self.client.log_text(str(self.run_id), text, "config.yaml")
        if self.resumed:
            return  # params cannot change; a resume may have changed resumable keys
        from mlflow.entities import Param

        params = [
            Param(key, str(value)[:6000]) for key, value in _flatten(yaml.safe_load(text) or {}).items()
        ]
        for start in range(0, len(params), 100):  # MLflow takes at most 100 params per batch
            self.client.log_batch(str(self.run_id), params=params[start : start + 100])

    def log_image(self, tag: str, path: Path, step: int) -> None:
        """A figure as an artifact under ``figures/<tag>/<step>/``."""
        self.client.log_artifact(str(self.run_id), str(path), artifact_path=f"figures/{tag}/{step}")

    def close(self) -> None:
        """Mark the MLflow run finished (a resume marks it running again)."""
        self.client.set_terminated(str(self.run_id))


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: json.dumps(value) if isinstance(value, (list, dict)) else value}
