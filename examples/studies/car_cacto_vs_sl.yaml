# The paper's comparison on the Dubins car (issue 16, outcome 3):
#   cacto study examples/studies/car_cacto_vs_sl.yaml                 # everything
#   cacto study examples/studies/car_cacto_vs_sl.yaml --only CACTO    # train only the CACTO runs
# A car grid solve takes 0.1-3 s here, so the CACTO curve is sampled every 1,000 TO episodes.
description: >-
  Dubins car, Hard Region: CACTO-SL with the shipped defaults against plain CACTO with the paper's
  schedule (25 TO episodes, then 160 updates, per iteration) up to 25,000 TO episodes.
base: ../../plugins/dubins.yaml
out: runs/studies/car_cacto_vs_sl
seeds: [0, 1, 2]
reference: CACTO-SL
variants:
  - name: CACTO-SL
    description: the shipped defaults (k_s 1000, e_update 250, K 1000 -> 15000, 95k updates)
    set: []
  - name: CACTO
    description: k_s 0, e_update 25 and K = 160; 160k updates are 25,000 TO episodes (the paper's range)
    set:
      - training.k_s=0
      - training.e_update=25
      - training.updates_per_iteration=[160]
      - training.max_updates=160000
    checkpoints: {every_episodes: 1000}
evaluation:
  region: hard
  warm_start: both
  checkpoints: {every_episodes: 250}    # one curve point per CACTO-SL iteration
