"""A run's tracking as the metrics log sees it: opened on the first row, told where a resume starts.

The backend comes from ``training.tracking`` of the run's config.yaml. Inside a study
(``<study>/<variant>/s<seed>`` with ``<study>/study.json``) the MLflow runs share the study's store
under an experiment named after it, and TensorBoard pointed at the study directory shows every run.
"""

from __future__ import annotations

import atexit
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from cacto_cli.errors import ConfigError
from cacto_cli.settings import fields_of
from cacto_cli.tracking.base import TRACKING_EXTRA, Tracker, installed, resolve_kind

CONFIG_FILE = "config.yaml"
STUDY_FILE = "study.json"
# The package each backend needs.
BACKEND_MODULES = {"tensorboard": "tensorboard", "mlflow": "mlflow"}


def configured_kind(run_path: Path) -> str:
    """``training.tracking`` of the run's config.yaml, resolved (``auto`` → tensorboard or none)."""
    config = run_path / CONFIG_FILE
    try:
        resolved = yaml.safe_load(config.read_text()) or {}
    except (OSError, yaml.YAMLError):
        return "none"  # no readable config: nothing to track (the trainer reports the config itself)
    training = resolved.get("training") if isinstance(resolved, dict) else None
    raw = training.get("tracking", "auto") if isinstance(training, dict) else "auto"
    kind = resolve_kind(fields_of("training")["tracking"].check(raw, str(config)))
    module = BACKEND_MODULES.get(kind)
    if module is not None and not installed(module):
        raise ConfigError(str(config), "training.tracking", f"{kind} is not installed: {TRACKING_EXTRA}")
    return kind


def study_of(run_path: Path) -> Path | None:
    """The study directory a run belongs to (``<study>/<variant>/s<seed>``), or None."""
    study = run_path.resolve().parent.parent
    return study if (study / STUDY_FILE).is_file() else None


def open_tracker(run_path: Path, kind: str, resume_from: tuple[int, int] | None = None) -> Tracker | None:
    """The tracker of a run directory for a resolved kind (None for ``none``)."""
    if kind == "tensorboard":
        from cacto_cli.tracking.tensorboard_tracker import EVENTS_DIR, TensorBoardTracker

        return TensorBoardTracker(run_path / EVENTS_DIR, resume_from)
    if kind == "mlflow":
        from cacto_cli.tracking.mlflow_tracker import MlflowTracker

        study = study_of(run_path)
        if study is None:
            return MlflowTracker(run_path)
        variant = run_path.resolve().parent.name
        return MlflowTracker(
            run_path,
            experiment=study.name,
            run_name=f"{variant}/{run_path.name}",
            store_parent=study,
            tags={"study": study.name, "variant": variant, "seed": run_path.name.lstrip("s")},
        )
    return None


class RunTracking:
    """What :class:`~cacto_cli.learning.metrics.MetricsLog` calls: each row, and a resume's start."""

    def __init__(self, run_path: Path) -> None:
        self.run_path = run_path
        self.kind = configured_kind(run_path)
        self.tracker: Tracker | None = None
        self.resume_from: tuple[int, int] | None = None

    def resumed_at(self, kept_rows: Sequence[Mapping[str, Any]]) -> None:
        """The run continues after these rows (those its checkpoint kept): later steps are written
        anew on both axes (a resumed iteration may repeat its TO phase's episode count)."""
        self.resume_from = (
            max((int(r.get("updates", 0)) for r in kept_rows), default=0),
            max((int(r.get("to_episodes", 0)) for r in kept_rows), default=0),
        )

    def log_row(self, record: Mapping[str, Any]) -> None:
        """One metrics row (the tracker is opened, and the config logged, on the first)."""
        if self.kind == "none":
            return
        if self.tracker is None:
            self.tracker = open_tracker(self.run_path, self.kind, self.resume_from)
            if self.tracker is None:
                return
            atexit.register(self.tracker.close)
            config = self.run_path / CONFIG_FILE
            if config.is_file():
                self.tracker.log_config(config.read_text(), self.resume_from[0] if self.resume_from else 0)
        self.tracker.log_row(record)


def log_figures(run_path: Path, figures: Sequence[Path], step: int) -> int:
    """Evaluation figures (PNG) of a run to its tracker at a step (updates); how many were logged."""
    kind = configured_kind(run_path)
    pngs = [p for p in figures if p.suffix == ".png" and p.is_file()]
    if kind == "none" or not pngs:
        return 0
    tracker = open_tracker(run_path, kind)
    if tracker is None:
        return 0
    try:
        for path in pngs:
            tracker.log_image(f"evaluation/{path.stem}", path, step)
    finally:
        tracker.close()
    return len(pngs)
