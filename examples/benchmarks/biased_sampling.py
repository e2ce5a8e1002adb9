"""Biased initial states (training.biased_sampling): the extra time per TO phase.

A later TO phase of the double integrator's defaults (e_update 200, H up to 199, the default
networks, one torch thread as in training) rolls the actor out from its 200 initial states for the
warm starts. With ``biased_sampling: f`` it first scores round(f·200)·M candidates (M =
``biased_candidates``): ``disagreement`` rolls the actor out from each and evaluates the critic,
``value_gradient`` differentiates the critic once. This prints, interleaved over ``--repeats``
(so that a change of machine load hits all alike), the median seconds of the warm-start rollout and
of each scoring, and their ratio; a TO phase itself takes ~10 s here (docs/performance.md).

    python examples/benchmarks/biased_sampling.py
    python examples/benchmarks/biased_sampling.py --fraction 0.5 --candidates 8 --repeats 7
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cacto_cli.config import load_config
from cacto_cli.learning.biased_sampling import disagreement_scores, draw_biased_states, value_gradient_scores
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.rollout import policy_rollout
from cacto_cli.problem import OptimalControlProblem

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fraction", type=float, default=0.5)
    parser.add_argument("--candidates", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    loaded = load_config(PLUGINS / "double_integrator.yaml")
    settings, system = loaded.settings, loaded.system
    problem = OptimalControlProblem(system, loaded.cost)
    nets = settings.networks
    horizon_time = system.horizon * system.dt
    torch.manual_seed(0)
    actor = Actor(system.n, system.m, system.state_scale, horizon_time, hidden=nets.actor_hidden)
    critic = Critic(
        system.n, system.state_scale, horizon_time, kind=nets.critic_type, hidden=nets.critic_hidden
    )
    rng = np.random.default_rng(0)
    count = settings.training.e_update
    low, high = np.asarray(system.sampling_low), np.asarray(system.sampling_high)
    x_init = rng.uniform(low, high, size=(count, system.n))
    t0_steps = rng.integers(1, system.horizon, size=count)
    t0_steps[rng.random(count) < settings.training.full_horizon_fraction] = 0
    horizons = system.horizon - t0_steps

    def scoring(kind: str) -> Callable[[], object]:
        if kind == "disagreement":
            score = disagreement_scores(actor, critic, problem, system.horizon)
        else:
            score = value_gradient_scores(critic, problem)
        return lambda: draw_biased_states(
            np.random.default_rng(1), x_init, t0_steps, low, high, args.fraction, args.candidates, score
        )

    jobs: dict[str, Callable[[], object]] = {
        "warm-start rollout": lambda: policy_rollout(actor, problem, x_init, t0_steps, horizons),
        "disagreement": scoring("disagreement"),
        "value_gradient": scoring("value_gradient"),
    }
    times: dict[str, list[float]] = {name: [] for name in jobs}
    for job in jobs.values():  # warm-up: CasADi maps and torch translation built once
        job()
    for _ in range(args.repeats):
        for name, job in jobs.items():
            started = time.perf_counter()
            job()
            times[name].append(time.perf_counter() - started)
    biased = int(np.floor(args.fraction * count + 0.5))
    print(f"{platform.node()} · {platform.processor() or platform.machine()} · torch {torch.__version__}")
    print(
        f"double integrator, e_update {count}: {biased} biased states × {args.candidates} candidates, "
        f"median of {args.repeats}"
    )
    base = statistics.median(times["warm-start rollout"])
    for name, values in times.items():
        median = statistics.median(values)
        print(f"  {name:20s} {median:7.3f} s   ×{median / base:5.2f} of the warm-start rollout")


if __name__ == "__main__":
    main()
