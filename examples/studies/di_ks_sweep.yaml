# The Sobolev weight on the double integrator (issue 16, outcome 2), three seeds each, shipped schedule:
#   cacto study examples/studies/di_ks_sweep.yaml
# summary.md gives per k_s the final median policy mean, the worse points and the value and
# gradient losses of the critic at the end of training.
description: Double integrator, Hard Region, shipped schedule; training.k_s = 0, 10, 100, 1000.
base: ../../plugins/double_integrator.yaml
out: runs/studies/di_ks_sweep
seeds: [0, 1, 2]
reference: ks10               # the shipped default (1000 before this sweep)
# Measured before the naive challenger became the double integrator's default (compare_naive 1,
# examples/studies/di_naive_challenger.yaml): every variant here runs without it, as the paper's
# algorithm does, unless its own set says otherwise.
set: [training.compare_naive=0]
variants:
  - name: ks0
    set: [training.k_s=0]
  - name: ks10
    set: [training.k_s=10]
  - name: ks100
    set: [training.k_s=100]
  - name: ks1000
    set: [training.k_s=1000]
evaluation:
  region: hard
  warm_start: both
  checkpoints: {every_episodes: 200}
