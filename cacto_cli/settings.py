"""Typed settings: the framework's configuration sections as frozen dataclasses that *are* the schema.

Each field states its default, its type (``float``, ``int``, ``bool``, a ``Literal`` of choices, a
tuple of positive integers or a mapping), an optional range rule and one help sentence, in one
place; validation, ``cacto config show`` and the README's configuration table are all derived from
here. The ``system`` and ``cost`` sections belong to plugins: :class:`PluginSettings` holds the
plugin's name and its options as the plugin declared them.

A resolved configuration is stored (``config.yaml``), hashed (checkpoints) and sent to TO workers
as plain data: :meth:`Settings.to_dict` gives exactly the mapping that the loader validated, with
numbers normalized (floats for ``float`` fields) and lists kept as lists, so the stored form and the
hash of an existing run do not depend on how the settings are represented in memory.
"""

from __future__ import annotations

import copy
import dataclasses
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from cacto_cli import setting_rules
from cacto_cli.errors import ConfigError, InvalidArgument, brief, suggest
from cacto_cli.setting_fields import FieldSpec, default_of, keywords_of, kind_of
from cacto_cli.setting_rules import (
    CANDIDATES,
    FRACTION,
    HIDDEN,
    LEARNING_RATE,
    MAX_COUNT,
    MAX_LIST,
    MAX_WORKERS,
    PRINT_LEVEL,
    REGULARIZATION,
    SECONDS,
    SEED,
    TOLERANCE,
    UNIT_INTERVAL,
    WORKERS,
    in_range,
    positive_integers,
    setting,
)
from cacto_cli.task import MAX_HORIZON, MAX_MAGNITUDE, TaskSettings

# Plugins declare their options' ranges with these rules and import them from here; they are
# defined in setting_rules with the rest.
AT_LEAST_ONE = setting_rules.AT_LEAST_ONE
MAGNITUDE = setting_rules.MAGNITUDE
MAX_LAYERS = setting_rules.MAX_LAYERS
MAX_WIDTH = setting_rules.MAX_WIDTH
NON_NEGATIVE = setting_rules.NON_NEGATIVE
POSITIVE = setting_rules.POSITIVE
POSITIVE_INTEGERS = setting_rules.POSITIVE_INTEGERS
Rule = setting_rules.Rule


# --------------------------------------------------------------------------------------------------
# The sections

#: The word of ``to.max_iter`` and ``to.max_seconds`` that asks training to measure them.
AUTO = "auto"
# ``auto`` limits before anything is measured (training's first TO phase, and any solve outside a
# run): generous, so that the measured distribution is that of converged solves, not of the limit.
AUTO_FIRST_MAX_ITER = 3000
AUTO_FIRST_MAX_SECONDS = 600.0


