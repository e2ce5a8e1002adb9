"""The CACTO-SL training loop (SPEC §5): TO phase, replay buffer, critic, actor, target.

One iteration reads top to bottom in :meth:`Trainer.run_iteration`, and one network update in
:func:`update_step`. Everything that defines where a run stands (networks, optimizers, buffer,
random generators, counters, the position inside the current iteration) is in the checkpoint, so a
resumed run continues exactly where the interrupted one stopped.
"""

from __future__ import annotations

import copy
import math
import os
import random
import signal
import time
from collections.abc import Sequence
from dataclasses import asdict, astuple, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cacto_cli.errors import InternalFailure, Terminated, UserInputError
from cacto_cli.files import crash_point, fsync_dir
from cacto_cli.learning.biased_sampling import (
    BiasedDraw,
    disagreement_scores,
    draw_biased_states,
    value_gradient_scores,
)
from cacto_cli.learning.checkpoint import load_checkpoint, save_checkpoint
from cacto_cli.learning.compiled_update import CompilationFailed, CompiledUpdate, compile_decision
from cacto_cli.learning.lr_schedule import learning_rate, lr_factor, set_learning_rate
from cacto_cli.learning.metrics import MetricsLog
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.phase_checks import check_phase_stored
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.retention import apply_retention
from cacto_cli.learning.rollout import policy_rollout
from cacto_cli.learning.targets import critic_loss, soft_update, transition_records
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir
from cacto_cli.storage import capture_rng_states, file_digest, restore_rng_states
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor import Executor, make_executor
from cacto_cli.to.runner import OCPTask, PhaseInterrupted, WorkersLost


@dataclass
class Counters:
    """Where a run stands; saved in every checkpoint."""

    iteration: int = 0  # index of the iteration in progress
    to_done: int = 0  # 1 once the TO phase of that iteration has filled the buffer
    updates_in_iteration: int = 0
    updates: int = 0
    to_episodes: int = 0
    to_failures: int = 0
    buffer_total_added: int = 0
    to_fallbacks: int = 0  # TO problems solved again from the naive warm start
    to_timeouts: int = 0
    to_diverged_warm_starts: int = 0


@dataclass
class UpdateStats:
    """Losses of one update."""

    value_loss: float
    gradient_loss: float
    actor_loss: float


def select_device(name: str) -> torch.device:
    """cpu | cuda | auto (cuda when available)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserInputError("training.device: cuda requested but no CUDA device is available")
    return torch.device(name)


def updates_for_iteration(schedule: Sequence[int], iteration: int) -> int:
    """K_i: the schedule's entry for the iteration; its last value repeats once it runs out."""
    return int(schedule[min(iteration, len(schedule) - 1)])


def make_optimizer(network: torch.nn.Module, lr: float) -> torch.optim.Adam:
    """Adam over a network's parameters (the fused kernel: one pass over all tensors per step)."""
    return torch.optim.Adam(network.parameters(), lr=lr, fused=True)


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, NumPy and torch; return the generator that draws initial states and batches."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def actor_regularization(actor: Actor, l1: float, l2: float) -> torch.Tensor:
    """L1 and L2 penalties on every weight and bias of the actor: l1·Σ|θ| + l2·Σθ²."""
    total = torch.zeros((), device=next(actor.parameters()).device)
    for parameter in actor.parameters():
        total = total + l1 * parameter.abs().sum() + l2 * (parameter * parameter).sum()
    return total


def add_regularization_gradient(actor: Actor, l1: float, l2: float) -> None:
    """Add ∂/∂θ of :func:`actor_regularization` (l1·sign θ + 2·l2·θ) to the actor's gradients.

    Adding the closed-form gradient in place saves building and differentiating the penalty graph
    over every parameter at each update; the result is the same gradient.
    """
    with torch.no_grad():
        for parameter in actor.parameters():
            grad = parameter.grad
            assert grad is not None, "the actor's gradients are set before the regularization"
            if l1:
                grad.add_(torch.sign(parameter), alpha=l1)
            if l2:
                grad.add_(parameter, alpha=2.0 * l2)


