"""The run directory of a training run (SPEC §9): one type that knows its files.

``RUN_DIR/config.yaml`` (the resolved configuration), ``layout.json`` (its layout version),
``metrics.jsonl``, ``to_problems.jsonl`` (the TO problems that failed), ``buffer.h5``,
``checkpoints/NNNNNNN.h5``, ``eval/`` (evaluation outputs,
``eval/cache/`` for grid results) and ``export/`` (docs/run-directories.md). Train, evaluate,
grid-eval and export all open a run through :class:`RunDir`: the configuration, the typed settings,
the system and cost (built once, on first use), the checkpoints and the policy and critic of one.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cacto_cli.config import (
    LoadedConfig,
    apply_overrides,
    dump_config,
    load_resolved,
    parse_override,
    read_yaml,
    resolve_settings,
)
from cacto_cli.errors import ConfigError, InvalidArgument, RunDirExistsError, UserInputError, suggest
from cacto_cli.files import DirectoryLock, check_writable, remove_stale_temporaries
from cacto_cli.migrate.absent_keys import with_absent_keys
from cacto_cli.migrate.layout import StoredLayout, earlier_hashes, read_layout, stored_form, write_layout
from cacto_cli.run_hash import run_config_hash

__all__ = ["RunDir", "run_config_hash"]
from cacto_cli.settings import SCHEMA, Settings

if TYPE_CHECKING:
    from cacto_cli.learning.checkpoint import Checkpoint, PolicyCheckpoint

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.jsonl"
TO_LOG_FILE = "to_problems.jsonl"  # the TO problems that failed, timed out or fell back
BUFFER_FILE = "buffer.h5"
NEXT_BUFFER_FILE = "buffer.next.h5"  # the buffer of a checkpoint being written
CHECKPOINT_DIR = "checkpoints"
EVAL_DIR = "eval"
CACHE_DIR = "cache"
EXPORT_DIR = "export"
LOCK_FILE = "cacto.lock"

# The ``to`` keys an evaluation of a trained run may set (``evaluate``/``grid-eval RUN --set
# to.KEY=VALUE``): how each problem is solved and for how long, never which problem it is
# (``control_bounds`` changes the NLP) nor what the networks learned from. A key added here works at
# once: the evaluation cache keys every TO setting a grid depends on.
EVALUATION_TO_KEYS = (
    "max_seconds",
    "max_iter",
    "tol",
    "acceptable_tol",
    "solver",
    "print_level",
    "codegen",
    "hessian",
    "cache_dir",
    "solver_cache_mb",
    "fallback",
    "warm_start_limit",
    "stationary_retry",
    "watchdog",
    "max_violation_factor",
    "rollout_retry",
)


def _evaluation_key(text: str) -> str | None:
    """The ``to`` key an evaluation's ``--set`` override sets (None for ``executor.*``); any other
    key is a UserInputError naming it."""
    parts, _value = parse_override(text)
    key = ".".join(parts)
    if parts[0] == "executor":
        return None
    if parts[0] == "to" and len(parts) == 2 and parts[1] in EVALUATION_TO_KEYS:
        return parts[1]
    allowed = [f"to.{k}" for k in EVALUATION_TO_KEYS]
    unknown = parts[0] == "to" and (len(parts) != 2 or parts[1] not in SCHEMA["to"])
    why = (
        f"not a TO setting{suggest(key, allowed)}" if unknown else "a run directory's configuration is fixed"
    )
    raise UserInputError(
        f"--set {key}: {why}; an evaluation may set only executor.* and {', '.join(allowed)}"
    )


def _holds_files(folder: Path) -> bool:
    """Whether a folder holds anything but a lock file (which a failed attempt may leave)."""
    return any(entry.name != LOCK_FILE for entry in folder.iterdir())


class RunDir:
    """A training run's directory; open one with :meth:`open` (existing) or :meth:`create` (new).

    ``layout``: how the directory was written (:mod:`cacto_cli.migrate.layout`); a run of an earlier
    layout is read as today's, keeps its layout on disk and accepts the hashes its checkpoints carry.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        resolved: dict[str, Any],
        settings: Settings,
        layout: StoredLayout | None = None,
    ) -> None:
        self.path = Path(path)
        self.resolved = resolved
        # config.yaml's configuration, which the checkpoints were written for: ``resolved`` less an
        # evaluation's overrides (use_overrides).
        self.stored = resolved
        self.settings = settings
        self.to_overrides: dict[str, Any] = {}
        self.layout = layout or StoredLayout()
        self._lock = DirectoryLock(self.path / LOCK_FILE)
        self._created = False  # whether this object made the folder (remove() deletes it then)

    # -- finding, opening, creating ---------------------------------------------------------------
    @staticmethod
    def is_run_dir(path: str | os.PathLike[str]) -> bool:
        """Whether ``path`` is a run directory (a folder holding config.yaml) rather than a CONFIG."""
        folder = Path(path)
        return folder.is_dir() and (folder / CONFIG_FILE).is_file()

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> RunDir:
        """An existing run directory; its stored configuration is read and checked."""
        folder = Path(path)
        if not folder.is_dir():
            raise UserInputError(f"{folder}: no such run directory")
        config = folder / CONFIG_FILE
        if not config.is_file():
            raise UserInputError(f"{folder}: not a cacto run directory (no {CONFIG_FILE})")
        stored = read_yaml(config)
        settings = resolve_settings(with_absent_keys(stored), str(config), notices=False)
        return cls(folder, settings.to_dict(), settings, read_layout(folder, stored))

    @classmethod
    def create(
        cls, path: str | os.PathLike[str], settings: Settings, loaded: LoadedConfig | None = None
    ) -> RunDir:
        """A new run directory holding the resolved configuration; an existing non-empty one is refused.

        ``loaded``: the system and cost of ``settings`` when the caller has built them already.
        """
        folder = Path(path)
        if folder.exists() and (not folder.is_dir() or _holds_files(folder)):
            raise RunDirExistsError(str(folder))
        existed = folder.exists()
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserInputError(
                f"{folder}: cannot create the run directory ({exc.strerror or exc})"
            ) from None
        check_writable(folder)
        run = cls(folder, settings.to_dict(), settings)
        run._created = not existed
        run.lock()
        if _holds_files(folder):  # another process created this run in the meantime
            run.release()
            raise RunDirExistsError(str(folder))
        try:
            run.checkpoint_dir.mkdir(exist_ok=True)
            write_layout(folder)  # before config.yaml, which makes the folder a run directory
            dump_config(run.resolved, run.config_path)
        except BaseException:  # a signal or a full disk half-way: no half-made run is left behind
            run.remove()
            raise
        if loaded is not None:
            run.__dict__["built"] = loaded  # the cached_property's slot
        return run

    # -- one writer at a time ----------------------------------------------------------------------
    def lock(self, command: str = "") -> None:
        """Become the run's only writer (``cacto.lock``); held until :meth:`release` or exit.

        Another live holder is a :class:`~cacto_cli.files.LockHeld` error naming its pid and host.
        Once held, the temporary files of writes that an earlier process was killed in are removed.
        """
        self._lock.acquire(command)
        for folder in (self.path, self.checkpoint_dir):
            remove_stale_temporaries(folder)

    def release(self) -> None:
        """Give up the lock."""
        self._lock.release()

    def check_writable(self) -> None:
        """Refuse a run directory (or its ``checkpoints/``) that cannot be written, before training."""
        check_writable(self.path)
        if self.checkpoint_dir.is_dir() or not self.checkpoint_dir.exists():
            self.checkpoint_dir.mkdir(exist_ok=True)
            check_writable(self.checkpoint_dir)
        else:
            raise UserInputError(f"{self.checkpoint_dir}: not a directory")

    def remove(self) -> None:
        """Delete what this run wrote: the folder when :meth:`create` made it, else its contents."""
        import shutil

        self.release()
        if self._created:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        for entry in self.path.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)

    @staticmethod
    def default_path(config_path: str | os.PathLike[str], seed: int) -> Path:
        """``runs/<config stem>-<date-time>-s<seed>`` under the current directory."""
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        return Path("runs") / f"{Path(config_path).stem}-{stamp}-s{seed}"

    def write_config(self, settings: Settings) -> None:
        """Store changed settings (on resume only keys outside the configuration hash change)."""
        self.settings = settings
        self.resolved = self.stored = settings.to_dict()
        dump_config(stored_form(self.resolved, self.layout), self.config_path)

    def use_overrides(self, overrides: list[str]) -> None:
        """This invocation's ``--set`` overrides, applied in memory and never stored: where TO runs
        (``executor.*``) and how each problem is solved (``to.KEY`` of :data:`EVALUATION_TO_KEYS`).

        Any other key is refused, a run's configuration being fixed; a bad value is a ``ConfigError``
        naming the key. The ``to`` keys given are in :attr:`to_overrides`; the checkpoints are still
        checked against the stored configuration.
        """
        given = [_evaluation_key(text) for text in overrides]
        if not overrides:
            return
        try:  # the values are checked as a configuration's; a bad one is named as the --set it came from
            self.settings = resolve_settings(apply_overrides(self.resolved, overrides), "--set")
        except ConfigError as exc:
            raise UserInputError(f"--set {exc.key}: {exc.message}") from None
        self.resolved = self.settings.to_dict()
        to = self.resolved["to"]
        self.to_overrides = {k: to[k] for k in dict.fromkeys(k for k in given if k is not None)}
        self.__dict__.pop("built", None)  # the cached_property's slot: rebuilt with these settings

    # -- what it holds -----------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The folder's name."""
        return self.path.name

    @property
    def config_path(self) -> Path:
        """``config.yaml``."""
        return self.path / CONFIG_FILE

    @property
    def metrics_path(self) -> Path:
        """``metrics.jsonl``."""
        return self.path / METRICS_FILE

    @property
    def to_log_path(self) -> Path:
        """``to_problems.jsonl``: one line per TO problem of training that failed, timed out or fell
        back (:mod:`cacto_cli.learning.to_log`)."""
        return self.path / TO_LOG_FILE

    @property
    def buffer_path(self) -> Path:
        """``buffer.h5``."""
        return self.path / BUFFER_FILE

    @property
    def next_buffer_path(self) -> Path:
        """``buffer.next.h5``: written before a checkpoint, renamed to buffer.h5 after it."""
        return self.path / NEXT_BUFFER_FILE

    @property
    def checkpoint_dir(self) -> Path:
        """``checkpoints/``."""
        return self.path / CHECKPOINT_DIR

    @property
    def eval_dir(self) -> Path:
        """``eval/``: the outputs of evaluate and grid-eval."""
        return self.path / EVAL_DIR

    @property
    def cache_dir(self) -> Path:
        """``eval/cache/``: grid results keyed by everything they depend on."""
        return self.eval_dir / CACHE_DIR

    @property
    def export_dir(self) -> Path:
        """``export/``."""
        return self.path / EXPORT_DIR

    @property
    def config_hash(self) -> str:
        """:func:`run_config_hash` of the stored configuration (what new checkpoints carry)."""
        return run_config_hash(self.stored)

    def accepts_hash(self, digest: str) -> bool:
        """Whether a checkpoint's configuration hash is this run's (or, for a run of an earlier
        layout, the hash its release gave it)."""
        return digest == self.config_hash or digest in earlier_hashes(self.stored, self.layout)

    @cached_property
    def built(self) -> LoadedConfig:
        """The run's system, cost and regions, built on first use, with the settings as stored."""
        return load_resolved(self.resolved, str(self.config_path), self.layout)

    @property
    def loaded(self) -> LoadedConfig:
        """:attr:`built`, with the TO settings the run's solves use: a ``to.max_iter`` or
        ``to.max_seconds`` of ``auto`` is the limit the run measured (its latest checkpoint's; the
        generous first-phase limit before any), so evaluations solve as the last TO phase did."""
        built = self.built
        if not built.settings.to.auto_limits:
            return built
        from cacto_cli.learning.checkpoint import read_to_limits

        for attempt in range(2):  # a checkpoint that retention removed meanwhile: look again
            latest = self.latest_checkpoint()
            try:
                mark = (str(latest), latest.stat().st_mtime_ns if latest is not None else 0)
                cached = self.__dict__.get("_measured")
                if cached is not None and cached[0] == mark and cached[1] is built:
                    return cached[2]
                record = read_to_limits(latest) if latest is not None else {}
                break
            except (FileNotFoundError, UserInputError):
                if attempt or (latest is not None and latest.is_file()):
                    raise
        to = built.settings.to.with_limits(record.get("max_iter") or None, record.get("max_seconds") or None)
        measured = dataclasses.replace(built, settings=dataclasses.replace(built.settings, to=to))
        self.__dict__["_measured"] = (mark, built, measured)
        return measured

    # -- checkpoints -------------------------------------------------------------------------------
    def checkpoint_path(self, updates: int) -> Path:
        """``checkpoints/NNNNNNN.h5`` for a number of updates."""
        from cacto_cli.learning.checkpoint import checkpoint_path

        return checkpoint_path(self.path, updates)

    def checkpoints(self) -> list[tuple[int, Path]]:
        """The run's checkpoints as (updates, path), sorted by updates."""
        from cacto_cli.learning.checkpoint import list_checkpoints

        return list_checkpoints(self.path)

    def latest_checkpoint(self) -> Path | None:
        """The checkpoint with the most updates, or None."""
        found = self.checkpoints()
        return found[-1][1] if found else None

    def require_checkpoints(self) -> list[tuple[int, Path]]:
        """The checkpoints; none is a UserInputError."""
        found = self.checkpoints()
        if not found:
            raise UserInputError(f"{self.checkpoint_dir}: no checkpoint files; train first (cacto train)")
        return found

    def select(self, spec: int | str | None = "latest") -> Path:
        """Checkpoint ``spec`` (its number of updates) or the latest one; absent → UserInputError."""
        if spec is None or spec == "latest":
            return self.require_checkpoints()[-1][1]
        text = str(spec).strip()
        if not text.isdigit():
            raise InvalidArgument("checkpoint", f"expected a number of updates or 'latest', got {spec!r}")
        path = self.checkpoint_path(int(text))
        if not path.is_file():
            available = ", ".join(str(updates) for updates, _ in self.checkpoints()) or "none"
            raise UserInputError(f"{path}: no such checkpoint (available updates: {available})")
        return path

    def load_checkpoint(self, path: Path) -> Checkpoint:
        """A checkpoint of this run, its networks checked against the run's system."""
        from cacto_cli.learning.checkpoint import load_checkpoint

        checkpoint = load_checkpoint(path)
        if not self.accepts_hash(checkpoint.config_hash):
            raise UserInputError(
                f"{path}: written for a different configuration than {self.config_path} "
                "(was config.yaml edited?)"
            )
        system = self.loaded.system
        n, m = system.n, system.m
        actor, critic = checkpoint.actor, checkpoint.critic
        if critic.n_state != n or actor.n_state != n or actor.n_control != m:
            raise UserInputError(
                f"{path}: networks do not match the run's system (n={n}, m={m}); "
                "is it from this run directory?"
            )
        return checkpoint

    def load_policy(self, path: Path) -> PolicyCheckpoint:
        """The actor and critic (eval mode) and counters of a checkpoint of this run."""
        from cacto_cli.learning.checkpoint import PolicyCheckpoint

        return PolicyCheckpoint.of(self.load_checkpoint(path))