@dataclass(frozen=True)
class TOSettings:
    """``to:``: the trajectory-optimization solver and the guards around each solve."""

    solver: Literal["fatrop", "ipopt"] = setting(
        "fatrop", "NLP solver: fatrop (structure-exploiting interior point) or ipopt (with MUMPS)"
    )
    tol: float = setting(1e-6, "convergence tolerance of the solver", TOLERANCE, "1e-06")
    max_iter: int | Literal["auto"] = setting(
        1000,
        "iteration limit of one solve; `auto`: measured by training's first TO phase, see "
        "[Measured limits](#measured-limits)",
        in_range(1, 10**7),
    )
    print_level: int = setting(0, "solver verbosity (0: silent, output captured per solve)", PRINT_LEVEL)
    control_bounds: Literal["penalty", "hard"] = setting(
        "penalty", "control limits as the cost's penalty only, or also as hard bounds in the NLP"
    )
    linear_solver: Literal["mumps"] = setting("mumps", "IPOPT's linear solver (no HSL here)")
    acceptable_tol: float = setting(1e-4, "tolerance of the solver's acceptable stop", TOLERANCE, "1e-04")
    max_seconds: float | Literal["auto"] = setting(
        60.0,
        "wall-clock limit per solve; see [Robust TO](#robust-to); `auto`: measured like `max_iter`",
        SECONDS,
    )
    solver_cache_mb: int = setting(768, "solver memory per worker", in_range(1, 2**20))
    codegen: Literal["false", "auto", "true"] = setting(
        "false",
        "compile the NLP functions to C, cached on disk per problem shape (true/on, false/off, "
        "auto: when a C compiler exists)",
    )
    cache_dir: str = setting("", "where compiled NLP functions are cached (empty: $XDG_CACHE_HOME/cacto)")
    hessian: Literal["exact", "gauss-newton", "limited-memory"] = setting(
        "exact",
        "second derivatives of a solve: exact (of the Lagrangian), gauss-newton (of the cost only, "
        "IPOPT) or limited-memory (IPOPT's L-BFGS)",
    )
    fallback: Literal["naive", "none"] = setting(
        "naive", "training: re-solve failed warm-started problems from the naive warm start"
    )
    warm_start_limit: float = setting(
        10.0,
        "a warm start beyond this multiple of the sampling box or of `control_max` is not used",
        in_range(1.0, 1e6),
    )
    watchdog: bool = setting(
        False,
        "the solver's watchdog: after 10 shortened steps in a row, up to 3 full steps taken unchecked "
        "(fatrop's default; off here: such steps made solves that never return), see "
        "[Solves that never return](#solves-that-never-return)",
    )
    max_violation_factor: float = setting(
        1e4,
        "the solver accepts no iterate whose dynamics violation exceeds this multiple of max(1, the "
        "warm start's violation) (theta_max_fact of fatrop and IPOPT); see "
        "[Robot solves](#robot-solves)",
        in_range(1.0, 1e10),
        "1e+04",
    )
    rollout_retry: bool = setting(
        False,
        "a naive-warm-started solve that failed is solved again from the zero-control rollout of "
        "the dynamics, the result kept when it succeeds; see [Robot solves](#robot-solves)",
    )
    stationary_retry: bool = setting(
        True,
        "a naive-warm-started solve that stops after 0 or 1 iterations is solved again from slightly "
        "perturbed controls, the lower cost kept; see [Stationary naive guesses](#stationary-naive-guesses)",
    )

    @property
    def iteration_limit(self) -> int:
        """``max_iter`` as a number: ``auto`` before anything is measured is :data:`AUTO_FIRST_MAX_ITER`."""
        return AUTO_FIRST_MAX_ITER if self.max_iter == AUTO else int(self.max_iter)

    @property
    def seconds_limit(self) -> float:
        """``max_seconds`` as a number (``auto``: :data:`AUTO_FIRST_MAX_SECONDS`)."""
        return AUTO_FIRST_MAX_SECONDS if self.max_seconds == AUTO else float(self.max_seconds)

    @property
    def auto_limits(self) -> bool:
        """Whether ``max_iter`` or ``max_seconds`` is ``auto``."""
        return AUTO in (self.max_iter, self.max_seconds)

    def with_limits(self, max_iter: int | None = None, max_seconds: float | None = None) -> TOSettings:
        """These settings with numbers for the limits: the ``auto`` ones replaced by the given
        (measured) values, or by the first phase's generous ones when None; explicit numbers stay."""
        iterations = self.max_iter if self.max_iter != AUTO else max_iter or AUTO_FIRST_MAX_ITER
        seconds = self.max_seconds if self.max_seconds != AUTO else max_seconds or AUTO_FIRST_MAX_SECONDS
        return dataclasses.replace(self, max_iter=int(iterations), max_seconds=float(seconds))


