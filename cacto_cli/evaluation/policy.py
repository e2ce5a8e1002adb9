"""Evaluation of a training run on a region grid (SPEC §8) with the policy and/or the naive warm start.

:func:`grid_eval_run` solves TO from every grid point with the warm start rolled out by a checkpoint's
actor (and/or the naive one) and writes tables, CSV, JSON and figures. Each grid result is cached as
JSON in ``RUN_DIR/eval/cache/`` under a key of everything it depends on (region, mesh, fixed
components, system, cost and TO settings, a digest of the actor's weights), so that the learning
curves of :mod:`cacto_cli.evaluation.curves` only solve what is new. The naive warm start does not
depend on a checkpoint: it is cached once per run.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import torch

from cacto_cli.config import LoadedConfig, load_resolved
from cacto_cli.errors import InternalFailure, UserInputError
from cacto_cli.evaluation.grid import (
    WARM_STARTS,
    GridResult,
    check_region,
    evaluate_grid,
    grid_record,
    region_horizon,
    write_grid_outputs,
)
from cacto_cli.learning.checkpoint import CHECKPOINT_DIR, list_checkpoints, load_checkpoint
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.rollout import policy_rollout
from cacto_cli.learning.run_dir import CONFIG_FILE, EVAL_DIR, read_run_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.progress import log_line
from cacto_cli.to.runner import TOPool

CACHE_DIR = "cache"
CACHE_FORMAT = 1
# A policy cost counts as lower (or higher) than the naive one only beyond this relative difference:
# two solves that reach the same minimum differ by round-off, which is no improvement.
IMPROVEMENT_RTOL = 1e-6


# --------------------------------------------------------------------------------------------------
# Runs and checkpoints


def open_run(run_dir: Path) -> LoadedConfig:
    """The run's stored configuration, rebuilt (system, cost, regions)."""
    if not run_dir.is_dir():
        raise UserInputError(f"{run_dir}: no such run directory")
    if not (run_dir / CONFIG_FILE).is_file():
        raise UserInputError(f"{run_dir}: not a cacto run directory (no {CONFIG_FILE})")
    return load_resolved(read_run_config(run_dir), str(run_dir / CONFIG_FILE))


def require_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """The run's checkpoints as (updates, path); none is a UserInputError."""
    found = list_checkpoints(run_dir)
    if not found:
        raise UserInputError(f"{run_dir / CHECKPOINT_DIR}: no checkpoint files; train first (cacto train)")
    return found


