# The classical Lotka-Volterra optimal hunting problem of heyoka.py's tutorial "Optimal
# Control of the Lotka-Volterra equations": steer (x, y) from (10, 10) to (10, 4) in minimum
# time with hunting u in [0, 1]. Pontryagin: H = lx*fx + ly*fy - 1 (the dynamics of the
# states and costates are Hamilton's equations of H), u = 1 where the switching function
# S = dH/du > 0, and H = 0 at the free final time. ett solves the two-point boundary-value
# problem by single shooting and expands the first switch (the start of the first hunting
# season) in the initial populations, costates re-solved to first order and beyond.
# Reference (the tutorial): t_f = 29.107, switches at t = 3.546, 9.121, ...
name: lv_classical
description: Classical LV time-optimal hunting (heyoka.py tutorial); ETTs of the first switch.
state: [x, y, lx, ly]
parameters: {p0: 1.1, p1: 0.2, p2: 0.1, p3: 0.4, p4: 0.03, p5: 0.03, xt: 10.0, yt: 4.0}
controls:
  u: {switching_function: -(p4*x*lx + p5*y*ly), when_positive: 1.0, when_negative: 0.0}
definitions:
  fx: p0*x - p1*x*y - p4*x*u
  fy: p2*x*y - p3*y - p5*y*u
hamiltonian:
  coordinates: [x, y]
  momenta: [lx, ly]
  expression: lx*fx + ly*fy - 1
initial_state: {x: 10.0, y: 10.0, lx: -0.479, ly: -0.5}   # costates: guesses, solved by shooting
boundary_conditions:
  unknowns: [lx, ly]
  final_time: {guess: 29.0}
  conditions: [x - xt, y - yt, lx*fx + ly*fy - 1]
event: {switch: u, occurrence: 1}
expansion: {variables: [x, y], order: 4}
outputs: [x, y, lx, ly, t]
uncertainty:
  x: {distribution: normal, std: 0.1}
  y: {distribution: normal, std: 0.1}
settings:
  validate: {samples: 2000, plot_axes: [x, y]}
