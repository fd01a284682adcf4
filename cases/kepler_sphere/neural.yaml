# case.yaml with a *neural* event manifold: the same point mass in a Kepler field, the event
# the zero (descending) of a tanh network h fitted to sqrt(x^2 + y^2) - R, the signed distance
# to the sphere (ettcli.generators.sampled, kind: function). The network's ETTs are compared with
# case.yaml's analytic-surface ETTs in tests/test_neural_event.py, where the bound on their
# difference is the fit error at the event divided by the speed across the surface.
# The weights (weights/sphere.h5) were made by `ett train cases/kepler_sphere/neural.yaml`
# (the training block below; ~2 minutes on 2 shared cores), which writes the training pairs
# first (data/sphere.h5, not committed: it is remade from the spec).
name: kepler_sphere_neural
description: Point mass in a Kepler field; impact on the sphere r = R as the zero of a fitted network.
state: [x, y, vx, vy]
parameters: {mu: 1.0, R: 1.0}
definitions:
  r: sqrt(x**2 + y**2)
networks:
  h:
    inputs: [x, y]
    hidden: [32, 32]
    outputs: 1
    activation: tanh
    input_bounds: [[-0.2, 1.6], [-0.4, 2.6]]   # a box around the whole nominal trajectory
    weights: weights/sphere.h5
dynamics:
  x: vx
  y: vy
  vx: -mu*x/r**3
  vy: -mu*y/r**3
initial_state: {x: 0.1, y: 2.3, vx: 0.4, vy: 0.1}
event:
  expression: h[0]        # ~ r - R: the network's zero is the sphere
  direction: decreasing
  t_max: 10.0
expansion: {variables: [x, y, vx, vy], order: 4}
outputs: [x, y, vx, vy, t]
uncertainty:
  x: {distribution: normal, std: 0.01}
  y: {distribution: normal, std: 0.01}
  vx: {distribution: uniform, half_width: 0.01}
  vy: {distribution: uniform, half_width: 0.01}
training:
  mode: cloning
  data:
    file: data/sphere.h5
    generator:
      kind: function
      expression: sqrt(x**2 + y**2) - R
      points: 20000
      keep: [-0.5, 1.6]      # 0.5 <= r <= 2.6: away from the origin, where r has a kink
      seed: 1
  epochs: 200
  batch_size: 512
  learning_rate: 0.003
  lr_decay: 0.98
  validation_fraction: 0.1
settings:
  validate: {samples: 20000, plot_axes: [x, y]}
