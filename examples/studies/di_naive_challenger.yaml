# The naive warm start as a challenger in training (issue 16, outcome 4), five seeds against the
# defaults of before (no challenger) on the double integrator's Hard Region:
#   cacto study examples/studies/di_naive_challenger.yaml
# Seeds 0-2 of both variants are the runs of di_warm_start_levers.yaml (the same configurations),
# no-challenger's seeds 3-4 those of di_cacto_vs_sl.yaml's CACTO-SL;
# a study pointed at the same out reuses finished runs instead of training them again.
description: >-
  Double integrator, Hard Region, shipped schedule: the defaults (training.compare_naive=1: every
  policy-warm-started TO problem of a phase also solved from the naive warm start, the lower-cost
  solution kept for the buffer) against the same without the challenger (the defaults before) and
  with half of the problems challenged.
base: ../../plugins/double_integrator.yaml
out: runs/studies/di_naive_challenger
seeds: [0, 1, 2, 3, 4]
reference: no-challenger
variants:
  - name: no-challenger
    description: the shipped defaults without the challenger (compare_naive 0, the default before)
    set: [training.compare_naive=0]
  - name: naive-challenger
    description: the shipped defaults (compare_naive 1), every policy-warm-started TO problem also solved from the naive warm start
    set: []
  - name: naive-challenger-half
    description: every second policy-warm-started TO problem also solved from the naive warm start
    set: [training.compare_naive=0.5]
evaluation:
  region: hard
  warm_start: both
  checkpoints: {every_episodes: 200}
