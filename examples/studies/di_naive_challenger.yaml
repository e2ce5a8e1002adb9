# The naive warm start as a challenger in training (issue 16, outcome 4), five seeds against the
# shipped defaults on the double integrator's Hard Region:
#   cacto study examples/studies/di_naive_challenger.yaml
# Seeds 0-2 of both variants are the runs of di_warm_start_levers.yaml (the same configurations);
# a study pointed at the same out reuses finished runs instead of training them again.
description: >-
  Double integrator, Hard Region, shipped schedule: the defaults against training.compare_naive=1
  (every policy-warm-started TO problem of a phase also solved from the naive warm start, the
  lower-cost solution kept for the buffer), and against half of the problems challenged.
base: ../../plugins/double_integrator.yaml
out: runs/studies/di_naive_challenger
seeds: [0, 1, 2, 3, 4]
reference: defaults
variants:
  - name: defaults
    description: the shipped defaults
    set: []
  - name: naive-challenger
    description: every policy-warm-started TO problem also solved from the naive warm start
    set: [training.compare_naive=1.0]
  - name: naive-challenger-half
    description: every second policy-warm-started TO problem also solved from the naive warm start
    set: [training.compare_naive=0.5]
evaluation:
  region: hard
  warm_start: both
  checkpoints: {every_episodes: 200}
