# CACTO-SL on the Dubins car (state x, y, theta, v, a; controls heading rate and jerk), reach-avoid.
system:
  name: dubins
task:
  dt: 0.05
  horizon: 500                 # T: 25 s episodes
  sampling_low: [-15.0, -15.0, -3.141592653589793, -10.0, -3.0]
  sampling_high: [15.0, 15.0, 3.141592653589793, 10.0, 3.0]
  control_max: [2.0, 1.0]
cost:
  name: reach_avoid
  goal: [-7.0, 0.0]
  obstacles:
    - {center: [-2.0, 0.0], a: 6.0, b: 10.0}
    - {center: [3.0, 4.0], a: 12.0, b: 4.0}
    - {center: [3.0, -4.0], a: 12.0, b: 4.0}
  w_d: 100.0
  w_p: 5.0e+5
  w_ob: 5.0e+6
  w_u: 10.0
  alpha: 50.0
  alpha2: 5.0
  c: 0.1
  c_prime: 0.1
  scale: 1.0e-5
to:
  # fatrop's watchdog on, as when this config's published results were made (the default is off:
  # docs/robust-to.md, "Solves that never return").
  watchdog: true
  solver: fatrop               # structure-exploiting interior point; ipopt (MUMPS) is the alternative
  tol: 1.0e-6
  max_iter: 1000
training:
  e_update: 250
  # The paper's ramp 1,000 -> 15,000 updates per iteration, stopped after 9 TO phases (2,250
  # episodes, 95,000 updates; the paper went on to 170,000): docs/results.md, the car section.
  updates_per_iteration: [1000, 4000, 7000, 10000, 13000, 15000]
  max_updates: 95000
  batch_size: 64
  # T = 500 and ~90k stored transitions per phase: 65,536 held barely one phase of TO solutions.
  buffer_size: 262144
  lr_critic: 5.0e-4
  lr_actor: 1.0e-3
  tau: 1.0e-3
  td_steps: 125
  k_s: 1000.0
  # The reference uses 1e-2 L1 and L2 on the actor; measured here it drives every actor weight to
  # ~1e-4 (a zero policy) within the default run, so the default is off (docs/results.md).
  reg_l1: 0.0
  reg_l2: 0.0
  checkpoint_every: 10000
executor:
  workers: 2
