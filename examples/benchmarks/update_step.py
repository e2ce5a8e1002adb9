"""ms per network update, eager (training.compile: false) against compiled (training.compile: true).

    python examples/benchmarks/update_step.py [--config plugins/double_integrator.yaml ...]
        [--rounds 9] [--steps 200] [--profile] [--cold-cache]

For each config (default: the double integrator and the Dubins car with their shipped networks and
batch 128), two trainers start from the same seed, one eager and one compiled. They first take the
same 30 updates and the largest relative deviation of losses and weights is printed; then blocks of
``--steps`` updates alternate between them (A/B interleaved in one process, so machine load hits
both alike) and the medians over ``--rounds`` blocks are printed with the ratio. Batches are drawn
at random from the sampling box in the replay buffer's format (the update costs the same for any
values). ``--profile`` adds the time per phase of the eager update and the profiler's view of the
compiled one. ``--cold-cache`` compiles into a fresh, empty cache directory (the first-run cost).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--config",
        action="append",
        default=None,
        help="config file (repeatable; default: the double integrator and the car)",
    )
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--cold-cache", action="store_true")
    args = parser.parse_args()
    if args.cold_cache:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="cacto-cold-cache-")

    import torch

    torch.set_num_threads(1)  # as `cacto train` does
    configs = args.config or [
        str(REPO / "plugins" / "double_integrator.yaml"),
        str(REPO / "plugins" / "dubins.yaml"),
    ]
    print(
        f"torch {torch.__version__}, {os.cpu_count()} cores, one torch thread, "
        f"python {sys.version.split()[0]}"
    )
    for config in configs:
        bench(Path(config), args.rounds, args.steps, args.profile)


def bench(config: Path, rounds: int, steps: int, profile: bool) -> None:
    from cacto_cli.config import load_config
    from cacto_cli.learning.loop import TrainingLoop
    from cacto_cli.learning.reporting import Reporter
    from cacto_cli.run_dir import RunDir

    quiet = Reporter(quiet=True)
    base = Path(tempfile.mkdtemp(prefix="cacto-bench-"))
    trainers = []
    for name, setting in (("eager", "false"), ("compiled", "true")):
        loaded = load_config(config, [f"training.compile={setting}"])
        trainers.append(TrainingLoop(RunDir.create(base / name, loaded.settings, loaded), quiet, seed=0))
    eager, compiled = trainers
    batches = random_batches(eager, 64, seed=1)
    weights = None
    nets = eager.run.settings.networks
    print(
        f"\n{config.name}: batch {eager.settings.batch_size}, critic {list(nets.critic_hidden)}"
        f" ({nets.critic_type}), actor {list(nets.actor_hidden)}, k_s {eager.settings.k_s}"
    )
    losses_e, losses_c = [], []
    for k in range(30):
        batch, _ = batches[k]
        stats_e, _ = eager.update(batch, weights)
        if k == 0:
            started = time.perf_counter()
        stats_c, _ = compiled.update(batch, weights)
        if k == 0:
            print(f"  first compiled call (compilation included): {time.perf_counter() - started:.1f} s")
        losses_e.append((stats_e.value_loss, stats_e.gradient_loss, stats_e.actor_loss))
        losses_c.append((stats_c.value_loss, stats_c.gradient_loss, stats_c.actor_loss))
    loss_dev = max(
        abs(c - e) / max(abs(e), 1e-12)
        for le, lc in zip(losses_e, losses_c, strict=True)
        for e, c in zip(le, lc, strict=True)
    )
    weight_dev = max(
        relative_deviation(a, b)
        for name in ("actor", "critic", "target_critic")
        for a, b in zip(
            getattr(eager.state, name).state_dict().values(),
            getattr(compiled.state, name).state_dict().values(),
            strict=True,
        )
    )
    print(
        f"  30 updates from the same state: losses within {loss_dev:.1e}, "
        f"weights within {weight_dev:.1e} (relative)"
    )

    def block(trainer: TrainingLoop) -> float:
        begin = time.perf_counter()
        for k in range(steps):
            batch, _ = batches[k % len(batches)]
            trainer.update(batch, weights)
        return 1000 * (time.perf_counter() - begin) / steps

    eager_ms, compiled_ms, ratios = [], [], []
    for _ in range(rounds):
        e = block(eager)
        c = block(compiled)
        eager_ms.append(e)
        compiled_ms.append(c)
        ratios.append(c / e)
    print(
        f"  eager    {statistics.median(eager_ms):6.3f} ms/update (median of {rounds} blocks of {steps};"
        f" min {min(eager_ms):.3f}, max {max(eager_ms):.3f})"
    )
    print(
        f"  compiled {statistics.median(compiled_ms):6.3f} ms/update (min {min(compiled_ms):.3f},"
        f" max {max(compiled_ms):.3f})"
    )
    print(
        f"  ratio compiled/eager: median {statistics.median(ratios):.3f} "
        f"(per-block ratios {min(ratios):.3f}..{max(ratios):.3f})"
    )
    if profile:
        eager_phases(eager, batches, steps)
        compiled_profile(compiled, batches)


def random_batches(trainer, count: int, seed: int) -> list:
    """(batch, weights) pairs in the replay buffer's format, states uniform in the sampling box."""
    import numpy as np
    import torch

    rng = np.random.default_rng(seed)
    system = trainer.loaded.system
    size = trainer.settings.batch_size
    out = []
    for _ in range(count):
        x = rng.uniform(system.sampling_low, system.sampling_high, size=(size, system.n))
        t = rng.integers(0, system.horizon, size=(size, 1)) * system.dt
        x_next = rng.uniform(system.sampling_low, system.sampling_high, size=(size, system.n))
        batch = {
            "state": np.concatenate([x, t], axis=1),
            "next_state": np.concatenate([x_next, t + 50 * system.dt], axis=1),
            "cost_to_go": rng.uniform(0.0, 200.0, size=size),
            "value_gradient": rng.normal(0.0, 30.0, size=(size, system.n)),
            "done": rng.random(size) < 0.3,
            "terminal": rng.random(size) < 0.02,
        }
        tensors = {k: torch.as_tensor(v) for k, v in batch.items()}
        tensors = {k: (v.float() if v.is_floating_point() else v) for k, v in tensors.items()}
        out.append((tensors, None))
    return out


