# CACTO-SL on the planar double integrator (point mass from urdf/point_mass.urdf), reach-avoid task.
# Defaults of the reference implementation; every key not listed here takes its default.
system:
  name: double_integrator
task:
  dt: 0.05
  horizon: 200                 # T: 10 s episodes
  sampling_low: [-15.0, -15.0, -6.0, -6.0]
  sampling_high: [15.0, 15.0, 6.0, 6.0]
  control_max: [2.0, 2.0]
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
  e_update: 200
  # Share of the episodes started at t = 0. The reference starts every episode at a uniform step in
  # 1 … T−1, which leaves the first second of the horizon, where evaluation starts, with ~1 % of the
  # stored nodes (docs/results.md); 0 restores that sampling.
  full_horizon_fraction: 0.5
  updates_per_iteration: [1000, 4000, 7000, 10000, 13000, 16000]
  max_updates: 50000
  batch_size: 128
  buffer_size: 65536
  lr_critic: 5.0e-4
  lr_actor: 1.0e-3
  tau: 1.0e-3
  td_steps: 50
  # Sobolev weight (0 is plain CACTO). 10 rather than the paper's 1000: over 3 seeds the k_s sweep
  # (examples/studies/di_ks_sweep.yaml, docs/results.md) ends at Hard-Region means 20.2-21.7 with 10
  # against 23.5-74.1 with 1000.
  k_s: 10.0
  # Every policy-warm-started TO problem is solved again from the naive warm start and the cheaper
  # solution kept: over 5 seeds (examples/studies/di_naive_challenger.yaml, docs/results.md) the
  # Hard-Region mean ends at -23.6 ... -6.6 (median -14.5, 6 points worse than naive) against
  # -3.2 ... 40.6 (median 21.2, 27 worse) without it.
  compare_naive: 1.0
  # The reference uses 1e-2 L1 and L2 on the actor; measured here it drives every actor weight to
  # ~1e-4 (a zero policy) within the default run, so the default is off (docs/results.md).
  reg_l1: 0.0
  reg_l2: 0.0
  checkpoint_every: 5000
networks:
  critic_type: sine
  critic_hidden: [64, 64, 128, 128]
  # SIREN frequency. The reference's 30 leaves the critic unable to fit the TO values on this task
  # (value loss 4e3 vs 1.4e2 with 10 after the default run, docs/results.md).
  omega0: 10.0
  actor_hidden: [256, 256]
executor:
  workers: 2