def actor_q_values(
    actor: Actor, critic: Critic, problem: OptimalControlProblem, states: torch.Tensor
) -> torch.Tensor:
    """Q(x̃, π(x̃)) = l(x, a) + V(f(x, a), t + dt) for a batch, differentiable w.r.t. the actor.

    The dynamics and the running cost are CasADi functions evaluated in numpy; their values and
    their exact Jacobians ∂f/∂u and ∂l/∂u enter the graph as a first-order expansion around the
    current action, which has the same value and the same gradient w.r.t. the action.
    """
    n = problem.n
    actions = actor(states)
    fixed = actions.detach()
    x = states[:, :n].detach().double().cpu().numpy()
    x_next, cost, jac_u, cost_u = problem.actor_batch(x, fixed.double().cpu().numpy())
    like = {"dtype": actions.dtype, "device": actions.device}
    delta = actions - fixed
    x_next_t = torch.as_tensor(x_next, **like) + torch.einsum(
        "bnm,bm->bn", torch.as_tensor(jac_u, **like), delta
    )
    cost_t = torch.as_tensor(cost, **like) + (torch.as_tensor(cost_u, **like) * delta).sum(dim=1)
    t_next = states[:, n:] + problem.system.dt
    return cost_t + critic(torch.cat([x_next_t, t_next], dim=1))


def update_step(
    batch: dict[str, torch.Tensor],
    weights: torch.Tensor | None,
    actor: Actor,
    critic: Critic,
    target_critic: Critic,
    actor_optimizer: torch.optim.Optimizer,
    critic_optimizer: torch.optim.Optimizer,
    problem: OptimalControlProblem,
    *,
    k_s: float,
    tau: float,
    reg_l1: float = 0.0,
    reg_l2: float = 0.0,
) -> tuple[UpdateStats, torch.Tensor]:
    """One CACTO-SL update: critic (TD target + ``k_s`` × Sobolev term), actor (min Q, with L1/L2
    regularization ``reg_l1``, ``reg_l2``), soft target update with rate ``tau``."""
    # Critic: fit the TD(L) target of the target critic and, with k_s > 0, the TO value gradient.
    loss = critic_loss(critic, target_critic, batch, float(k_s), weights)
    critic_optimizer.zero_grad(set_to_none=True)
    loss.total.backward()
    critic_optimizer.step()

    # Actor: minimize Q through the dynamics; terminal nodes have no action to improve.
    non_terminal = (~batch["terminal"]).to(batch["state"].dtype)
    q_values = actor_q_values(actor, critic, problem, batch["state"])
    q_loss = (q_values * non_terminal).sum() / non_terminal.sum().clamp(min=1.0)
    # Gradients only w.r.t. the actor's weights: the critic's parameter gradients are never needed.
    grads = torch.autograd.grad(q_loss, list(actor.parameters()))
    for parameter, grad in zip(actor.parameters(), grads, strict=True):
        parameter.grad = grad
    add_regularization_gradient(actor, reg_l1, reg_l2)
    actor_optimizer.step()

    # Target critic follows slowly.
    soft_update(target_critic, critic, float(tau))
    stats = UpdateStats(
        float(loss.value_loss.detach()), float(loss.gradient_loss.detach()), float(q_loss.detach())
    )
    return stats, loss.td_errors


class StopRequested(Exception):
    """Raised inside the loop after Ctrl-C / SIGTERM, once the state is consistent."""


