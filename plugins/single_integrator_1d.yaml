# The paper's 1-D toy problem: a single integrator on a line with a cost of three local minima of
# different depth. Naive TO from different x0 ends in three basins; CACTO-SL learns to reach the deepest.
system:
  name: single_integrator_1d
  mesh: 0.25                   # grid spacing of the evaluation region "line"
task:
  dt: 0.05
  horizon: 100                 # 5 s episodes
  sampling_low: [-5.0]
  sampling_high: [5.0]
  control_max: [5.0]
cost:
  name: three_minima
  centers: [-3.0, 0.0, 3.0]
  depths: [1.0, 2.0, 3.0]
  width: 0.7
  bowl: 0.05
  w_u: 0.1
  scale: 1.0
to:
  # fatrop's watchdog on, as when this config's published results were made (the default is off:
  # docs/robust-to.md, "Solves that never return").
  watchdog: true
  tol: 1.0e-8
  max_iter: 500
training:
  e_update: 100
  updates_per_iteration: [500, 1000, 2000, 3000]
  max_updates: 6000
  batch_size: 128
  buffer_size: 32768
  td_steps: 20
  k_s: 10.0
  checkpoint_every: 1000
executor:
  workers: 2
