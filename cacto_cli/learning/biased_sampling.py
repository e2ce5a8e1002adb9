"""Biased initial states for a TO phase: more episodes where the learned networks look wrong.

A TO phase draws its initial states uniformly in the sampling box. With ``training.biased_sampling``
= f, the first round(f·e_update) of them are instead each chosen among ``training.biased_candidates``
uniform candidates (scored at that episode's own start time, so the start times are unchanged), one
candidate with probability proportional to its score. The score needs no TO solve:

- ``disagreement``: |V(x, t0) − J_π(x, t0)|, the critic's value against the cost of the actor's own
  rollout from (x, t0) over the episode's horizon. The critic is trained on TO solutions, which the
  actor's rollouts warm-start; where the two disagree the critic has not learned the values the
  actor reaches (or TO finds a minimum the actor misses), and a TO solution there teaches both.
- ``value_gradient``: ‖s ⊙ ∇ₓV(x, t0)‖ (s: the state scales), large across the ridges where the
  locally optimal value jumps between homotopy classes (around an obstacle), the states whose
  warm start decides the minimum TO reaches.

Choosing one of M candidates with probability ∝ score is sampling-importance resampling: as M grows
the chosen states follow the density ∝ score; with a small M the bias is mild (never more than M
times the uniform density). Everything is drawn from the run's generator after the uniform draws of
the phase, so a run with the setting off draws exactly what it drew before, and a seed and a
checkpoint fix the result.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.rollout import rollout_batch, rollout_costs
from cacto_cli.problem import OptimalControlProblem

# (states (P, n), start steps (P,)) -> one score ≥ 0 per candidate (NaN where it cannot be computed)
ScoreFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class BiasedDraw:
    """What a phase's biased sampling did: the states and how they compare to their candidates."""

    x_init: np.ndarray  # (e_update, n): the phase's initial states, the first ``biased`` of them chosen
    biased: int
    candidates: int  # scored in all (biased × candidates per state)
    score_chosen: float  # mean score of the chosen states
    score_candidates: float  # mean score of all candidates
    seconds: float

    def metrics(self) -> dict[str, float | int]:
        """The fields of the iteration's metrics row."""
        return {
            "biased_states": self.biased,
            "biased_candidates": self.candidates,
            "biased_score_chosen": self.score_chosen,
            "biased_score_candidates": self.score_candidates,
            "seconds_biased_sampling": self.seconds,
        }

    def line(self, label: str) -> str:
        """One line for the log."""
        return (
            f"{label}: {self.biased} initial states chosen by score among {self.candidates} candidates, "
            f"mean score {self.score_chosen:.4g} (candidates {self.score_candidates:.4g}), "
            f"{self.seconds:.2f} s"
        )


def biased_count(fraction: float, count: int) -> int:
    """round(fraction · count), halves up."""
    return int(np.floor(fraction * count + 0.5))


def usable_scores(scores: np.ndarray) -> np.ndarray:
    """Scores made into weights: negative and non-finite ones (a diverged rollout: the actor fails
    there, an informative state) become the largest finite score of the batch."""
    weights = np.asarray(scores, dtype=float).copy()
    finite = np.isfinite(weights)
    top = float(weights[finite].max()) if finite.any() else 1.0
    weights[~finite] = top
    return np.maximum(weights, 0.0)


def choose_by_score(weights: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Per row of ``weights`` (k, M), the index j drawn with probability weights[j] / Σ weights (by
    the inverse distribution function at ``uniforms`` (k,) in [0, 1)); a row summing to 0 is uniform."""
    width = weights.shape[1]
    totals = weights.sum(axis=1, keepdims=True)
    probabilities = np.where(totals > 0, weights / np.where(totals > 0, totals, 1.0), 1.0 / width)
    cumulative = np.cumsum(probabilities, axis=1)
    cumulative[:, -1] = 1.0  # rounding must not leave a uniform above the last bin
    chosen = (cumulative <= uniforms[:, None]).sum(axis=1)
    return np.minimum(chosen, width - 1)


def draw_biased_states(
    rng: np.random.Generator,
    x_init: np.ndarray,
    t0_steps: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    fraction: float,
    candidates: int,
    score: ScoreFunction,
) -> BiasedDraw:
    """Replace the first round(fraction·len(x_init)) states of a phase by states chosen by ``score``
    among ``candidates`` uniform draws each (scored at that episode's start step)."""
    started = time.perf_counter()
    x_init = np.array(x_init, dtype=float)
    k = biased_count(fraction, x_init.shape[0])
    if k == 0:
        return BiasedDraw(x_init, 0, 0, float("nan"), float("nan"), time.perf_counter() - started)
    n = x_init.shape[1]
    pool = rng.uniform(low, high, size=(k, candidates, n))
    uniforms = rng.random(k)
    starts = np.repeat(np.asarray(t0_steps[:k], dtype=int), candidates)
    raw = np.asarray(score(pool.reshape(k * candidates, n), starts), dtype=float)
    weights = usable_scores(raw).reshape(k, candidates)
    chosen = choose_by_score(weights, uniforms)
    x_init[:k] = pool[np.arange(k), chosen]
    return BiasedDraw(
        x_init,
        k,
        k * candidates,
        float(weights[np.arange(k), chosen].mean()),
        float(weights.mean()),
        time.perf_counter() - started,
    )


def disagreement_scores(
    actor: Actor, critic: Critic, problem: OptimalControlProblem, horizon: int
) -> ScoreFunction:
    """|V(x, t0) − J_π(x, t0)|: the critic against the cost of the actor's rollout to the horizon."""

    def score(states: np.ndarray, t0_steps: np.ndarray) -> np.ndarray:
        horizons = horizon - np.asarray(t0_steps, dtype=int)
        rolled, controls = rollout_batch(actor, problem, states, t0_steps, int(horizons.max()))
        costs = rollout_costs(problem, rolled, controls, horizons)
        values = critic_values(critic, states, t0_steps * problem.system.dt)
        return np.abs(values - costs)

    return score


def value_gradient_scores(critic: Critic, problem: OptimalControlProblem) -> ScoreFunction:
    """‖s ⊙ ∇ₓV(x, t0)‖: the value's slope per state scale, large across its discontinuities."""
    scale = np.asarray(problem.system.state_scale, dtype=float)

    def score(states: np.ndarray, t0_steps: np.ndarray) -> np.ndarray:
        device = next(critic.parameters()).device
        times = np.asarray(t0_steps, dtype=float) * problem.system.dt
        inputs = torch.as_tensor(
            np.concatenate([states, times[:, None]], axis=1), dtype=torch.float32, device=device
        ).requires_grad_(True)
        (gradient,) = torch.autograd.grad(critic(inputs).sum(), inputs)
        slopes = gradient[:, : problem.n].double().cpu().numpy() * scale
        return np.linalg.norm(slopes, axis=1)

    return score


def critic_values(critic: Critic, states: np.ndarray, times: np.ndarray) -> np.ndarray:
    """V(x, t) for a batch of states (P, n) and times (P,), in float64."""
    device = next(critic.parameters()).device
    inputs = np.concatenate([states, np.asarray(times, dtype=float)[:, None]], axis=1)
    with torch.no_grad():
        values = critic(torch.as_tensor(inputs, dtype=torch.float32, device=device))
    return values.double().cpu().numpy()
