"""Experiment tracking: the metrics rows, the resolved config and figures sent to TensorBoard or MLflow.

One small interface (:class:`~cacto_cli.tracking.base.Tracker`) with a TensorBoard and an MLflow
implementation, picked by ``training.tracking``; :class:`~cacto_cli.tracking.sink.RunTracking` is
what the metrics log of a run calls for each row it writes.
"""

from cacto_cli.tracking.base import TRACKING_EXTRA, Tracker, resolve_kind, scalars_of
from cacto_cli.tracking.sink import RunTracking, log_figures, open_tracker

__all__ = [
    "TRACKING_EXTRA",
    "RunTracking",
    "Tracker",
    "log_figures",
    "open_tracker",
    "resolve_kind",
    "scalars_of",
]