@dataclass(frozen=True)
class TrainingSettings:
    """``training:``: the CACTO-SL loop, the networks' optimization and the replay buffer."""

    e_update: int = setting(200, "TO problems per iteration", in_range(1, 10**6))
    full_horizon_fraction: float = setting(
        0.5,
        "share of each TO phase's episodes started at t = 0; the others, and all of them in the "
        "reference, start at a uniform step in 1 … T−1; see docs/results.md",
        FRACTION,
    )
    biased_sampling: float = setting(
        0.0,
        "share of each TO phase's initial states (after the first phase) chosen by a score among "
        "`biased_candidates` uniform candidates each; 0: all uniform; see "
        "[Biased initial states](#biased-initial-states)",
        FRACTION,
    )
    biased_candidates: int = setting(
        4, "biased sampling: uniform candidates scored for each biased initial state", CANDIDATES
    )
    biased_score: Literal["disagreement", "value_gradient"] = setting(
        "disagreement",
        "biased sampling: `disagreement` of the critic's V(x, t0) with the cost of the actor's "
        "rollout from there, or `value_gradient`, the critic's slope ‖s ⊙ ∇ₓV‖",
    )
    compare_naive: float = setting(
        0.0,
        "share of each TO phase's policy-warm-started problems (after the first phase) solved again "
        "from the naive warm start, the lower-cost solution going into the buffer; 0: off; see "
        "[The naive warm start as a challenger](#the-naive-warm-start-as-a-challenger)",
        FRACTION,
    )
    updates_per_iteration: tuple[int, ...] = setting(
        [1000, 4000, 7000, 10000, 13000, 16000],
        "K: network updates of each iteration, the last entry repeating",
        positive_integers(MAX_COUNT, MAX_LIST),
    )
    max_updates: int = setting(
        50000, "training stops after this many network updates", in_range(1, MAX_COUNT)
    )
    batch_size: int = setting(128, "replay-buffer records per update", in_range(1, 2**20))
    buffer_size: int = setting(
        65536, "replay-buffer capacity (records; also bounded by memory)", in_range(1, MAX_COUNT)
    )
    lr_critic: float = setting(5e-4, "Adam learning rate of the critic", LEARNING_RATE, "5e-04")
    lr_actor: float = setting(1e-3, "Adam learning rate of the actor", LEARNING_RATE, "1e-03")
    lr_schedule: Literal["constant", "cosine"] = setting(
        "constant",
        "both learning rates over the run: `constant`, or `cosine` from `lr_critic` and `lr_actor` "
        "down to `lr_final` of them at `max_updates`; see [Learning-rate schedule](#learning-rate-schedule)",
    )
    lr_final: float = setting(
        0.1, "cosine schedule: the fraction of each initial learning rate reached at `max_updates`", FRACTION
    )
    tau: float = setting(1e-3, "target critic soft update", UNIT_INTERVAL, "1e-03")
    td_steps: int = setting(50, "L: steps of the TD(L) critic target", in_range(0, MAX_HORIZON))
    monte_carlo: bool = setting(False, "critic target: the full cost-to-go instead of TD(L)")
    k_s: float = setting(1e3, "Sobolev weight; 0 is plain CACTO", in_range(0.0, MAX_MAGNITUDE), "1000.0")
    reg_l1: float = setting(
        0.0, "actor L1 regularization; the reference uses 1e-2, see docs/results.md", REGULARIZATION
    )
    reg_l2: float = setting(0.0, "actor L2 regularization", REGULARIZATION)
    prioritized: bool = setting(False, "prioritized experience replay")
    prioritized_alpha: float = setting(0.6, "priority exponent α", FRACTION)
    prioritized_beta: float = setting(0.4, "importance-weight exponent β", FRACTION)
    prioritized_epsilon: float = setting(1e-6, "priority offset ε", UNIT_INTERVAL, "1e-06")
    checkpoint_every: int = setting(5000, "updates between checkpoints", in_range(1, MAX_COUNT))
    keep_checkpoints: int = setting(
        5,
        "checkpoints kept: the last N, plus the latest and every one an evaluation refers to "
        "(docs/run-directories.md); 0 keeps all",
        in_range(0, MAX_COUNT),
    )
    device: Literal["cpu", "cuda", "auto"] = setting("cpu", "where the networks train")
    compile: Literal["auto", "true", "false"] = setting(
        "auto",
        "the network update as one `torch.compile` graph; `auto`: on when a working C++ compiler is "
        "found, `false`: the eager reference; see `cacto train`",
    )
    seed: int = setting(0, "seed of Python, NumPy, torch and the state sampler", SEED)
    tracking: Literal["auto", "tensorboard", "mlflow", "none"] = setting(
        "auto",
        "experiment tracking of the metrics, the config and the evaluation figures: `tensorboard` "
        "(events in the run's `tensorboard/`), `mlflow` (`mlruns/`, or `MLFLOW_TRACKING_URI`), `none`; "
        "`auto`: tensorboard when it is installed (the `tracking` extra), else none; see docs/tracking.md",
    )


@dataclass(frozen=True)
class NetworkSettings:
    """``networks:``: the critic's and the actor's architecture."""

    critic_type: Literal["sine", "elu", "relu", "sine-elu"] = setting("sine", "critic activations")
    critic_hidden: tuple[int, ...] = setting([64, 64, 128, 128], "critic hidden widths", HIDDEN)
    omega0: float = setting(
        10.0, "SIREN ω0; the reference uses 30, see docs/results.md", in_range(0.0, 1e4, open_low=True)
    )
    actor_hidden: tuple[int, ...] = setting([256, 256], "actor hidden widths", HIDDEN)
    actor_output: Literal["linear", "tanh"] = setting(
        "linear", "`tanh`: u_max·tanh, the policy stays within the control limits"
    )
    embed_angles: bool = setting(
        True,
        "the system's `angle_states` enter the networks as (sin θ, cos θ), so V and π are 2π-periodic "
        "in them; `false`: raw normalized input like every other state",
    )


