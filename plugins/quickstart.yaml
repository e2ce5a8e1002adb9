# Fast preset (minutes on a laptop): the double integrator with a short horizon, few TO episodes and
# few updates. For smoke tests and the quickstart; use double_integrator.yaml for real results.
system:
  name: double_integrator
task:
  horizon: 60
cost:
  name: reach_avoid
to:
  # fatrop's watchdog on, as when this config's published results were made (the default is off:
  # docs/robust-to.md, "Solves that never return").
  watchdog: true
  max_iter: 300
training:
  e_update: 20
  updates_per_iteration: [100, 200]
  max_updates: 300
  batch_size: 64
  buffer_size: 8192
  td_steps: 10
  checkpoint_every: 100
networks:
  critic_hidden: [32, 32, 64, 64]
  actor_hidden: [64, 64]
executor:
  workers: 2
