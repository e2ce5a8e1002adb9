# The URDF robot of the docs' tutorial (docs/plugins.md): a planar two-link arm from two_link.urdf,
# its tip brought to (0, 1.5). A URDF of your own is given by its absolute path, so from the
# repository root run, e.g.:
#   cacto solve examples/urdf-robot/two_link.yaml --set system.urdf=$PWD/examples/urdf-robot/two_link.urdf --x0 0,0,0,0
system:
  name: urdf
  urdf: /absolute/path/to/two_link.urdf   # replaced by --set system.urdf=... above
  joints: [shoulder, elbow]
  end_effector: tip
task:
  dt: 0.05
  horizon: 60                  # 3 s episodes
  integrator: rk4
cost:
  name: reach_avoid
  goal: [0.0, 1.5]
  obstacles: []
training:
  e_update: 20
  updates_per_iteration: [200]
  max_updates: 400