@dataclass(frozen=True)
class ExecutorSettings:
    """``executor:``: where TO runs (worker processes here, or Ray actors on a cluster)."""

    kind: Literal["local", "ray"] = setting(
        "local",
        "`local`: worker processes on this machine; `ray`: actors on a Ray cluster (the `ray` extra), "
        "see [TO on a cluster](#to-on-a-cluster)",
    )
    workers: int = setting(
        2,
        "TO workers (processes, or Ray actors); 0: one per CPU (of the Ray cluster with `ray`)",
        WORKERS,
    )
    address: str = setting(
        "",
        "the Ray cluster: `auto` (the one `ray start` began on this machine, or `RAY_ADDRESS`), "
        "`ray://host:10001`, or empty for a Ray of the command's own (never another one running on "
        "the machine)",
        shown='""',
    )
    chunk: int = setting(
        0,
        "`ray`: problems sent to an actor in one call, answered in one message (none started after "
        "0.5 s of the call); 0: by the queue and the solve time (up to 8, one near the end)",
        in_range(0, 1024),
    )


@dataclass(frozen=True)
class EvaluationSettings:
    """``evaluation:``: the regions a config adds to its system's, and the figures of grid-eval."""

    regions: Mapping[str, Any] = setting({}, "regions a config adds to its system's (see below)")
    rollout_points: int = setting(6, "rollouts drawn in grid-eval's trajectories.png", in_range(0, 10_000))


@dataclass(frozen=True)
class PluginSettings:
    """A ``system:`` or ``cost:`` section: the plugin's name and its resolved options."""

    name: str
    options: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """``{"name": ..., **options}``, the stored form."""
        return {"name": self.name, **copy.deepcopy(dict(self.options))}

    @classmethod
    def from_dict(cls, section: Mapping[str, Any]) -> PluginSettings:
        """The inverse of :meth:`to_dict`."""
        options = {k: copy.deepcopy(v) for k, v in section.items() if k != "name"}
        return cls(str(section["name"]), options)


SECTION_TYPES: dict[str, type] = {
    "to": TOSettings,
    "training": TrainingSettings,
    "networks": NetworkSettings,
    "executor": ExecutorSettings,
    "evaluation": EvaluationSettings,
}
PLUGIN_SECTIONS = ("system", "cost")
# ``task:`` is the framework's, with defaults its system suggests (cacto_cli.task).
TASK_SECTION = "task"
SECTIONS = (*PLUGIN_SECTIONS, TASK_SECTION, *SECTION_TYPES)

# Keys that may change when a run is resumed (they do not alter what the run computed so far); they
# are left out of the configuration hash that a checkpoint must match. The robustness settings of TO
# are among them: a run that times out too eagerly can be continued with a longer limit (what the
# next TO phases store may then differ from an uninterrupted run).
RESUMABLE_KEYS = (
    ("training", "max_updates"),
    ("training", "device"),
    ("training", "compile"),
    ("training", "keep_checkpoints"),
    ("executor", "kind"),
    ("executor", "workers"),
    ("executor", "address"),
    ("executor", "chunk"),
    ("to", "max_seconds"),
    ("to", "solver_cache_mb"),
    ("to", "cache_dir"),
    ("to", "fallback"),
    ("to", "warm_start_limit"),
    ("to", "stationary_retry"),
    ("to", "watchdog"),
    ("training", "tracking"),
)


