"""The configuration hashes that earlier releases computed, so that their checkpoints still resume.

Release 1 (run directories without ``layout.json``, up to the code just before it) hashed every
stored key except its resumable ones, and except a few keys at their defaults; the code before the
``task:`` section hashed the same, with the task keys inside ``system:``. The key lists are frozen
here: a setting added since is left out (a run made then cannot have set it).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from cacto_cli.storage import config_hash

# The framework keys a release-1 config.yaml held, per section.
RELEASE_1_KEYS: dict[str, tuple[str, ...]] = {
    "to": ("solver", "tol", "max_iter", "print_level", "control_bounds", "linear_solver", "acceptable_tol",
           "max_seconds", "solver_cache_mb", "codegen", "cache_dir", "fallback", "warm_start_limit"),
    "training": ("e_update", "full_horizon_fraction", "biased_sampling", "biased_candidates", "biased_score",
                 "compare_naive", "updates_per_iteration", "max_updates", "batch_size", "buffer_size",
                 "lr_critic", "lr_actor", "lr_schedule", "lr_final", "tau", "td_steps", "monte_carlo", "k_s",
                 "reg_l1", "reg_l2", "prioritized", "prioritized_alpha", "prioritized_beta",
                 "prioritized_epsilon", "checkpoint_every", "device", "compile", "seed"),
    "networks": ("critic_type", "critic_hidden", "omega0", "actor_hidden", "actor_output", "embed_angles"),
    "executor": ("kind", "workers", "address", "chunk"),
    "evaluation": ("regions", "rollout_points"),
    "task": ("dt", "horizon", "integrator", "substeps", "sampling_low", "sampling_high", "state_scale",
             "control_max", "evaluation_states", "regions"),
}  # fmt: skip
# What release 1 left out: the keys a resume could change ...
RELEASE_1_RESUMABLE = (
    ("training", "max_updates"),
    ("training", "device"),
    ("training", "compile"),
    ("executor", "kind"),
    ("executor", "workers"),
    ("executor", "address"),
    ("executor", "chunk"),
    ("to", "max_seconds"),
    ("to", "solver_cache_mb"),
    ("to", "cache_dir"),
    ("to", "fallback"),
    ("to", "warm_start_limit"),
)
# ... and these at the given values (their defaults).
RELEASE_1_OMITTED_AT = {
    ("training", "biased_sampling"): 0.0,
    ("training", "biased_candidates"): 4,
    ("training", "biased_score"): "disagreement",
    ("training", "lr_schedule"): "constant",
    ("training", "lr_final"): 0.1,
    ("training", "compare_naive"): 0.0,
    ("to", "codegen"): "false",
}


def release_1_hash(resolved: Mapping[str, Any]) -> str:
    """The hash release 1 gave a resolved configuration (task keys in ``task:``)."""
    trimmed: dict[str, Any] = {}
    for section, options in resolved.items():
        if section in RELEASE_1_KEYS and isinstance(options, Mapping):
            options = {k: v for k, v in options.items() if k in RELEASE_1_KEYS[section]}
        trimmed[section] = copy.deepcopy(options)
    for section, key in RELEASE_1_RESUMABLE:
        trimmed.get(section, {}).pop(key, None)
    for (section, key), value in RELEASE_1_OMITTED_AT.items():
        options = trimmed.get(section, {})
        if key in options and options[key] == value:
            del options[key]
    return config_hash(trimmed)


def pre_task_hash(resolved: Mapping[str, Any], stored_system: Mapping[str, Any]) -> str:
    """The hash the code before the ``task:`` section gave a run: the same sections, with the task
    keys inside its stored ``system:`` section and no ``task:`` section."""
    sections = {k: v for k, v in resolved.items() if k != "task"}
    return release_1_hash({**sections, "system": copy.deepcopy(dict(stored_system))})
