# Step 2b of the Lotka-Volterra case: a time-optimal policy with two hunting seasons.
# Steer the learned dynamics (learn.yaml) from the 1920 census (24,700 hares, 8,600 lynx) to
# (xt, yt) = (47.3, 27.8) thousand, within 0.1 of the model's own coexistence equilibrium, where
# x N1 = y N2 = 0 ((47.380, 27.746) for the committed network),
# in minimum time, hunting hares at a rate u in [0, umax] per year:
#     x' = x N1(x, y) - u x,    y' = y N2(x, y).
# Why this target and bound: the census lies on a wide cycle about the equilibrium, and
# stopping the cycle there means draining its amplitude. With umax = 0.2 per year one season
# cannot drain enough, so the optimum (Pontryagin's conditions, solved by single shooting)
# alternates: no hunting for 1.90 years, hunting to 7.99, no hunting to 12.26, hunting to the
# final time 16.94. (With umax = 0.5, one season suffices and reaches it in 4.90 years.)
# A multistart of the shooting from 24 costate directions x 14 final-time guesses finds no
# other extremal (tests/test_lv_seasons.py checks a smaller multistart).
# H = lx (x N1 - u x) + ly y N2 - 1; u = umax where S = -lx x > 0, else 0; H = 0 at the free tf.
# This file expands the start of the first season (the 1st switch of u); seasons_2.yaml is the
# same problem at the start of the second season (the 3rd switch). Units: years since 1920,
# thousands of animals.
name: lotka_volterra_seasons_1
description: Two-season time-optimal hunting on the learned LV dynamics; ETTs of the start of season 1.
units: {t: year since 1920, x: thousand hares, y: thousand lynx, umax: per year}
state: [x, y, lx, ly]
parameters: {umax: 0.2, xt: 47.3, yt: 27.8}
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
initial_state: {x: 24.7, y: 8.6, lx: 0.18, ly: 0.86}   # costates: guesses, solved by shooting
boundary_conditions:
  unknowns: [lx, ly]
  final_time: {guess: 17.0}
  conditions:                            # at the final time
    - x - xt
    - y - yt
    - lx*(x*N[0] - u*x) + ly*y*N[1] - 1   # H = 0: the final time is free
event: {switch: u, occurrence: 1}        # season k starts at switch 2k-1
expansion: {variables: [x, y], order: 4}
outputs: [t, x, y, ly]     # lx vanishes at the switch (S = -lx x = 0)
uncertainty:
  x: {distribution: normal, std: 0.030}   # 30 hares
  y: {distribution: normal, std: 0.020}   # 20 lynx
settings:
  validate: {samples: 2000, plot_axes: [x, y]}
