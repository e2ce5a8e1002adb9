"""Starting a training run: create its directory or reopen it, the one way every command does."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from cacto_cli.config import LoadedConfig
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import Settings


@dataclass(frozen=True)
class StartedRun:
    """A run directory ready for training, locked by this process."""

    run: RunDir
    resume: bool  # continue from its latest checkpoint (False: train from the beginning)
    created: bool  # made by this call


@contextmanager
def start_or_resume(
    path: Path,
    settings: Settings,
    *,
    loaded: LoadedConfig | None = None,
    existing: bool | None = None,
    writer: str = "cacto train",
    reporter: Reporter | None = None,
) -> Iterator[StartedRun]:
    """The run directory at ``path`` opened for training with ``settings``, its lock held inside.

    ``existing``: True, the run must exist (``--resume``); False, it must be new (absent or
    empty); None, either. A new directory gets the configuration (``loaded``: the parts already
    built from it) and is removed again when training fails before its first checkpoint. An
    existing one records ``settings`` where they differ (only keys a resume may change can:
    the caller checks) and, killed before its first checkpoint, starts over: what the killed
    process wrote of the buffer and the metrics goes.
    """
    new = existing is False or (
        existing is None and (not path.exists() or (path.is_dir() and not any(path.iterdir())))
    )
    if new:
        run = RunDir.create(path, settings, loaded)  # takes the run's lock
    else:
        run = RunDir.open(path)
        run.lock(writer)  # one writer per run: before anything is written
    try:
        run.check_writable()
        resume = False
        if not new:
            if run.resolved != settings.to_dict():
                run.write_config(settings)
            resume = run.latest_checkpoint() is not None
            if not resume:
                run.buffer_path.unlink(missing_ok=True)
                run.metrics_path.unlink(missing_ok=True)
                run.to_log_path.unlink(missing_ok=True)
                if reporter is not None:
                    reporter.line(f"{run.path}: no checkpoint yet; the run starts from the beginning")
        yield StartedRun(run, resume, new)
    except BaseException:
        # A run made here that failed before its first checkpoint leaves nothing behind (it would
        # only block the next attempt with "exists and is not empty").
        if new and not run.checkpoints():
            run.remove()
        raise
    finally:
        run.release()
