"""The configuration hash of a run: what a checkpoint must match for ``cacto train --resume``.

The hash is SHA-256 of the canonical JSON of the resolved configuration, less the keys a resume may
change (``settings.RESUMABLE_KEYS``) and less every framework key whose value is its *baseline*: the
value it had when the key was introduced (for the keys of this module's first version, their
defaults then). A setting added later whose default reproduces the earlier behaviour is at its
baseline in every existing run, so it is left out and no existing hash changes; any other value is
hashed. A key without an entry here is compared with its schema default (add an entry with the
default it is introduced with: ``tests/test_run_hash.py`` checks that every setting has one).
Plugin options (``system:``, ``cost:``) are hashed as stored.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from typing import Any

from cacto_cli.settings import RESUMABLE_KEYS, SCHEMA
from cacto_cli.storage import config_hash

# Never edit a value here: it is what the key means when absent from the hash. A changed default
# is a new value of the setting, hashed as such.
HASH_BASELINE: dict[str, dict[str, Any]] = {
    "to": {
        "solver": "fatrop",
        "tol": 1e-06,
        "max_iter": 1000,
        "print_level": 0,
        "control_bounds": "penalty",
        "linear_solver": "mumps",
        "acceptable_tol": 0.0001,
        "max_seconds": 60.0,
        "solver_cache_mb": 768,
        "codegen": "false",
        "cache_dir": "",
        "fallback": "naive",
        "warm_start_limit": 10.0,
        "hessian": "exact",
        # Runs made before these keys existed never retried a stationary naive guess and solved
        # with the solvers' watchdog on; a stored configuration without them reads so
        # (cacto_cli/migrate/absent_keys.py).
        "stationary_retry": False,
        "watchdog": True,
        # The solvers' own theta_max_fact, and off: what every run computed before they existed.
        "max_violation_factor": 1e4,
        "rollout_retry": False,
    },
    "training": {
        "e_update": 200,
        "full_horizon_fraction": 0.5,
        "biased_sampling": 0.0,
        "biased_candidates": 4,
        "biased_score": "disagreement",
        "compare_naive": 0.0,
        "updates_per_iteration": [1000, 4000, 7000, 10000, 13000, 16000],
        "max_updates": 50000,
        "batch_size": 128,
        "buffer_size": 65536,
        "lr_critic": 0.0005,
        "lr_actor": 0.001,
        "lr_schedule": "constant",
        "lr_final": 0.1,
        "tau": 0.001,
        "td_steps": 50,
        "monte_carlo": False,
        "k_s": 1000.0,
        "reg_l1": 0.0,
        "reg_l2": 0.0,
        "prioritized": False,
        "prioritized_alpha": 0.6,
        "prioritized_beta": 0.4,
        "prioritized_epsilon": 1e-06,
        "checkpoint_every": 5000,
        "keep_checkpoints": 5,
        "tracking": "auto",
        "device": "cpu",
        "compile": "auto",
        "seed": 0,
    },
    "networks": {
        "critic_type": "sine",
        "critic_hidden": [64, 64, 128, 128],
        "omega0": 10.0,
        "actor_hidden": [256, 256],
        "actor_output": "linear",
        "embed_angles": True,
    },
    "executor": {
        "kind": "local",
        "workers": 2,
        "address": "",
        "chunk": 0,
    },
    "evaluation": {
        "regions": {},
        "rollout_points": 6,
    },
    "task": {
        "dt": None,
        "horizon": None,
        "integrator": None,
        "substeps": None,
        "sampling_low": None,
        "sampling_high": None,
        "state_scale": None,
        "control_max": None,
        "evaluation_states": None,
        "regions": {},
    },
}


def _same(value: Any, baseline: Any) -> bool:
    """Equal as stored (JSON), so that ``1000`` and ``1000.0`` differ as they do in the hash."""
    return json.dumps(value, sort_keys=True) == json.dumps(baseline, sort_keys=True)


def baseline_of(section: str, key: str) -> tuple[bool, Any]:
    """(whether ``section.key`` has a baseline, its value): the registry, else the schema default."""
    if key in HASH_BASELINE.get(section, {}):
        return True, HASH_BASELINE[section][key]
    spec = SCHEMA.get(section, {}).get(key)
    if spec is None:
        return False, None
    default = spec.default
    return True, list(default) if isinstance(default, tuple) else default


def at_baseline(section: str, key: str, value: Any) -> bool:
    """Whether ``section.key`` holds its baseline value (what its absence means)."""
    known, baseline = baseline_of(section, key)
    return known and _same(value, baseline)


def without_baseline(section: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` of a framework section less the keys at their baseline."""
    return {k: copy.deepcopy(v) for k, v in options.items() if not at_baseline(section, k, v)}


def hashed_form(resolved: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a resolved configuration that the hash covers."""
    trimmed = copy.deepcopy(dict(resolved))
    for section, key in RESUMABLE_KEYS:
        trimmed.get(section, {}).pop(key, None)
    for section, options in list(trimmed.items()):
        if section in ("system", "cost") or not isinstance(options, dict):
            continue
        trimmed[section] = without_baseline(section, options)
    return trimmed


def run_config_hash(resolved: Mapping[str, Any]) -> str:
    """The configuration hash of a resolved configuration (see the module's docstring)."""
    return config_hash(hashed_form(resolved))
