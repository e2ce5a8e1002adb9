# Swing-up of a damped pendulum (plugin cacto-pendulum): bring the pole tip from anywhere to the top.
# The torque bound (5 N·m) is below m·g·l (9.81 N·m), so from near the bottom the pole must be pumped
# up in several swings; naive TO from rest tends to end in a poor local minimum.
#   pip install ./examples/plugin-pendulum
#   cacto systems                      # lists pendulum and tip_target
system:
  name: pendulum
  mass: 1.0
  length: 1.0
  gravity: 9.81
  damping: 0.1
task:
  dt: 0.05
  horizon: 100                 # 5 s episodes
  integrator: semi_implicit_euler
  sampling_low: [-3.141592653589793, -6.0]
  sampling_high: [3.141592653589793, 6.0]
  control_max: [5.0]          # N·m, below m·g·l = 9.81 N·m
cost:
  name: tip_target
  goal: [0.0, 1.0]             # the pole tip straight up
  w_p: 1.0
  w_u: 0.01
  w_T: 10.0
  scale: 1.0
to:
  max_iter: 500
training:
  e_update: 50
  updates_per_iteration: [500, 1000, 2000, 3000]
  max_updates: 6000
  batch_size: 128
  buffer_size: 32768
  td_steps: 20
  k_s: 10.0
  checkpoint_every: 1000
networks:
  critic_hidden: [64, 64, 128, 128]
  actor_hidden: [128, 128]
executor:
  workers: 2
