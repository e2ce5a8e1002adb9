"""Digests of tiny training runs of every shipped config: what a refactoring must reproduce bit for bit.

A digest holds, per run, the SHA-256 of the replay buffer's datasets, of the metrics rows without their
wall times, and of the final checkpoint's network weights, plus a few float fingerprints (sums) of each
so that a mismatch says which part moved and by how much.

Regenerate (only when a change of what training computes is intended, and say so in the commit):

    python tests/digests.py --write                 # every config
    python tests/digests.py --write ur5 dubins      # only these; the others are kept
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]
DIGEST_FILE = Path(__file__).resolve().parent / "data" / "digests" / "tiny_runs.json"

_SMALL = [
    "networks.critic_hidden=[16, 16]",
    "networks.actor_hidden=[16, 16]",
    "executor.workers=1",
    "training.batch_size=16",
    "training.checkpoint_every=10",
]
_TWO_PHASES = ["training.updates_per_iteration=[10, 10]", "training.max_updates=20"]

# Each shipped config shrunk to two TO phases and twenty updates (the UR5 to one phase of five):
# the second phase is warm-started by the policy, so every warm-start path the config uses runs.
TINY_CONFIGS: dict[str, list[str]] = {
    "quickstart": ["task.horizon=20", "training.e_update=4", "training.buffer_size=400", *_TWO_PHASES],
    "single_integrator_1d": [
        "task.horizon=20",
        "training.e_update=6",
        "training.buffer_size=100",
        *_TWO_PHASES,
    ],
    "double_integrator": ["task.horizon=20", "training.e_update=4", "training.buffer_size=400", *_TWO_PHASES],
    "dubins": ["task.horizon=20", "training.e_update=3", "training.buffer_size=400", *_TWO_PHASES],
    "manipulator_3dof": ["task.horizon=10", "training.e_update=2", "training.buffer_size=200", *_TWO_PHASES],
    "ur5": [
        "task.horizon=5",
        "training.e_update=1",
        "training.buffer_size=100",
        "training.updates_per_iteration=[5]",
        "training.max_updates=5",
    ],
}
MODES = {"eager": ["training.compile=false"], "compiled": ["training.compile=true"]}
SEED = 0
# Wall times differ between two runs of the same computation.
TIMING_KEYS = ("seconds_", "ms_per_update", "wall_")


def overrides(config: str, mode: str) -> list[str]:
    """The --set overrides of one tiny run."""
    return [*_SMALL, *TINY_CONFIGS[config], *MODES[mode]]


def _hash_arrays(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{value.dtype.str}|{value.shape}|".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def _fingerprints(arrays: dict[str, np.ndarray]) -> dict[str, float]:
    return {
        name: float(np.sum(np.abs(value.astype(np.float64))))
        for name, value in sorted(arrays.items())
        if value.dtype.kind in "fiu"
    }


def _datasets(path: Path, groups: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    found: dict[str, np.ndarray] = {}

    def visit(name: str, item: Any) -> None:
        if isinstance(item, h5py.Dataset) and (groups is None or name.split("/")[0] in groups):
            found[name] = np.asarray(item[()])

    with h5py.File(path, "r") as handle:
        handle.visititems(visit)
    return found


def _metrics_rows(path: Path) -> list[dict[str, Any]]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [{k: v for k, v in row.items() if not k.startswith(TIMING_KEYS)} for row in rows]


def digest_run(run: Path) -> dict[str, Any]:
    """The digest of a finished run directory."""
    buffer = _datasets(run / "buffer.h5")
    final = sorted((run / "checkpoints").glob("*.h5"))[-1]
    weights = _datasets(final, ("actor", "critic", "target_critic"))
    rows = _metrics_rows(run / "metrics.jsonl")
    return {
        "buffer_sha256": _hash_arrays(buffer),
        "weights_sha256": _hash_arrays(weights),
        "metrics_sha256": hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest(),
        "final_checkpoint": final.name,
        "buffer_abs_sums": _fingerprints(buffer),
        "weight_abs_sums": _fingerprints(weights),
        "metrics": rows,
    }


def train_tiny(config: str, mode: str, run: Path) -> dict[str, Any]:
    """Train the tiny run of a shipped config through the command line and digest it."""
    from typer.testing import CliRunner

    from cacto_cli.app import app

    options = [part for item in overrides(config, mode) for part in ("--set", item)]
    args = ["train", str(REPO / "plugins" / f"{config}.yaml"), "--run-dir", str(run), "--seed", str(SEED)]
    result = CliRunner().invoke(app, [*args, *options])
    if result.exit_code != 0:
        raise RuntimeError(f"{config} ({mode}) exited {result.exit_code}: {result.output}")
    return digest_run(run)


def main(argv: list[str]) -> int:
    import tempfile

    import torch

    torch.set_num_threads(1)
    if argv[:1] != ["--write"] or any(name not in TINY_CONFIGS for name in argv[1:]):
        print(__doc__)
        return 2
    # Only the named configs (all without names) are recorded again; the others are kept.
    chosen = argv[1:] or list(TINY_CONFIGS)
    recorded: dict[str, Any] = json.loads(DIGEST_FILE.read_text()) if argv[1:] else {}
    with tempfile.TemporaryDirectory() as tmp:
        for config in chosen:
            for mode in MODES:
                print(f"{config} {mode}", flush=True)
                recorded[f"{config}/{mode}"] = train_tiny(config, mode, Path(tmp) / f"{config}-{mode}")
    DIGEST_FILE.parent.mkdir(parents=True, exist_ok=True)
    DIGEST_FILE.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    print(f"wrote {DIGEST_FILE}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main(sys.argv[1:]))
