# The UR5 arm from example-robot-data (needs `pip install 'cacto[robots]'`): six revolute joints,
# gravity, torque limits from the URDF (150 N·m for the first three joints, 28 N·m for the wrist).
# The reference's task, reduced to the plane the end-effector cost sees today: bring tool0's (x, y)
# to (0, 0.425) past an obstacle in front of the base. (The reference prices a 3-D target and three
# ellipsoids; the surfaces of its two side ellipsoids pass through the target itself, so they are
# left out here.)
system:
  name: ur5
task:
  dt: 0.01
  horizon: 100                 # T: 1 s episodes (the reference's dt and horizon)
  integrator: semi_implicit_euler
cost:
  name: reach_avoid
  goal: [0.0, 0.425]
  obstacles:
    - {center: [0.0, 0.25], a: 0.5, b: 0.2}
  w_d: 100.0
  w_p: 5.0e+5
  w_ob: 5.0e+6
  w_u: 1.0
  alpha: 50.0
  alpha2: 50.0
  c: 0.1
  c_prime: 0.1
  scale: 1.0e-5
to:
  # fatrop's watchdog on, as when this config's published results were made (the default is off:
  # docs/robust-to.md, "Solves that never return").
  watchdog: true
  max_iter: 1000
  # The URDF's torque limits as bounds of the NLP (the cost's penalty alone does not hold them).
  control_bounds: hard
  # One stage's dynamics and costs, with the derivatives the solver takes, compiled to C: about
  # 2 minutes once per machine, then solves ~10x faster than interpreted (docs/performance.md).
  codegen: auto
  # Without a C compiler a solve runs interpreted, up to a minute or more on a loaded 2-core machine.
  max_seconds: 600.0
  # fatrop's filter otherwise accepts iterates 1e4 times as infeasible as the naive guess: on the
  # arm a few steps then reach torques 50x the limits and the line search fails (fatrop flag 4).
  max_violation_factor: 10.0
  # A naive solve that still fails is solved again from the zero-control rollout (a feasible guess).
  rollout_retry: true
training:
  # Every episode starts at t = 0, so each worker builds one solver (one per horizon length).
  full_horizon_fraction: 1.0
  # A short run; the reference trained the UR5 only briefly too (5 episodes per iteration).
  e_update: 10
  updates_per_iteration: [200, 300]
  max_updates: 500
  batch_size: 64
  buffer_size: 32768
  td_steps: 25
  checkpoint_every: 250
executor:
  workers: 2
