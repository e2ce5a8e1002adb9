# CACTO-SL on the planar 3-DOF manipulator (plugins/urdf/manipulator_3dof.urdf; needs the robots
# extra, `pip install 'cacto[robots]'`): three 10 m, 0.5 kg links with the shoulder at (-7, 0),
# torques of at most 200 N·m. The end effector (the tip of the last link) must reach (-20, 0) past
# the double integrator's three obstacles. Task values are the reference implementation's (dt, T,
# sampling box q ∈ [-π, π], q̇ ∈ [-π/4, π/4], target, obstacles, w_u = 1, alpha2 = 50); the training
# schedule is shorter than the reference's (docs/results.md says how it was chosen).
system:
  name: manipulator_3dof
task:
  dt: 0.05
  horizon: 100                 # T: 5 s episodes
  integrator: semi_implicit_euler
cost:
  name: reach_avoid
  goal: [-20.0, 0.0]
  obstacles:
    - {center: [-2.0, 0.0], a: 6.0, b: 10.0}
    - {center: [3.0, 4.0], a: 12.0, b: 4.0}
    - {center: [3.0, -4.0], a: 12.0, b: 4.0}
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
  solver: fatrop
  tol: 1.0e-6
  # The URDF's 200 N·m as bounds of the NLP: the cost's (u/u_max)^10 penalty is ~1e-5 per node at
  # the limit against ~0.4 of effort, so with it alone solutions used up to 3.5x the limit.
  control_bounds: hard
  # One stage's dynamics and costs compiled to C (once per machine, ~6 s), so each of the 100
  # horizons a run solves builds in milliseconds instead of ~1 s (docs/performance.md).
  codegen: auto
  # Measured on the `joints` region: converged solves take at most ~370 iterations and 7 s on a
  # loaded 2-core machine; the few that never return are cut at 20 s instead of 60.
  max_iter: 500
  max_seconds: 20.0
  # The TO solutions themselves swing the light outer links fast (99th percentile of |q̇_wrist|
  # 11 rad/s, 14× the sampling box's π/4; docs/results.md): at the default 10× a policy that
  # imitates them is taken for diverged. 40× (31 rad/s, 8,000 N·m) still catches blow-ups.
  warm_start_limit: 40.0
  # fatrop's filter otherwise accepts iterates 1e4 times as infeasible as the naive guess: on the
  # arm a few steps then reach torques 50x the limits and the line search fails (fatrop flag 4).
  max_violation_factor: 10.0
  # A naive solve that still fails is solved again from the zero-control rollout (a feasible guess).
  rollout_retry: true
training:
  # The reference's schedule (200 episodes per iteration, 17 iterations, 380,000 updates) would take
  # most of a day here; this keeps its step sizes and scales the run to about 20 minutes.
  e_update: 100
  updates_per_iteration: [1000, 3000, 5000, 7000, 9000]
  max_updates: 25000
  batch_size: 64               # the reference's
  buffer_size: 65536
  lr_critic: 5.0e-4
  lr_actor: 1.0e-3
  tau: 1.0e-3
  td_steps: 50                 # L = T/2, the reference's
  k_s: 1000.0
  checkpoint_every: 5000
networks:
  # u_max·tanh: the policy's torques stay within the 200 N·m limits, so its rollouts cannot spin
  # the arm up without bound.
  actor_output: tanh
executor:
  workers: 2