def network_digest(network: Actor | Critic) -> str:
    """Short SHA-256 of a network's spec and weights: what a cached result of its policy depends on."""
    digest = hashlib.sha256(json.dumps(network.spec(), sort_keys=True).encode())
    for name, tensor in sorted(network.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


@dataclass
class PolicyCheckpoint:
    """The networks and counters of one checkpoint."""

    path: Path
    actor: Actor
    critic: Critic
    counters: dict[str, int]
    digest: str

    @property
    def name(self) -> str:
        """The file stem, e.g. ``0000040``."""
        return self.path.stem

    @property
    def updates(self) -> int:
        """Number of updates when it was written."""
        return int(self.counters.get("updates", int(self.path.stem)))

    @property
    def to_episodes(self) -> int:
        """Number of TO episodes used for training so far."""
        return int(self.counters.get("to_episodes", 0))

    def info(self) -> dict[str, Any]:
        """JSON description."""
        return {
            "file": str(self.path),
            "name": self.name,
            "updates": self.updates,
            "to_episodes": self.to_episodes,
            "iteration": int(self.counters.get("iteration", 0)),
            "actor_digest": self.digest,
        }


def single_threaded_torch() -> None:
    """One intra-op thread, as in training: the networks are small (a 176-point DI rollout is ~60x
    slower with two threads on two cores) and the TO workers need the cores."""
    torch.set_num_threads(1)


def read_policy(path: Path, loaded: LoadedConfig) -> PolicyCheckpoint:
    """Load a checkpoint's networks and check them against the run's system."""
    checkpoint = load_checkpoint(path)
    system = loaded.system
    actor = checkpoint.actor
    if actor.n_state != system.n or actor.n_control != system.m or checkpoint.critic.n_state != system.n:
        raise UserInputError(
            f"{path}: networks do not match the run's system (n={system.n}, m={system.m}); "
            "is it from this run directory?"
        )
    actor.eval()
    checkpoint.critic.eval()
    return PolicyCheckpoint(path, actor, checkpoint.critic, dict(checkpoint.counters), network_digest(actor))


# --------------------------------------------------------------------------------------------------
# Policy warm start


class PolicyWarmStart:
    """Warm-start callable for :func:`evaluate_grid`: the actor's rollouts from every initial state.

    All points are rolled out in one batch from time ``t0_step``·dt for ``horizon`` steps; the last
    rollout is kept (``states`` (B, H+1, n), ``controls`` (B, H, m)) for costs and plots.
    """

    def __init__(self, actor: Actor, problem: OptimalControlProblem, t0_step: int, horizon: int) -> None:
        self.actor = actor
        self.problem = problem
        self.t0_step = int(t0_step)
        self.horizon = int(horizon)
        self.states: np.ndarray | None = None
        self.controls: np.ndarray | None = None

    def __call__(self, initial_states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count = len(initial_states)
        pairs = policy_rollout(
            self.actor,
            self.problem,
            initial_states,
            np.full(count, self.t0_step),
            np.full(count, self.horizon),
        )
        self.states = np.stack([states for states, _ in pairs])
        self.controls = np.stack([controls for _, controls in pairs])
        return self.states, self.controls

    def costs(self) -> np.ndarray:
        """Total cost of each rolled-out trajectory (running costs + terminal cost; NaN if diverged)."""
        if self.states is None or self.controls is None:
            raise InternalFailure("policy rollout costs requested before any rollout")
        return rollout_costs(self.problem, self.states, self.controls)


def rollout_costs(problem: OptimalControlProblem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Σ l(x_t, u_t) + l_T(x_H) for each trajectory of a batch; NaN where it is not finite."""
    totals = []
    with np.errstate(all="ignore"):
        for s, c in zip(states, controls, strict=True):
            total = float(problem.trajectory_costs(s, c).sum()) if np.all(np.isfinite(s)) else math.nan
            totals.append(total if math.isfinite(total) else math.nan)
    return np.array(totals)


class LazyPool:
    """A TOPool of one configuration, started on first use only (a fully cached call starts none)."""

    def __init__(self, resolved: dict[str, Any], workers: int, progress: str = "auto") -> None:
        self.resolved = resolved
        self.workers = int(workers)
        self.progress = progress
        self._pool: TOPool | None = None

    def get(self) -> TOPool:
        """The open pool (started now if needed)."""
        if self._pool is None:
            pool = TOPool(self.resolved, self.workers, progress=self.progress)
            pool.__enter__()
            self._pool = pool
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


# --------------------------------------------------------------------------------------------------
# Cache


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# TO settings that cannot change a grid result: the solver cache's size, and the training-only
# fallback (grid evaluation measures the warm start it is given and never falls back).
_NO_EFFECT_ON_GRIDS = ("solver_cache_mb", "fallback")


def cache_key(
    loaded: LoadedConfig,
    region: str,
    mesh: float | None,
    fix: Mapping[str, float],
    warm_start: str,
    actor_digest: str | None = None,
) -> dict[str, Any]:
    """Everything a grid result depends on, as plain JSON data."""
    spec = loaded.regions[region]
    return {
        "format": CACHE_FORMAT,
        "warm_start": warm_start,
        "region": region,
        "region_spec": _plain(
            {
                "axes": spec.axes,
                "low": spec.low,
                "high": spec.high,
                "fixed": dict(spec.fixed),
                "sampled": dict(spec.sampled),
                "seed": spec.seed,
                "t0": spec.t0,
            }
        ),
        "mesh": float(spec.mesh if mesh is None else mesh),
        "fix": {k: float(fix[k]) for k in sorted(fix)},
        "system": _plain(loaded.data["system"]),
        "cost": _plain(loaded.data["cost"]),
        "to": {k: v for k, v in _plain(loaded.data["to"]).items() if k not in _NO_EFFECT_ON_GRIDS},
        "actor": actor_digest,
    }


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]", "_", text)


def cache_path(run_dir: Path, key: Mapping[str, Any], name: str) -> Path:
    """``RUN_DIR/eval/cache/<region>/<warm start>-<checkpoint or naive>-<key hash>.json``."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    folder = run_dir / EVAL_DIR / CACHE_DIR / safe_name(str(key["region"]))
    return folder / f"{key['warm_start']}-{safe_name(name)}-{digest}.json"


def read_cache(path: Path, key: Mapping[str, Any]) -> dict[str, Any] | None:
    """The cached entry at ``path`` if it exists, parses and was made with exactly ``key``."""
    try:
        entry = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(entry, dict) or entry.get("key") != json.loads(json.dumps(key)):
        return None
    return entry


def write_cache(path: Path, key: Mapping[str, Any], result: GridResult, extra: Mapping[str, Any]) -> None:
    """Store a grid result atomically; a run directory that cannot be written only loses the cache."""
    entry = {"key": key, **extra, "record": grid_record(result)}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(entry))
        os.replace(tmp, path)
    except OSError as exc:
        log_line(f"warning: cannot write the evaluation cache {path}: {exc.strerror or exc}")


def result_from_record(loaded: LoadedConfig, record: Mapping[str, Any]) -> GridResult:
    """Rebuild a GridResult (without solutions) from its JSON record."""
    names = tuple(loaded.system.state_names)
    points = record["points"]
    region = loaded.regions[record["region"]]
    return GridResult(
        config_path=str(record["config"]),
        system=str(record["system"]),
        cost_name=str(record["cost"]),
        region=str(record["region"]),
        warm_start=str(record["warm_start"]),
        axes=tuple(record["axes"]),
        axis_values=region.axis_values(float(record["mesh"])),
        mesh=float(record["mesh"]),
        fix={str(k): float(v) for k, v in record["fix"].items()},
        state_names=names,
        t0=float(record["t0"]),
        horizon=int(record["horizon"]),
        workers=int(record["workers"]),
        initial_states=np.array([[float(p["state"][n]) for n in names] for p in points]).reshape(
            -1, len(names)
        ),
        costs=np.array([math.nan if p["cost"] is None else float(p["cost"]) for p in points]),
        successes=np.array([bool(p["success"]) for p in points], dtype=bool),
        statuses=[str(p["status"]) for p in points],
        iterations=np.array([int(p["iterations"]) for p in points], dtype=int),
        times=np.array([float(p["time_s"]) for p in points]),
        wall_time=float(record["wall_time_s"]),
        summary=dict(record["summary"]),
        cost=loaded.cost,
    )


# --------------------------------------------------------------------------------------------------
# Grids with the naive and the policy warm start


@dataclass
class PolicyGrid:
    """A policy-warm-started grid with the pure rollouts' costs (and trajectories when just solved)."""

    result: GridResult
    rollout_costs: np.ndarray
    rollout_states: np.ndarray | None
    cached: bool


def naive_grid(
    loaded: LoadedConfig,
    run_dir: Path,
    region: str,
    mesh: float | None,
    fix: Mapping[str, float],
    pool: LazyPool,
    use_cache: bool = True,
) -> tuple[GridResult, bool]:
    """The naive-warm-start grid of a run (cached once per run); returns (result, from cache)."""
    key = cache_key(loaded, region, mesh, fix, "naive")
    path = cache_path(run_dir, key, "naive")
    entry = read_cache(path, key) if use_cache else None
    if entry is not None:
        return result_from_record(loaded, entry["record"]), True
    result = evaluate_grid(loaded, region, None, mesh, fix, pool.workers, "naive", pool.progress, pool.get())
    write_cache(path, key, result, {"checkpoint": None})
    return result, False


def policy_grid(
    loaded: LoadedConfig,
    run_dir: Path,
    checkpoint: PolicyCheckpoint,
    region: str,
    mesh: float | None,
    fix: Mapping[str, float],
    pool: LazyPool,
    use_cache: bool = True,
) -> PolicyGrid:
    """The grid warm-started by the checkpoint's actor; ``use_cache=False`` always solves (and stores)."""
    key = cache_key(loaded, region, mesh, fix, "policy", checkpoint.digest)
    path = cache_path(run_dir, key, checkpoint.name)
    entry = read_cache(path, key) if use_cache else None
    if entry is not None:
        costs = np.array([math.nan if c is None else float(c) for c in entry["rollout_costs"]])
        return PolicyGrid(result_from_record(loaded, entry["record"]), costs, None, True)
    spec = loaded.regions[region]
    horizon = region_horizon(loaded, spec.t0)
    t0_step = loaded.system.horizon - horizon
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    warm = PolicyWarmStart(checkpoint.actor, problem, t0_step, horizon)
    result = evaluate_grid(loaded, region, warm, mesh, fix, pool.workers, "policy", pool.progress, pool.get())
    costs = warm.costs()
    extra = {"checkpoint": checkpoint.info(), "rollout_costs": [_finite(c) for c in costs]}
    write_cache(path, key, result, extra)
    return PolicyGrid(result, costs, warm.states, False)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def outcome_of(
    naive_cost: float, naive_ok: bool, policy_cost: float, policy_ok: bool, rtol: float = IMPROVEMENT_RTOL
) -> str:
    """improved, worse, same (equal up to ``rtol``), policy failed, naive failed or both failed."""
    naive_ok = bool(naive_ok and math.isfinite(naive_cost))
    policy_ok = bool(policy_ok and math.isfinite(policy_cost))
    if not (naive_ok or policy_ok):
        return "both failed"
    if not policy_ok:
        return "policy failed"
    if not naive_ok:
        return "naive failed"
    tol = rtol * max(1.0, abs(naive_cost))
    diff = policy_cost - naive_cost
    return "improved" if diff < -tol else "worse" if diff > tol else "same"


def point_outcomes(naive: GridResult, policy: GridResult, rtol: float = IMPROVEMENT_RTOL) -> list[str]:
    """:func:`outcome_of` for every grid point."""
    if naive.costs.shape != policy.costs.shape or not np.allclose(
        naive.initial_states, policy.initial_states, rtol=0, atol=1e-12
    ):
        raise InternalFailure("the naive and the policy grids do not have the same initial states")
    return [
        outcome_of(float(c_n), bool(ok_n), float(c_p), bool(ok_p), rtol)
        for c_n, ok_n, c_p, ok_p in zip(
            naive.costs, naive.successes, policy.costs, policy.successes, strict=True
        )
    ]


def improvement(naive: GridResult, policy: GridResult, rtol: float = IMPROVEMENT_RTOL) -> dict[str, Any]:
    """How many points got a lower cost with the policy, and the mean difference policy − naive."""
    outcomes = point_outcomes(naive, policy, rtol)
    compared = np.array([o in ("improved", "worse", "same") for o in outcomes])
    diff = (policy.costs - naive.costs)[compared]
    counts = {k: outcomes.count(k) for k in ("improved", "worse", "same")}
    return {
        "points": len(outcomes),
        "compared": int(compared.sum()),
        **counts,
        "policy_failures": outcomes.count("policy failed") + outcomes.count("both failed"),
        "naive_failures": outcomes.count("naive failed") + outcomes.count("both failed"),
        "mean_difference": float(diff.mean()) if diff.size else None,
        "median_difference": float(np.median(diff)) if diff.size else None,
        "rtol": rtol,
    }


# --------------------------------------------------------------------------------------------------
# One checkpoint: grid-eval RUN_DIR


@dataclass
class RunGridOutcome:
    """What ``grid-eval RUN_DIR`` computed and wrote."""

    run_dir: Path
    region: str
    warm_start: str
    checkpoint: PolicyCheckpoint | None
    naive: GridResult | None
    naive_cached: bool
    policy: PolicyGrid | None
    improvement: dict[str, Any] | None
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """The JSON summary (also written as summary.json)."""
        main = self.policy.result if self.policy is not None else self.naive
        assert main is not None
        rollout = None
        if self.policy is not None:
            finite = self.policy.rollout_costs[np.isfinite(self.policy.rollout_costs)]
            rollout = {
                "mean": float(finite.mean()) if finite.size else None,
                "diverged": int((~np.isfinite(self.policy.rollout_costs)).sum()),
            }
        return {
            "run": str(self.run_dir),
            "system": main.system,
            "region": self.region,
            "warm_start": self.warm_start,
            "checkpoint": None if self.checkpoint is None else self.checkpoint.info(),
            "axes": list(main.axes),
            "shape": [len(v) for v in main.axis_values],
            "mesh": main.mesh,
            "fix": main.fix,
            "t0": main.t0,
            "horizon": main.horizon,
            "workers": main.workers,
            "naive": None if self.naive is None else self.naive.summary,
            "naive_cached": self.naive_cached,
            "policy": None if self.policy is None else self.policy.result.summary,
            "rollout": rollout,
            "improvement": self.improvement,
            "files": {k: str(v) for k, v in self.files.items()},
        }


def variant_tag(mesh: float | None, fix: Mapping[str, float]) -> str:
    """'' for the region's own grid, else e.g. ``_mesh5_vx0.5`` (keeps output names apart)."""
    parts = [] if mesh is None else [f"mesh{mesh:g}"]
    parts += [f"{safe_name(k)}{fix[k]:g}" for k in sorted(fix)]
    return "".join(f"_{p}" for p in parts)


def resolve_workers(loaded: LoadedConfig, workers: int | None) -> int:
    count = int(loaded.data["executor"]["workers"]) if workers is None else int(workers)
    if count < 1:
        raise UserInputError(f"--workers: must be >= 1, got {count}")
    return count


def _check_warm_start(warm_start: str) -> None:
    if warm_start not in WARM_STARTS:
        raise UserInputError(f"--warm-start: must be one of {', '.join(WARM_STARTS)}, got {warm_start!r}")


def make_dir(path: Path, option: str = "--out") -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserInputError(
            f"{option} {path}: cannot create the directory ({exc.strerror or exc})"
        ) from None
    return path


def rollout_point_indices(count: int, wanted: int) -> list[int]:
    """``wanted`` grid indices spread evenly over ``count`` points (first and last included)."""
    if wanted <= 0 or count == 0:
        return []
    return sorted({round(float(v)) for v in np.linspace(0, count - 1, min(wanted, count))})


def write_comparison_csv(path: Path, naive: GridResult, policy: PolicyGrid) -> Path:
    """Per point: state, naive and policy costs, their difference, the outcome and the rollout cost."""
    outcomes = point_outcomes(naive, policy.result)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "index",
                *naive.state_names,
                "naive_cost",
                "naive_success",
                "policy_cost",
                "policy_success",
                "difference",
                "outcome",
                "improved",
                "rollout_cost",
            ]
        )
        for i in range(naive.points):
            diff = policy.result.costs[i] - naive.costs[i]
            writer.writerow(
                [
                    i,
                    *(repr(float(v)) for v in naive.initial_states[i]),
                    repr(float(naive.costs[i])),
                    int(naive.successes[i]),
                    repr(float(policy.result.costs[i])),
                    int(policy.result.successes[i]),
                    repr(float(diff)),
                    outcomes[i],
                    int(outcomes[i] == "improved"),
                    repr(float(policy.rollout_costs[i])),
                ]
            )
    return path


