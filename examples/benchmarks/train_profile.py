"""Profile a full training run: seconds per phase (TO, V_x, rollouts, updates) and ms per update.

    python examples/benchmarks/train_profile.py [--config plugins/double_integrator.yaml] [--workers 2]
        [--set key=value ...] [--run-dir DIR] [--cold-cache]

Runs `cacto train` in-process with the given config (default: the double integrator with its
defaults, 1200 TO episodes and 51k updates) and prints the per-phase totals read back from the run's
metrics.jsonl, plus the wall time of the whole run. `--set training.compile=false` gives the eager
update; `--cold-cache` compiles into a fresh, empty cache directory (what a first run pays).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from cacto_cli.commands.train import start_training


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default="plugins/double_integrator.yaml")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--run-dir", default=None, help="keep the run here (default: a temporary directory)")
    parser.add_argument("--cold-cache", action="store_true", help="compile into a fresh, empty cache")
    args = parser.parse_args()
    if args.cold_cache:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="cacto-cold-cache-")
    run_dir = Path(args.run_dir) if args.run_dir else Path(tempfile.mkdtemp(prefix="cacto-profile-")) / "run"
    started = time.perf_counter()
    outcome = start_training(
        Path(args.config), run_dir, seed=args.seed, workers=args.workers, overrides=args.overrides
    )
    wall = time.perf_counter() - started
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    totals = {
        "TO solves (pool wall time)": sum(r.get("seconds_to", 0.0) for r in records),
        "V_x backward passes (worker time)": sum(
            r.get("seconds_value_gradient_workers", 0.0) for r in records
        ),
        "actor rollouts": sum(r.get("seconds_rollout", 0.0) for r in records),
        "network updates": sum(r.get("seconds_updates", 0.0) for r in records),
        "compilation (inside the updates)": sum(r.get("seconds_compile", 0.0) for r in records),
    }
    print(f"config: {args.config}  run dir: {run_dir}")
    print(f"TO episodes: {outcome.to_episodes} (failed {outcome.to_failures}), updates: {outcome.updates}")
    for name, seconds in totals.items():
        print(f"  {name:<36s} {seconds:9.1f} s")
    update_seconds = totals["network updates"] - totals["compilation (inside the updates)"]
    print(
        f"  {'ms per update (compilation excluded)':<36s} "
        f"{1000 * update_seconds / max(outcome.updates, 1):9.2f} ms"
    )
    print(f"  {'whole run (wall)':<36s} {wall:9.1f} s = {wall / 60:.1f} min")
    print(
        "per iteration: "
        + ", ".join(
            f"{r['iteration']}: mean TO cost {r.get('mean_to_cost', float('nan')):.2f}" for r in records
        )
    )


if __name__ == "__main__":
    main()
