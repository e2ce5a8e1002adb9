"""The training runs of a study: where each (variant, seed) run stands, and training it from there.

A run directory ``<out>/<variant>/s<seed>`` is *new* (absent or empty), *unstarted* (its
configuration written, no checkpoint yet: started again from the beginning), *partial* (resumed
from its latest checkpoint by the ``cacto train --resume`` machinery) or *finished* (its latest
checkpoint has ``training.max_updates`` updates and ends an iteration). A directory made with
another configuration than the study's is refused, naming the first key that differs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cacto_cli.errors import UserInputError
from cacto_cli.run_dir import RunDir, run_config_hash
from cacto_cli.settings import Settings, resolve_workers
from cacto_cli.study.spec import StudySpec, Variant

if TYPE_CHECKING:
    from cacto_cli.learning.loop import TrainOutcome
    from cacto_cli.learning.reporting import Reporter

NEW, UNSTARTED, PARTIAL, FINISHED = "new", "unstarted", "partial", "finished"


@dataclass(frozen=True)
class PlannedRun:
    """One (variant, seed) run of a study and where it stands."""

    variant: str
    seed: int
    path: Path
    settings: Settings
    state: str
    updates: int  # of the latest checkpoint (0 without one)

    @property
    def max_updates(self) -> int:
        """Where training stops."""
        return self.settings.training.max_updates

    def action(self) -> str:
        """What training will do with the run, in words."""
        if self.state == FINISHED:
            return f"finished ({self.updates} updates): skip training"
        if self.state == PARTIAL:
            return f"resume from update {self.updates} to {self.max_updates}"
        if self.state == UNSTARTED:
            return f"start again (no checkpoint yet), {self.max_updates} updates"
        return f"train, {self.max_updates} updates"


def first_difference(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> str | None:
    """The first dotted key whose value differs between two nested mappings (None if equal)."""
    for key in [*a, *(k for k in b if k not in a)]:
        name = f"{prefix}{key}"
        if key not in a or key not in b:
            return name
        left, right = a[key], b[key]
        if isinstance(left, Mapping) and isinstance(right, Mapping):
            found = first_difference(left, right, f"{name}.")
            if found is not None:
                return found
        elif left != right or type(left) is not type(right):
            return name
    return None


def plan_run(spec: StudySpec, variant: Variant, seed: int) -> PlannedRun:
    """Where the run of ``variant`` with ``seed`` stands (its directory read, nothing written)."""
    path = spec.run_path(variant, seed)
    settings = variant.settings_for(seed, f"{spec.path}: variants.{variant.name}")
    if not path.exists() or (path.is_dir() and not any(path.iterdir())):
        return PlannedRun(variant.name, seed, path, settings, NEW, 0)
    if not RunDir.is_run_dir(path):
        raise UserInputError(f"{path}: exists but is not a cacto run directory; move it out of the study")
    run = RunDir.open(path)
    wanted = settings.to_dict()
    if run.config_hash != run_config_hash(wanted):
        key = first_difference(run.resolved, wanted) or "the configuration"
        raise UserInputError(
            f"{path}: made with another configuration than variant {variant.name!r} of {spec.path} "
            f"({key} differs); move the run away or give the study another out"
        )
    found = run.checkpoints()
    if not found:
        return PlannedRun(variant.name, seed, path, settings, UNSTARTED, 0)
    updates, latest = found[-1]
    # An iteration always runs whole: a checkpoint at or past max_updates taken inside the last
    # iteration (checkpoint_every) is not the end of the run.
    counters = run.load_checkpoint(latest).counters
    inside = counters.get("to_done", 0) or counters.get("updates_in_iteration", 0)
    state = FINISHED if updates >= settings.training.max_updates and not inside else PARTIAL
    return PlannedRun(variant.name, seed, path, settings, state, updates)


def plan_runs(spec: StudySpec, variants: Sequence[Variant] | None = None) -> list[PlannedRun]:
    """Every run of the study (or of ``variants``), variant by variant, seed by seed."""
    chosen = spec.variants if variants is None else variants
    return [plan_run(spec, variant, seed) for variant in chosen for seed in spec.seeds]


def train_run(planned: PlannedRun, workers: int | None, reporter: Reporter) -> TrainOutcome:
    """Train a planned run that is not finished: create it, start it again, or resume it."""
    from cacto_cli.learning.loop import train
    from cacto_cli.learning.start import start_or_resume

    # Only keys a resume may change differ from the stored configuration (checked by plan_run).
    with start_or_resume(planned.path, planned.settings, writer="cacto study") as started:
        count = resolve_workers(started.run.settings.executor, workers)
        return train(started.run, count, started.resume, None, reporter)
