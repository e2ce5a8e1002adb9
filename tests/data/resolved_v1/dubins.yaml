system:
  name: dubins
  dt: 0.05
  horizon: 500
  sampling_low:
  - -15.0
  - -15.0
  - -3.141592653589793
  - -10.0
  - -3.0
  sampling_high:
  - 15.0
  - 15.0
  - 3.141592653589793
  - 10.0
  - 3.0
  control_max:
  - 2.0
  - 1.0
cost:
  name: reach_avoid
  goal:
  - -7.0
  - 0.0
  obstacles:
  - center:
    - -2.0
    - 0.0
    a: 6.0
    b: 10.0
  - center:
    - 3.0
    - 4.0
    a: 12.0
    b: 4.0
  - center:
    - 3.0
    - -4.0
    a: 12.0
    b: 4.0
  w_d: 100.0
  w_p: 500000.0
  w_ob: 5000000.0
  w_u: 10.0
  alpha: 50.0
  alpha2: 5.0
  c: 0.1
  c_prime: 0.1
  scale: 1.0e-05
to:
  solver: fatrop
  tol: 1.0e-06
  max_iter: 1000
  print_level: 0
  control_bounds: penalty
  linear_solver: mumps
  acceptable_tol: 0.0001
  max_seconds: 60.0
  solver_cache_mb: 768
  fallback: naive
  warm_start_limit: 10.0
training:
  e_update: 250
  full_horizon_fraction: 0.5
  updates_per_iteration:
  - 1000
  - 4000
  - 7000
  - 10000
  - 13000
  - 16000
  - 19000
  - 22000
  - 25000
  - 28000
  - 31000
  - 34000
  - 37000
  max_updates: 200000
  batch_size: 64
  buffer_size: 65536
  lr_critic: 0.0005
  lr_actor: 0.001
  tau: 0.001
  td_steps: 125
  monte_carlo: false
  k_s: 1000.0
  reg_l1: 0.0
  reg_l2: 0.0
  prioritized: false
  prioritized_alpha: 0.6
  prioritized_beta: 0.4
  prioritized_epsilon: 1.0e-06
  checkpoint_every: 10000
  device: cpu
  seed: 0
networks:
  critic_type: sine
  critic_hidden:
  - 64
  - 64
  - 128
  - 128
  omega0: 10.0
  actor_hidden:
  - 256
  - 256
  actor_output: linear
  embed_angles: true
executor:
  workers: 2
evaluation:
  regions: {}
  rollout_points: 6