class Trainer:
    """A training run bound to a run directory (``seed``: the run's ``training.seed`` by default)."""

    def __init__(self, run: RunDir, reporter: Reporter, seed: int | None = None) -> None:
        self.run = run
        self.loaded = loaded = run.loaded
        self.reporter = reporter
        self.settings = run.settings.training
        self.to_settings = run.settings.to
        self.problem = OptimalControlProblem(loaded.system, loaded.cost)
        self.device = select_device(self.settings.device)
        self.config_hash = run.config_hash
        self.rng = seed_everything(self.settings.seed if seed is None else seed)
        system = loaded.system
        horizon_time = system.horizon * system.dt
        nets = run.settings.networks
        angles = system.angle_indices if nets.embed_angles else ()
        self.critic = Critic(
            system.n,
            system.state_scale,
            horizon_time,
            kind=nets.critic_type,
            hidden=nets.critic_hidden,
            omega0=nets.omega0,
            angle_indices=angles,
        ).to(self.device)
        self.target_critic = copy.deepcopy(self.critic)
        self.actor = Actor(
            system.n,
            system.m,
            system.state_scale,
            horizon_time,
            hidden=nets.actor_hidden,
            output_bound=system.control_max if nets.actor_output == "tanh" else None,
            angle_indices=angles,
        ).to(self.device)
        self.critic_optimizer = make_optimizer(self.critic, self.settings.lr_critic)
        self.actor_optimizer = make_optimizer(self.actor, self.settings.lr_actor)
        self.buffer = ReplayBuffer(
            self.settings.buffer_size,
            system.n,
            prioritized=self.settings.prioritized,
            alpha=self.settings.prioritized_alpha,
            beta=self.settings.prioritized_beta,
            epsilon=self.settings.prioritized_epsilon,
        )
        self.compiled_update = self.build_compiled_update()
        self.counters = Counters()
        self.schedule_learning_rates()
        self.metrics = MetricsLog(run.metrics_path)
        self.stop_signal: int | None = None
        self.block: list[UpdateStats] = []
        self.pending_row: dict[str, Any] = {}  # the current iteration's TO-phase fields, for its row

    def build_compiled_update(self) -> CompiledUpdate | None:
        """The compiled network update when ``training.compile`` asks for it (None: eager)."""
        use, line = compile_decision(self.settings.compile, self.device)
        if line:
            self.reporter.line(line)
        if not use:
            return None
        dynamics = self.problem.torch_function("dynamics")
        running_cost = self.problem.torch_function("running_cost")
        if dynamics is None or running_cost is None:
            self.reporter.line("training.compile: the eager update runs (see the note above)")
            return None
        return CompiledUpdate(
            self.actor,
            self.critic,
            self.target_critic,
            self.actor_optimizer,
            self.critic_optimizer,
            dynamics,
            running_cost,
            self.loaded.system.dt,
            k_s=self.settings.k_s,
            tau=self.settings.tau,
            reg_l1=self.settings.reg_l1,
            reg_l2=self.settings.reg_l2,
            notice=self.reporter.line,
        )

    def schedule_learning_rates(self) -> None:
        """Give both optimizers the learning rates of the next update, lr(updates done)
        (``training.lr_schedule``); a constant schedule leaves them as they are."""
        settings = self.settings
        if settings.lr_schedule == "constant":
            return
        factor = lr_factor(
            settings.lr_schedule, self.counters.updates, settings.max_updates, settings.lr_final
        )
        set_learning_rate(self.critic_optimizer, settings.lr_critic * factor)
        set_learning_rate(self.actor_optimizer, settings.lr_actor * factor)

    def learning_rates(self) -> dict[str, float]:
        """The learning rates the optimizers hold, for the metrics (none with a constant schedule)."""
        if self.settings.lr_schedule == "constant":
            return {}
        return {
            "lr_critic": learning_rate(self.critic_optimizer),
            "lr_actor": learning_rate(self.actor_optimizer),
        }

    def network_update(
        self, batch: dict[str, torch.Tensor], weights: torch.Tensor | None
    ) -> tuple[UpdateStats, torch.Tensor]:
        """One update, compiled or eager (:func:`update_step`, the reference)."""
        if self.compiled_update is None:
            return update_step(
                batch,
                weights,
                self.actor,
                self.critic,
                self.target_critic,
                self.actor_optimizer,
                self.critic_optimizer,
                self.problem,
                k_s=self.settings.k_s,
                tau=self.settings.tau,
                reg_l1=self.settings.reg_l1,
                reg_l2=self.settings.reg_l2,
            )
        try:
            losses, td_errors = self.compiled_update(batch, weights)
        except CompilationFailed as exc:
            self.reporter.line(f"training.compile: compilation failed ({exc}); the eager update runs")
            self.compiled_update = None
            return self.network_update(batch, weights)
        return UpdateStats(*losses), td_errors

    # -- persistence -----------------------------------------------------------------------------
    def save(self) -> Path:
        """Write the buffer and the checkpoint for the current number of updates, crash-consistently.

        The buffer goes to ``buffer.next.h5`` first, then the checkpoint (which records the buffer
        file's SHA-256), then the buffer file is renamed to ``buffer.h5``. Each write is atomic, and
        a kill between them leaves a state :meth:`restore` settles: a ``buffer.next.h5`` that the
        latest checkpoint names is completed, any other is dropped.
        """
        crash_point("buffer")
        next_path = self.run.next_buffer_path
        self.buffer.save(next_path)
        digest = file_digest(next_path)
        self.counters.buffer_total_added = self.buffer.total_added
        crash_point("between")
        path = self.run.checkpoint_path(self.counters.updates)
        save_checkpoint(
            path,
            actor=self.actor,
            critic=self.critic,
            target_critic=self.target_critic,
            actor_optimizer=self.actor_optimizer,
            critic_optimizer=self.critic_optimizer,
            rng_states=capture_rng_states(self.rng),
            counters=asdict(self.counters),
            config_hash=self.config_hash,
            metadata={
                "system": self.loaded.system.name,
                "cost": self.loaded.cost.name,
                "state_names": list(self.loaded.system.state_names),
                "control_names": list(self.loaded.system.control_names),
                "dt": self.loaded.system.dt,
                "horizon": self.loaded.system.horizon,
            },
            buffer_digest=digest,
            pending_row=self.pending_row,
            pending_losses=np.array([astuple(stats) for stats in self.block], dtype=np.float64).reshape(
                -1, 3
            ),
        )
        crash_point("rename")
        os.replace(next_path, self.run.buffer_path)
        fsync_dir(self.run.path)
        crash_point("saved")
        apply_retention(self.run.path, self.settings.keep_checkpoints)
        return path

    def settle_buffer(self, expected: str) -> None:
        """Finish or undo a save that a kill interrupted: keep the buffer file the checkpoint names."""
        next_path, path = self.run.next_buffer_path, self.run.buffer_path
        if next_path.is_file():
            if expected and file_digest(next_path) == expected:
                os.replace(next_path, path)  # killed after the checkpoint, before the rename
                fsync_dir(self.run.path)
            else:
                next_path.unlink()  # killed before its checkpoint was written
        if expected and path.is_file() and file_digest(path) != expected:
            raise UserInputError(
                f"{path}: does not match the latest checkpoint (its SHA-256 differs from the one "
                "the checkpoint recorded); the file was changed or damaged"
            )

    def restore(self) -> Path:
        """Load the latest checkpoint and buffer of the run directory."""
        path = self.run.latest_checkpoint()
        if path is None:
            raise UserInputError(f"{self.run.path}: no checkpoint to resume from (checkpoints/ is empty)")
        checkpoint = load_checkpoint(path)
        if not self.run.accepts_hash(checkpoint.config_hash):
            raise UserInputError(f"{path}: written for a different configuration than {self.run.config_path}")
        self.actor.load_state_dict(checkpoint.actor.state_dict())
        self.critic.load_state_dict(checkpoint.critic.state_dict())
        self.target_critic.load_state_dict(checkpoint.target_critic.state_dict())
        checkpoint.restore_optimizers(self.actor_optimizer, self.critic_optimizer)
        known = set(asdict(Counters()))
        self.counters = Counters(**{k: v for k, v in checkpoint.counters.items() if k in known})
        self.schedule_learning_rates()  # from the counter: max_updates may have changed on resume
        self.settle_buffer(checkpoint.buffer_digest)
        buffer = ReplayBuffer.load(self.run.buffer_path)
        if buffer.total_added != self.counters.buffer_total_added:
            raise UserInputError(
                f"{self.run.buffer_path}: holds {buffer.total_added} records but {path} expects "
                f"{self.counters.buffer_total_added}; the buffer was written after that checkpoint"
            )
        self.buffer = buffer
        self.pending_row = dict(checkpoint.pending_row)
        losses = checkpoint.pending_losses
        self.block = [] if losses is None else [UpdateStats(*map(float, row)) for row in losses]
        restore_rng_states(checkpoint.rng_states, self.rng)
        self.metrics.truncate_after(self.counters.updates, self.counters.to_episodes)
        return path

    # -- one iteration ---------------------------------------------------------------------------
    def sample_problems(self) -> tuple[np.ndarray, np.ndarray]:
        """Initial states uniform in the box; start steps uniform on {1, …, T−1}, or 0 for a fraction.

        With uniform start steps a node at time t is stored only by episodes that started before
        it, so the buffer's density of times grows like t and the first second of the horizon
        (where every evaluation rollout starts) holds about 1 % of the nodes. Starting a fraction
        ``full_horizon_fraction`` of the episodes at t = 0 covers it.
        """
        system = self.loaded.system
        count = self.settings.e_update
        x_init = self.rng.uniform(system.sampling_low, system.sampling_high, size=(count, system.n))
        t0_steps = self.rng.integers(1, system.horizon, size=count)
        fraction = self.settings.full_horizon_fraction
        if fraction > 0:  # no extra draw at 0, which is exactly the reference's sampling
            t0_steps[self.rng.random(count) < fraction] = 0
        return x_init, t0_steps

    def bias_initial_states(self, x_init: np.ndarray, t0_steps: np.ndarray) -> BiasedDraw:
        """The phase's states with the share ``biased_sampling`` chosen by score (its module's
        docstring); drawn after :meth:`sample_problems`, so nothing else moves."""
        system = self.loaded.system
        if self.settings.biased_score == "disagreement":
            score = disagreement_scores(self.actor, self.critic, self.problem, system.horizon)
        else:
            score = value_gradient_scores(self.critic, self.problem)
        return draw_biased_states(
            self.rng,
            x_init,
            t0_steps,
            np.asarray(system.sampling_low, dtype=float),
            np.asarray(system.sampling_high, dtype=float),
            self.settings.biased_sampling,
            self.settings.biased_candidates,
            score,
        )

    def run_to_phase(self, pool: Executor) -> dict[str, Any]:
        """TO phase: warm starts, solves (failed warm starts solved again from the naive one; with
        ``compare_naive`` a share of all of them, keeping the cheaper), value gradients, buffer
        records. A stop request ends the phase at once and leaves the run as it was before the phase
        (its initial states are drawn again on resume)."""
        system = self.loaded.system
        started = time.perf_counter()
        rng_before = copy.deepcopy(self.rng.bit_generator.state)
        x_init, t0_steps = self.sample_problems()
        horizons = system.horizon - t0_steps
        label = f"TO phase {self.counters.iteration + 1}"
        biased: dict[str, Any] = {}
        warm: Sequence[tuple[np.ndarray | None, np.ndarray | None]]
        if self.counters.iteration == 0:
            warm = [(None, None)] * len(x_init)
        else:
            if self.settings.biased_sampling > 0:  # no draw at 0: the runs made before the setting
                draw = self.bias_initial_states(x_init, t0_steps)
                x_init = draw.x_init
                biased = draw.metrics()
                self.reporter.line(draw.line(label))
            warm = policy_rollout(self.actor, self.problem, x_init, t0_steps, horizons)
        rollout_time = time.perf_counter() - started - float(biased.get("seconds_biased_sampling", 0.0))
        tasks = [
            OCPTask(x_init=x, horizon=int(h), warm_states=ws, warm_controls=wc, t0_step=int(t0))
            for x, h, t0, (ws, wc) in zip(x_init, horizons, t0_steps, warm, strict=True)
        ]
        solve_started = time.perf_counter()
        challenge: dict[str, Any] = {}
        try:
            results = pool.solve_all(
                tasks,
                value_gradients=True,
                label=label,
                fallback=self.to_settings.fallback == "naive",
                should_stop=lambda: self.stop_signal is not None,
            )
            phase = pool.last_phase
            if self.counters.iteration > 0 and self.settings.compare_naive > 0:
                results, challenge = self.challenge_with_naive(pool, tasks, results, label)
        except PhaseInterrupted:
            self.rng.bit_generator.state = rng_before
            raise StopRequested from None
        except WorkersLost:
            self.rng.bit_generator.state = rng_before  # the phase is redone on resume
            raise
        solve_time = time.perf_counter() - solve_started
        records = []
        costs = []
        failures = 0
        for task, result in zip(tasks, results, strict=True):
            if not result.success or result.value_gradient is None:
                failures += 1
                continue
            costs.append(result.total_cost)
            records.append(
                transition_records(
                    result.states,
                    result.node_costs[:-1],
                    float(result.node_costs[-1]),
                    result.value_gradient,
                    task.t0_step,
                    system.dt,
                    self.settings.td_steps,
                    monte_carlo=self.settings.monte_carlo,
                )
            )
        if records:
            self.buffer.add({key: np.concatenate([r[key] for r in records]) for key in records[0]})
        check_phase_stored(results, len(self.buffer), label, self.reporter.line)  # stops on an empty buffer
        self.counters.to_episodes += len(tasks)
        self.counters.to_failures += failures
        self.counters.to_fallbacks += phase.fallbacks
        self.counters.to_timeouts += phase.timeouts
        self.counters.to_diverged_warm_starts += phase.diverged_warm_starts
        self.counters.to_done = 1
        vx_time = float(sum(r.value_gradient_time for r in results))
        return {
            "to_failures_iteration": failures,
            "to_fallbacks": phase.fallbacks,
            "to_timeouts": phase.timeouts,
            "to_diverged_warm_starts": phase.diverged_warm_starts,
            "mean_to_cost": float(np.mean(costs)) if costs else math.nan,
            "seconds_rollout": rollout_time,
            "seconds_to": solve_time,
            "seconds_value_gradient_workers": vx_time,
            **biased,
            **challenge,
        }

    def challenge_with_naive(
        self, pool: Executor, tasks: Sequence[OCPTask], results: list[SolveResult], label: str
    ) -> tuple[list[SolveResult], dict[str, Any]]:
        """Solve a share of the policy-warm-started problems again from the naive warm start and keep,
        per problem, the solved result of lower cost.

        A policy that steers into a poor local minimum (through an obstacle, say) warm-starts TO into
        that same minimum, and the buffer then teaches the critic and the actor the poor solution; the
        naive warm start is the independent second opinion. The problems are spread evenly over the
        phase (no random draw, so the sampler's sequence is that of a run without the setting).
        """
        share = self.settings.compare_naive
        chosen = [
            i
            for i, result in enumerate(results)
            if math.floor((i + 1) * share) > math.floor(i * share) and not result.fallback
        ]
        started = time.perf_counter()
        naive = pool.solve_all(
            [tasks[i].naive() for i in chosen],
            value_gradients=True,
            label=f"{label}, naive challenger",
            fallback=False,
            should_stop=lambda: self.stop_signal is not None,
        )
        self.counters.to_timeouts += pool.last_phase.timeouts
        kept = list(results)
        better = 0
        gains = []
        for i, challenger in zip(chosen, naive, strict=True):
            if not challenger.success or challenger.value_gradient is None:
                continue
            first = results[i]
            if first.success and first.value_gradient is not None:
                if challenger.total_cost >= first.total_cost:
                    continue
                gains.append(first.total_cost - challenger.total_cost)
            better += 1
            kept[i] = challenger
        mean_gain = float(np.mean(gains)) if gains else 0.0
        self.reporter.line(
            f"{label}: naive challenger solved {sum(r.success for r in naive)} of {len(chosen)}, "
            f"{better} of lower cost than the policy's warm start kept"
            + (f" (mean gain {mean_gain:.4g})" if gains else "")
        )
        return kept, {
            "naive_challenged": len(chosen),
            "naive_better": better,
            "naive_mean_gain": mean_gain,
            "seconds_naive_challenger": time.perf_counter() - started,
        }

    def run_updates(self, count: int) -> float:
        """The update phase of the current iteration, from wherever it stopped, to ``count`` updates."""
        started = time.perf_counter()
        batch_size = self.settings.batch_size
        checkpoint_every = self.settings.checkpoint_every
        remaining = count - self.counters.updates_in_iteration
        with self.reporter.updates(f"updates {self.counters.iteration + 1}", remaining) as advance:
            while self.counters.updates_in_iteration < count:
                if self.stop_signal is not None:
                    raise StopRequested
                sample, indices, weights = self.buffer.sample(batch_size, self.rng)
                batch = {k: torch.as_tensor(v, device=self.device) for k, v in sample.items()}
                batch = {k: (v.float() if v.is_floating_point() else v) for k, v in batch.items()}
                w = (
                    torch.as_tensor(weights, dtype=torch.float32, device=self.device)
                    if self.buffer.prioritized
                    else None
                )
                stats, td_errors = self.network_update(batch, w)
                if not all(math.isfinite(v) for v in asdict(stats).values()):
                    last = self.run.latest_checkpoint()  # none yet: a new run's directory is removed
                    where = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
                    raise InternalFailure(
                        f"non-finite loss at update {self.counters.updates + 1} ({asdict(stats)}); {where}"
                    )
                if self.buffer.prioritized:
                    self.buffer.update_priorities(indices, td_errors.cpu().numpy())
                self.block.append(stats)
                self.counters.updates += 1
                self.counters.updates_in_iteration += 1
                self.schedule_learning_rates()
                advance(1)
                if (
                    self.counters.updates % checkpoint_every == 0
                    and self.counters.updates_in_iteration < count
                ):
                    self.save()
        return time.perf_counter() - started

    def summary_of_block(self) -> dict[str, float]:
        """Mean losses since the last summary."""
        if not self.block:
            return {"critic_value_loss": math.nan, "critic_gradient_loss": math.nan, "actor_loss": math.nan}
        out = {
            "critic_value_loss": float(np.mean([s.value_loss for s in self.block])),
            "critic_gradient_loss": float(np.mean([s.gradient_loss for s in self.block])),
            "actor_loss": float(np.mean([s.actor_loss for s in self.block])),
        }
        self.block = []
        return out

    def run_iteration(self, pool: Executor) -> dict[str, Any]:
        """One CACTO-SL iteration: TO phase (unless already done), update phase, end checkpoint."""
        record: dict[str, Any] = {"type": "iteration", "iteration": self.counters.iteration + 1}
        if not self.counters.to_done:
            self.pending_row = self.run_to_phase(pool)
        record.update(self.pending_row)
        k_i = updates_for_iteration(self.settings.updates_per_iteration, self.counters.iteration)
        record["seconds_updates"] = self.run_updates(k_i)
        update_seconds = record["seconds_updates"]
        compile_seconds = self.compiled_update.take_compile_seconds() if self.compiled_update else 0.0
        if compile_seconds:
            record["seconds_compile"] = compile_seconds  # inside seconds_updates, not in ms_per_update
            update_seconds -= compile_seconds
        record["ms_per_update"] = 1000 * update_seconds / max(k_i, 1)
        record.update(self.summary_of_block())
        record.update(
            to_episodes=self.counters.to_episodes,
            to_failures=self.counters.to_failures,
            updates=self.counters.updates,
            buffer_size=self.buffer.size,
            **self.learning_rates(),
        )
        self.counters.iteration += 1
        self.counters.to_done = 0
        self.counters.updates_in_iteration = 0
        self.pending_row = {}
        # The row goes first: a kill before the checkpoint resumes from the previous one, which drops
        # the row again (restore truncates the log to it); the other order could lose the row.
        self.metrics.append(record)
        self.save()
        return record

    def finished(self) -> bool:
        """True once max_updates is reached at the end of an iteration.

        An iteration always runs whole (its K_i updates), so the run ends with the first iteration
        that reaches max_updates, and a run resumed from inside that iteration completes it first,
        exactly as the uninterrupted run did.
        """
        in_iteration = self.counters.to_done or self.counters.updates_in_iteration
        return self.counters.updates >= self.settings.max_updates and not in_iteration


