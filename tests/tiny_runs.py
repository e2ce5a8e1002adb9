"""Overrides that shrink a shipped config to a training run of a few seconds (shared by tests)."""

from __future__ import annotations

# Tiny runs keep the eager update: compiling it costs tens of seconds (test_compiled_update.py does).
EAGER = ["training.compile=false"]
SMALL_NETS = [
    "networks.critic_hidden=[16, 16]",
    "networks.actor_hidden=[16, 16]",
    "executor.workers=1",
    *EAGER,
]
# single_integrator_1d, H = 20: iterations of 15 and 25 updates (40 in all), checkpoints every 10.
TINY_TOY = [
    "task.horizon=20",
    "training.e_update=6",
    "training.updates_per_iteration=[15, 25]",
    "training.max_updates=40",
    "training.batch_size=16",
    "training.buffer_size=100",
    "training.td_steps=5",
    "training.checkpoint_every=10",
    *SMALL_NETS,
]
# Any shipped config: one TO phase of two problems and five updates (the horizon set by each test);
# no tracking, so that nothing but the run itself is written.
ONE_ITERATION = [
    "training.e_update=2",
    "training.updates_per_iteration=[5]",
    "training.max_updates=5",
    "training.batch_size=8",
    "training.buffer_size=200",
    "training.td_steps=3",
    "training.checkpoint_every=5",
    "training.tracking=none",
    *SMALL_NETS,
]
# The acrobot of fake_plugins.ACROBOT_SOURCE, as tests/test_to_log.py and
# examples/benchmarks/new_plugin_to.py train it: two iterations of 20 episodes and 50 updates.
TINY_ACROBOT = [
    "training.e_update=20",
    "training.updates_per_iteration=[50, 50]",
    "training.max_updates=100",
    "training.batch_size=32",
    "training.checkpoint_every=50",
    "training.tracking=none",
    *SMALL_NETS,
]
