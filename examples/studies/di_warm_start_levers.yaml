# Levers for the policy as a TO warm start on the double integrator (issue 16, outcome 4), three
# seeds each, shipped schedule:
#   cacto study examples/studies/di_warm_start_levers.yaml
# summary.md gives per variant the final median policy mean on the Hard Region and the points
# worse than the naive warm start; keep a lever only where its three seeds show it.
description: >-
  Double integrator, Hard Region, shipped schedule: the defaults against biased initial-state
  sampling, a bounded actor, larger batches, prioritized replay and a cosine learning-rate
  schedule (alone and with larger batches).
base: ../../plugins/double_integrator.yaml
out: runs/studies/di_warm_start_levers
seeds: [0, 1, 2]
reference: defaults
# Measured before the naive challenger became the double integrator's default (compare_naive 1,
# examples/studies/di_naive_challenger.yaml): every variant here runs without it, as the paper's
# algorithm does, unless its own set says otherwise.
set: [training.compare_naive=0]
variants:
  - name: defaults
    description: the shipped defaults of before the naive challenger (compare_naive 0)
    set: []
  - name: biased-sampling
    description: half of each later TO phase's initial states chosen by critic/rollout disagreement
    set: [training.biased_sampling=0.5]
  - name: actor-tanh
    description: the actor's output u_max·tanh, within the control limits
    set: [networks.actor_output=tanh]
  - name: batch-512
    description: replay batches of 512 records instead of 128
    set: [training.batch_size=512]
  - name: prioritized
    description: prioritized experience replay
    set: [training.prioritized=true]
  - name: lr-cosine
    description: both learning rates on a cosine from their defaults down to 10 % at max_updates
    set: [training.lr_schedule=cosine]
  - name: batch-512-lr-cosine
    description: batches of 512 records and the cosine learning-rate schedule
    set: [training.batch_size=512, training.lr_schedule=cosine]
  - name: full-horizon-1
    description: every TO episode starts at t = 0 (full_horizon_fraction 1 instead of 0.5)
    set: [training.full_horizon_fraction=1.0]
  - name: critic-wide
    description: a critic of twice the width (128, 128, 256, 256)
    set: ['networks.critic_hidden=[128,128,256,256]']
  - name: omega0-5
    description: SIREN frequency 5 instead of 10
    set: [networks.omega0=5.0]
  - name: naive-challenger
    description: every policy-warm-started TO problem also solved from the naive warm start, the lower cost kept
    set: [training.compare_naive=1.0]
evaluation:
  region: hard
  warm_start: both
  checkpoints: {every_episodes: 200}