def relative_deviation(a, b) -> float:
    """‖a − b‖∞ / ‖a‖∞."""
    scale = float(a.abs().max())
    return float((a - b).abs().max()) / scale if scale > 0 else float((a - b).abs().max())


def eager_phases(trainer, batches, steps: int) -> None:
    """The eager update split into its phases (the same operations as update_step), ms each."""
    import numpy as np
    import torch

    from cacto_cli.learning.networks import value_and_state_gradient
    from cacto_cli.learning.targets import critic_targets, logsym, soft_update
    from cacto_cli.learning.update_rule import actor_loss

    actor, critic, target = trainer.state.actor, trainer.state.critic, trainer.state.target_critic
    problem, settings = trainer.problem, trainer.settings
    names = [
        "target critic forward",
        "critic forward + grad_x V (create_graph)",
        "critic loss, double backward",
        "critic Adam",
        "actor forward",
        "CasADi batch call + conversions",
        "Q graph (expansion, critic forward)",
        "actor backward through the critic",
        "actor Adam",
        "soft target update",
    ]
    totals = np.zeros(len(names))
    for k in range(steps):
        batch, _ = batches[k % len(batches)]
        marks = [time.perf_counter()]
        with torch.no_grad():
            target_values = critic_targets(batch["cost_to_go"], target(batch["next_state"]), batch["done"])
        marks.append(time.perf_counter())
        values, state_grad = value_and_state_gradient(critic, batch["state"], create_graph=True)
        marks.append(time.perf_counter())
        diff = logsym(batch["value_gradient"]) - logsym(state_grad)
        td = target_values - values
        loss = torch.mean(td * td) + settings.k_s * torch.mean(diff * diff)
        trainer.state.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        marks.append(time.perf_counter())
        trainer.state.critic_optimizer.step()
        marks.append(time.perf_counter())
        states = batch["state"]
        actions = actor(states)
        marks.append(time.perf_counter())
        fixed = actions.detach()
        x = states[:, : problem.n].double().numpy()
        x_next, cost, jac_u, cost_u = problem.actor_batch(x, fixed.double().numpy())
        like = {"dtype": actions.dtype}
        x_next_t, cost_t = torch.as_tensor(x_next, **like), torch.as_tensor(cost, **like)
        jac_t, cost_u_t = torch.as_tensor(jac_u, **like), torch.as_tensor(cost_u, **like)
        marks.append(time.perf_counter())
        delta = actions - fixed
        x_lin = x_next_t + torch.einsum("bnm,bm->bn", jac_t, delta)
        q = (
            cost_t
            + (cost_u_t * delta).sum(dim=1)
            + critic(torch.cat([x_lin, states[:, problem.n :] + 0.05], 1))
        )
        q_loss = actor_loss(q, (~batch["terminal"]).to(states.dtype))
        marks.append(time.perf_counter())
        grads = torch.autograd.grad(q_loss, list(actor.parameters()))
        marks.append(time.perf_counter())
        for parameter, grad in zip(actor.parameters(), grads, strict=True):
            parameter.grad = grad
        trainer.state.actor_optimizer.step()
        marks.append(time.perf_counter())
        soft_update(target, critic, settings.tau)
        marks.append(time.perf_counter())
        totals += np.diff(marks)
    per_update = 1000 * totals / steps
    print("  eager update by phase (ms):")
    for name, ms in zip(names, per_update, strict=True):
        print(f"    {name:<42s} {ms:6.3f}")
    print(f"    {'sum':<42s} {per_update.sum():6.3f}")


def compiled_profile(trainer, batches) -> None:
    """torch.profiler's top entries for 100 compiled updates (ms per update)."""
    from torch.profiler import profile

    with profile() as prof:
        for k in range(100):
            batch, _ = batches[k % len(batches)]
            trainer.update(batch, None)
    print("  compiled update, profiler (self CPU ms per update):")
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:6]
    for event in events:
        print(
            f"    {event.key[:60]:<60s} {event.self_cpu_time_total / 1000 / 100:6.3f}"
            f"  ({event.count // 100} per update)"
        )


if __name__ == "__main__":
    main()
