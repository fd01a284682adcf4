# The neural event manifold of the comet landing (issue 13, item 5): the event is the zero,
# descending, of a network h fitted to the lander's altitude over 67P minus 250 m (the
# signed distance to the 1,828-triangle mesh, negative inside, minus 250 m, in km), so
# that the ETTs map the release state to the state where the lander passes 250 m altitude.
# The dynamics are descent.yaml's (mascon gravity in the rotating body frame, thrust, mass)
# with a *fixed* throttle: 5 % of Tmax = 2 N along the site's inward normal (a ballistic
# release from rest drifts sideways and never comes down within hours: the centrifugal
# term w^2 r is a third of gravity 3 km from the spin axis). The G&CNET that will fly the
# real descent is another item (4); this case exercises the event network alone.
# The network's weights (weights/altitude.h5) come from `ett train cases/comet_67p/manifold.yaml`
# (the training block below: the pairs are sampled from the mesh first, data/altitude.h5,
# ~3 minutes; then Adam, ~5 minutes, on 2 shared cores). Its error against the mesh's true
# distance (11.9 m rms, 51.6 m max over the region; 21 m rms at 250 m) is in README.md
# (cases/comet_67p/manifold_fit.py; tests/test_neural_event.py checks it).
name: comet_67p_manifold
description: Lander in 67P's rotating frame with fixed thrust; event where the fitted altitude network crosses 250 m.
units: {t: s, x: m, y: m, z: m, vx: m/s, vy: m/s, vz: m/s, m: kg}
state: [x, y, z, vx, vy, vz, m]
parameters:
  w: 1.4070739290181356e-4     # 2 pi / (12.40396 h): within 67P's measured 12.4043 +- 0.0007 h (README)
  Tmax: 2.0                    # N
  Isp: 300.0                   # s
  g0: 9.80665                  # m/s^2
  u: 0.05                      # throttle: 0.1 N, 1e-3 m/s^2 on 100 kg (5x the local gravity)
  ix: 0.2791                   # thrust direction: the site's inward normal -(-0.2791, -0.4385, 0.8543)
  iy: 0.4385
  iz: -0.8543
gravity:
  kind: mascons
  file: shape/mascons.csv
  position: [x, y, z]
  acceleration: [gx, gy, gz]
  potential: U
networks:
  h:                           # (signed distance to the surface - 250 m) / 1 km
    inputs: [x, y, z]
    hidden: [32, 32]
    outputs: 1
    activation: sin            # SIREN; omega0 = 3, not 30: the distance is smooth on the box's scale
    omega0: 3                  # (tanh, same training: validation rms 14.7 m instead of 11.6 m)
    input_bounds: [[-1700, 100], [-3100, -1400], [600, 3100]]   # region of interest (m): the release point, the descent, the site
    weights: weights/altitude.h5
dynamics:
  x: vx
  y: vy
  z: vz
  vx: gx + 2*w*vy + w**2*x + Tmax*u*ix/m
  vy: gy - 2*w*vx + w**2*y + Tmax*u*iy/m
  vz: gz + Tmax*u*iz/m
  m: -Tmax*u/(Isp*g0)
initial_state: {x: -1131.3505, y: -2700.5895, z: 2795.5302, vx: 0.0, vy: 0.0, vz: 0.0, m: 100.0}
event:
  expression: h[0]             # altitude - 250 m (in km), as the network has it
  direction: decreasing
  t_max: 3600.0
expansion: {variables: [x, y, z, m], order: 2}
outputs: [x, y, z, vx, vy, vz, m, t]
uncertainty:
  x: {distribution: uniform, half_width: 25.0}
  y: {distribution: uniform, half_width: 25.0}
  z: {distribution: uniform, half_width: 25.0}
  m: {distribution: uniform, half_width: 0.1}
training:
  mode: cloning
  data:
    file: data/altitude.h5
    generator:
      kind: surface_distance
      vertices: shape/vertices.csv
      triangles: shape/triangles.csv
      offset: 250.0            # m: the event's altitude
      scale: 1000.0            # the target in km
      keep: [-0.25, 4.75]      # altitudes 0 - 5 km (points inside the body are not kept)
      points: 30000
      seed: 1
  epochs: 80
  batch_size: 256
  learning_rate: 0.003
  lr_decay: 0.96
  validation_fraction: 0.1
settings:
  validate: {samples: 2000, plot_axes: [x, y, z]}
