"""Which executor runs the TO problems (``executor.kind``): worker processes here or Ray actors.

Both are an :class:`~cacto_cli.to.executor_base.Executor`: a context manager whose
``solve_all(tasks, value_gradients, label, fallback, should_stop)`` returns results in input order,
with the phase's counts in ``last_phase`` and the number of workers in ``workers`` once started
(docs/executors.md).
"""

from __future__ import annotations

from typing import Any

from cacto_cli.errors import ConfigError
from cacto_cli.settings import ExecutorSettings, ProblemSpec
from cacto_cli.to.executor_base import Executor
from cacto_cli.to.ray_pool import RAY_EXTRA_HINT, RayPool, ray_module
from cacto_cli.to.runner import TOPool

__all__ = ["Executor", "check_executor", "make_executor"]


def check_executor(executor: ExecutorSettings, source: str = "<resolved config>") -> None:
    """A :class:`ConfigError` ``executor.kind`` when it asks for Ray and Ray is not installed."""
    if executor.kind == "ray" and ray_module() is None:
        raise ConfigError(source, "executor.kind", f"ray needs Ray, which is not installed: {RAY_EXTRA_HINT}")


def make_executor(
    spec: ProblemSpec,
    executor: ExecutorSettings,
    workers: int,
    progress: str = "auto",
    verbose: bool | None = None,
    source: str = "<resolved config>",
) -> Executor[Any]:
    """The executor ``executor.kind`` names, not started (use it as a context manager).

    ``workers``: how many (0: one per CPU, of the Ray cluster for ``ray``), e.g. from
    :func:`~cacto_cli.settings.resolve_workers`.
    """
    if executor.kind == "ray":
        check_executor(executor, source)
        return RayPool(spec, workers, executor.address, executor.chunk, progress, verbose)
    return TOPool(spec, workers, progress, verbose)