@dataclass(frozen=True)
class Settings:
    """A resolved configuration: the system and cost plugins with their options, and every section."""

    system: PluginSettings
    cost: PluginSettings
    to: TOSettings = field(default_factory=TOSettings)
    training: TrainingSettings = field(default_factory=TrainingSettings)
    networks: NetworkSettings = field(default_factory=NetworkSettings)
    executor: ExecutorSettings = field(default_factory=ExecutorSettings)
    evaluation: EvaluationSettings = field(default_factory=EvaluationSettings)
    task: TaskSettings = field(default_factory=TaskSettings)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain data: what config.yaml holds and what is hashed."""
        out: dict[str, Any] = {"system": self.system.to_dict(), "task": self.task.to_dict()}
        out["cost"] = self.cost.to_dict()
        for section in SECTION_TYPES:
            out[section] = section_to_dict(getattr(self, section))
        return out

    @classmethod
    def from_dict(cls, resolved: Mapping[str, Any], source: str = "<resolved config>") -> Settings:
        """Typed settings from a resolved mapping (every key present or defaulted, each checked)."""
        sections = {name: section_from_dict(kind, resolved.get(name) or {}, source, name)
                    for name, kind in SECTION_TYPES.items()}  # fmt: skip
        return cls(
            PluginSettings.from_dict(resolved["system"]),
            PluginSettings.from_dict(resolved["cost"]),
            **sections,
            task=TaskSettings.from_dict(resolved.get("task") or {}),
        )


@dataclass(frozen=True)
class ProblemSpec:
    """What a TO worker needs to build its problem: the two plugins with their options, the TO
    settings and the task (time step, horizon, integrator … of the system)."""

    system: PluginSettings
    cost: PluginSettings
    to: TOSettings = field(default_factory=TOSettings)
    task: TaskSettings = field(default_factory=TaskSettings)


def check_workers(workers: int) -> int:
    """A number of TO worker processes, 1 to MAX_WORKERS (:class:`InvalidArgument` ``workers`` otherwise)."""
    if isinstance(workers, bool) or int(workers) != workers or not 1 <= workers <= MAX_WORKERS:
        raise InvalidArgument("workers", f"must be in 1..{MAX_WORKERS}, got {brief(workers)}")
    return int(workers)


def resolve_workers(executor: ExecutorSettings, workers: int | None = None) -> int:
    """``workers`` when given (checked by :func:`check_workers`), else ``executor.workers``; 0 means
    one per CPU, which the executor resolves when it starts."""
    return executor.workers if workers is None else check_workers(workers)


# --------------------------------------------------------------------------------------------------
# The schema derived from the dataclasses


def fields_of(section: str) -> dict[str, FieldSpec]:
    """The options of a framework section, in declaration order."""
    return _SCHEMA[section]


def _build_schema() -> dict[str, dict[str, FieldSpec]]:
    schema: dict[str, dict[str, FieldSpec]] = {}
    for section, cls in SECTION_TYPES.items():
        hints = typing.get_type_hints(cls)
        specs = {}
        for f in dataclasses.fields(cls):
            kind, choices = kind_of(hints[f.name])
            specs[f.name] = FieldSpec(
                section=section,
                name=f.name,
                kind=kind,
                default=default_of(f),
                help=str(f.metadata.get("help", "")),
                rule=f.metadata.get("rule"),
                choices=choices,
                shown_default=str(f.metadata.get("shown", "")),
                keywords=keywords_of(hints[f.name]),
            )
        schema[section] = specs
    return schema


_SCHEMA = _build_schema()
#: section -> option -> :class:`FieldSpec`, for every framework section.
SCHEMA: Mapping[str, Mapping[str, FieldSpec]] = _SCHEMA


def iter_fields() -> Iterator[FieldSpec]:
    """Every framework option, section by section."""
    for specs in _SCHEMA.values():
        yield from specs.values()


def resolve_section(section: str, raw: Mapping[str, Any], source: str) -> dict[str, Any]:
    """A section's options in stored form: every key checked, every missing one defaulted."""
    specs = _SCHEMA[section]
    for key in raw:
        if key not in specs:
            raise ConfigError(source, f"{section}.{key}", f"unknown key{suggest(str(key), tuple(specs))}")
    return {
        name: spec.check(raw[name] if name in raw else copy.deepcopy(spec.default), source)
        for name, spec in specs.items()
    }


def section_to_dict(value: Any) -> dict[str, Any]:
    """A settings section in stored form (tuples as lists, mappings copied)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(value):
        item = getattr(value, f.name)
        if isinstance(item, tuple):
            item = list(item)
        elif isinstance(item, Mapping):
            item = copy.deepcopy(dict(item))
        out[f.name] = item
    return out


def section_from_dict(cls: type, raw: Mapping[str, Any], source: str, section: str) -> Any:
    """A typed settings section from (possibly partial) stored-form options, checked by the schema."""
    values = resolve_section(section, raw, source)
    typed = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return cls(**typed)


def to_settings(options: TOSettings | Mapping[str, Any] | None, source: str = "to options") -> TOSettings:
    """TOSettings as given, or from a partial mapping of ``to:`` options (checked like a config)."""
    if isinstance(options, TOSettings):
        return options
    settings: TOSettings = section_from_dict(TOSettings, dict(options or {}), source, "to")
    return settings


def markdown_table() -> str:
    """The README's configuration table of the framework's sections, generated from the schema."""
    lines = ["| key | default | allowed | meaning |", "| --- | --- | --- | --- |"]
    for spec in iter_fields():
        meaning = spec.help[0].upper() + spec.help[1:] + "." if spec.help else ""
        lines.append(f"| `{spec.key}` | `{spec.default_text}` | {spec.allowed} | {meaning} |")
    return "\n".join(lines)
