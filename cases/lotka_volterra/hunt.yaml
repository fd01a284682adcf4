# Step 2 of the Lotka-Volterra case: a time-optimal hunting policy on the learned dynamics.
# Steer the populations from the 1920 census (24,700 hares, 8,600 lynx) to the target
# (xt, yt) in minimum time, hunting hares at a rate u in [0, umax] per year:
#     x' = x N1(x, y) - u x,    y' = y N2(x, y)      (N: the network learned in learn.yaml).
# Pontryagin: H = lx (x N1 - u x) + ly y N2 - 1; the states and costates (lx, ly) follow
# Hamilton's equations of H; u = umax where the switching function dH/du = -lx x > 0, else
# 0 (bang-bang: hunting seasons); H = 0 at the free final time. ett solves this two-point
# boundary-value problem by single shooting, then expands the start of the first hunting
# season (the first zero of the switching function) to order 4 in the census counts, the
# optimal costates and final time re-solved with them through the inverted boundary map.
# Units: time in years since 1920, populations in thousands of animals.
name: lotka_volterra_hunt
description: Time-optimal hunting on the learned LV dynamics; ETTs of the optimal start of hunting.
units: {t: year since 1920, x: thousand hares, y: thousand lynx, umax: per year}
state: [x, y, lx, ly]
parameters: {umax: 0.5, xt: 20.0, yt: 20.0}
networks:
  N:
    inputs: [x, y]
    hidden: [2, 2]
    outputs: 2
    activation: tanh
    input_bounds: [[0, 80], [0, 60]]
    weights: weights/lv_net.h5
controls:
  u: {switching_function: -lx*x, when_positive: umax, when_negative: 0.0}
hamiltonian:
  coordinates: [x, y]
  momenta: [lx, ly]
  expression: lx*(x*N[0] - u*x) + ly*y*N[1] - 1
initial_state: {x: 24.7, y: 8.6, lx: 0.16, ly: -0.13}   # costates: guesses, solved by shooting
boundary_conditions:
  unknowns: [lx, ly]
  final_time: {guess: 6.0}
  conditions:                            # at the final time
    - x - xt
    - y - yt
    - lx*(x*N[0] - u*x) + ly*y*N[1] - 1   # H = 0: the final time is free
event: {switch: u, occurrence: 1}
expansion: {variables: [x, y], order: 4}
outputs: [t, x, y, ly]     # lx vanishes at the switch (S = -lx x = 0)
uncertainty:
  x: {distribution: normal, std: 0.030}   # 30 hares
  y: {distribution: normal, std: 0.020}   # 20 lynx
settings:
  validate: {samples: 2000, plot_axes: [x, y]}
