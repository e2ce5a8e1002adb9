# The paper's comparison on the double integrator (issue 16, outcome 1), five seeds each:
#   cacto study examples/studies/di_cacto_vs_sl.yaml
# Runs go to runs/studies/di_cacto_vs_sl/<variant>/s<seed>/ (relative to where it is run; --out
# changes it); the study directory gets compare.png, compare.csv, summary.md and summary.json.
description: >-
  Double integrator, Hard Region: CACTO-SL (k_s 10) without the naive challenger, as in the paper,
  and with it (the shipped defaults), and with the paper's Sobolev weight (k_s 1000), against plain
  CACTO with the paper's schedule (25 TO episodes, then 80 updates, per iteration), and CACTO-SL
  (k_s 1000) with the reference's episode sampling (no episode forced to start at t = 0).
base: ../../plugins/double_integrator.yaml    # relative to this file
out: runs/studies/di_cacto_vs_sl
seeds: [0, 1, 2, 3, 4]
reference: CACTO-SL                           # P3 ratios are taken against this variant
# Measured before the naive challenger became the double integrator's default (compare_naive 1,
# examples/studies/di_naive_challenger.yaml): every variant here runs without it, as the paper's
# algorithm does, unless its own set says otherwise.
set: [training.compare_naive=0]
# summary.md's table of the TO episodes each median curve (with fallback) needs to first reach these
# Hard-Region means (docs/results.md quotes it); without the key: levels chosen automatically.
levels: [75, 60, 50, 30]
variants:
  - name: CACTO-SL
    description: the shipped defaults without the naive challenger (k_s 10, e_update 200, K 1000 -> 16000, 50k updates)
    set: []
  - name: CACTO-SL-challenger
    description: the shipped defaults, with the naive warm start as a challenger in every TO phase
    set: [training.compare_naive=1.0]
  - name: CACTO-SL-ks1000
    description: the shipped schedule with the paper's Sobolev weight, k_s 1000 (the default before)
    set: [training.k_s=1000]
  - name: CACTO
    description: k_s 0 with the paper's CACTO schedule, e_update 25 and K = 80, 50k updates
    set:
      - training.k_s=0
      - training.e_update=25
      - training.updates_per_iteration=[80]
      - training.max_updates=50000
    # 625 iterations of 25 episodes: a curve point every 400 episodes keeps the evaluation to 40 grids.
    checkpoints: {every_episodes: 400}
  - name: CACTO-SL-ref-sampling
    description: CACTO-SL-ks1000 with the reference's sampling, full_horizon_fraction 0
    set:
      - training.k_s=1000
      - training.full_horizon_fraction=0
evaluation:
  region: hard                 # 176 initial states
  warm_start: both             # the final checkpoint against the naive warm start, point by point
  checkpoints: {every_episodes: 200}   # one curve point per CACTO-SL iteration
