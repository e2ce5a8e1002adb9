system:
  name: single_integrator_1d
  mesh: 0.25
task:
  dt: 0.05
  horizon: 20
  integrator: null
  substeps: null
  sampling_low:
  - -5.0
  sampling_high:
  - 5.0
  state_scale: null
  control_max:
  - 5.0
  evaluation_states: null
  regions: {}
cost:
  name: three_minima
  centers:
  - -3.0
  - 0.0
  - 3.0
  depths:
  - 1.0
  - 2.0
  - 3.0
  width: 0.7
  bowl: 0.05
  w_u: 0.1
  scale: 1.0
to:
  solver: fatrop
  tol: 1.0e-08
  max_iter: 500
  print_level: 0
  control_bounds: penalty
  linear_solver: mumps
  acceptable_tol: 0.0001
  max_seconds: 60.0
  solver_cache_mb: 768
  fallback: naive
  warm_start_limit: 10.0
training:
  e_update: 6
  full_horizon_fraction: 0.5
  biased_sampling: 0.0
  biased_candidates: 4
  biased_score: disagreement
  compare_naive: 0.0
  updates_per_iteration:
  - 15
  - 25
  max_updates: 40
  batch_size: 16
  buffer_size: 100
  lr_critic: 0.0005
  lr_actor: 0.001
  lr_schedule: constant
  lr_final: 0.1
  tau: 0.001
  td_steps: 5
  monte_carlo: false
  k_s: 10.0
  reg_l1: 0.0
  reg_l2: 0.0
  prioritized: false
  prioritized_alpha: 0.6
  prioritized_beta: 0.4
  prioritized_epsilon: 1.0e-06
  checkpoint_every: 10
  device: cpu
  compile: 'false'
  seed: 5
networks:
  critic_type: sine
  critic_hidden:
  - 16
  - 16
  omega0: 10.0
  actor_hidden:
  - 16
  - 16
  actor_output: linear
  embed_angles: true
executor:
  kind: local
  workers: 1
  address: ''
  chunk: 0
evaluation:
  regions: {}
  rollout_points: 6