@dataclass
class TrainOutcome:
    """What a call of :func:`train` did."""

    run_dir: Path
    iterations: int
    updates: int
    to_episodes: int
    to_failures: int
    finished: bool
    stopped_by_signal: int | None
    checkpoint: Path | None


def train(
    run: RunDir,
    workers: int,
    resume: bool,
    max_iterations: int | None = None,
    reporter: Reporter | None = None,
) -> TrainOutcome:
    """Run (or continue) training in ``run`` until max_updates, a signal or ``max_iterations``."""
    reporter = reporter or Reporter()
    torch.set_num_threads(1)  # small networks: threads cost more than they give, and TO uses the cores
    trainer = Trainer(run, reporter)
    if resume and run.latest_checkpoint() is None:
        # Killed before its first checkpoint: nothing to continue from, so the run starts over
        # (what the killed process wrote of the buffer and the metrics goes).
        run.buffer_path.unlink(missing_ok=True)
        run.metrics_path.unlink(missing_ok=True)
        reporter.line(f"{run.path}: no checkpoint yet; the run starts from the beginning")
    elif resume:
        restored = trainer.restore()
        reporter.line(f"resumed from {restored} (update {trainer.counters.updates})")
    previous_handlers = {}

    def request_stop(signum: int, _frame: Any) -> None:
        if trainer.stop_signal is not None:  # second signal: stop now, the last checkpoint stays
            raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt
        trainer.stop_signal = signum
        reporter.line("stopping: finishing the current step, then writing a checkpoint ...")

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous_handlers[sig] = signal.signal(sig, request_stop)
    iterations = 0
    last_checkpoint: Path | None = None
    try:
        with make_executor(run.loaded.problem_spec, run.settings.executor, workers) as pool:
            while not trainer.finished() and (max_iterations is None or iterations < max_iterations):
                if trainer.stop_signal is not None:
                    raise StopRequested
                record = trainer.run_iteration(pool)
                reporter.iteration_row(record)
                iterations += 1
                last_checkpoint = run.checkpoint_path(trainer.counters.updates)
    except StopRequested:
        last_checkpoint = trainer.save()
    except WorkersLost as exc:
        saved = trainer.save()
        raise InternalFailure(
            f"{exc}; checkpoint {saved}; resume with: cacto train --resume {run.path}"
        ) from None
    finally:
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
    c = trainer.counters
    return TrainOutcome(
        run.path,
        iterations,
        c.updates,
        c.to_episodes,
        c.to_failures,
        trainer.finished(),
        trainer.stop_signal,
        last_checkpoint,
    )
