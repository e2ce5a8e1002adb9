"""The executor of an evaluation, started only when a grid has to be solved."""

from __future__ import annotations

from types import TracebackType

from cacto_cli.settings import ExecutorSettings, ProblemSpec
from cacto_cli.to.executor import Executor, make_executor


class LazyPool:
    """The executor of one problem (``executor.kind``), started on first use only (a fully cached
    call starts none)."""

    def __init__(
        self, spec: ProblemSpec, executor: ExecutorSettings, workers: int, progress: str = "auto"
    ) -> None:
        self.spec = spec
        self.executor = executor
        self.workers = int(workers)
        self.progress = progress
        self._pool: Executor | None = None

    def get(self) -> Executor:
        """The open pool (started now if needed)."""
        if self._pool is None:
            pool = make_executor(self.spec, self.executor, self.workers, self.progress)
            pool.__enter__()
            self._pool = pool
            self.workers = pool.workers
        return self._pool

    def close(self, terminate: bool = False) -> None:
        """Stop the workers, if any were started."""
        if self._pool is not None:
            self._pool.close(terminate=terminate)
            self._pool = None

    def __enter__(self) -> LazyPool:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(terminate=exc_type is not None)