def grid_eval_run(
    run_dir: str | Path,
    region: str = "hard",
    warm_start: str = "policy",
    checkpoint: int | str | None = "latest",
    mesh: float | None = None,
    fix: Mapping[str, float] | None = None,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
) -> RunGridOutcome:
    """Evaluate one checkpoint of a run on a region; writes under ``RUN_DIR/eval/<checkpoint>/<region>/``.

    ``policy`` solves from the actor's rollouts, ``naive`` from x_init with zero controls (cached per
    run), ``both`` does both and counts per point where the policy found a lower cost.
    """
    from cacto_cli.evaluation.figures import plot_difference, plot_rollouts
    from cacto_cli.export.core import select_checkpoint

    _check_warm_start(warm_start)
    single_threaded_torch()
    run = Path(run_dir)
    loaded = open_run(run)
    check_region(loaded, region)
    fixed = dict(fix or {})
    count = resolve_workers(loaded, workers)
    chosen: PolicyCheckpoint | None = None
    if warm_start != "naive":
        require_checkpoints(run)
        chosen = read_policy(select_checkpoint(run, checkpoint), loaded)
    tag = variant_tag(mesh, fixed)
    default_out = run / EVAL_DIR / ("naive" if chosen is None else chosen.name) / f"{safe_name(region)}{tag}"
    out = Path(out_dir) if out_dir is not None else default_out
    naive: GridResult | None = None
    naive_cached = False
    policy: PolicyGrid | None = None
    with LazyPool(loaded.data, count, progress) as pool:
        if warm_start in ("naive", "both"):
            naive, naive_cached = naive_grid(loaded, run, region, mesh, fixed, pool)
        if chosen is not None:
            policy = policy_grid(loaded, run, chosen, region, mesh, fixed, pool, use_cache=False)
    gain = improvement(naive, policy.result) if naive is not None and policy is not None else None
    outcome = RunGridOutcome(
        run, region, warm_start, chosen, naive, naive_cached, policy, gain, make_dir(out)
    )
    if naive is not None:
        for kind, path in write_grid_outputs(naive, out, "grid_naive").items():
            outcome.files[f"naive_{kind}"] = path
    if policy is not None:
        for kind, path in write_grid_outputs(policy.result, out, "grid_policy").items():
            outcome.files[f"policy_{kind}"] = path
        picks = rollout_point_indices(policy.result.points, int(loaded.data["evaluation"]["rollout_points"]))
        if picks and policy.rollout_states is not None and policy.result.solutions is not None:
            items = [
                (
                    policy.result.initial_states[i],
                    policy.rollout_states[i],
                    policy.result.solutions[i][0],
                    float(policy.rollout_costs[i]),
                    float(policy.result.costs[i]),
                )
                for i in picks
            ]
            title = f"{loaded.system.name} / {region}: policy rollouts and TO from them ({chosen.name})"
            outcome.files["trajectories_png"] = plot_rollouts(loaded, items, out / "trajectories.png", title)
    if naive is not None and policy is not None:
        outcome.files["comparison_csv"] = write_comparison_csv(out / "comparison.csv", naive, policy)
        outcomes = point_outcomes(naive, policy.result)
        outcome.files["difference_png"] = plot_difference(
            naive, policy.result, outcomes, out / "difference.png"
        )
    outcome.files["summary_json"] = out / "summary.json"
    (out / "summary.json").write_text(json.dumps(outcome.record(), indent=2))
    return outcome
