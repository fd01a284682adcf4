# A point mass falling in a Kepler field onto a sphere of radius R (heyoka.py's
# "Map inversion and event sensitivities" tutorial). Units: GM = 1, R = 1.
# The ETTs map deviations of the initial state to the impact state and the impact time.
name: kepler_sphere
description: Point mass in a Kepler field, impact on the sphere x^2 + y^2 = R^2.
state: [x, y, vx, vy]
parameters: {mu: 1.0, R: 1.0}
definitions:
  r: sqrt(x**2 + y**2)
dynamics:
  x: vx
  y: vy
  vx: -mu*x/r**3
  vy: -mu*y/r**3
initial_state: {x: 0.1, y: 2.3, vx: 0.4, vy: 0.1}
event:
  expression: x**2 + y**2 - R**2
  direction: decreasing
  t_max: 10.0
expansion: {variables: [x, y, vx, vy], order: 4}
outputs: [x, y, vx, vy, t]
uncertainty:
  x: {distribution: normal, std: 0.01}
  y: {distribution: normal, std: 0.01}
  vx: {distribution: uniform, half_width: 0.01}
  vy: {distribution: uniform, half_width: 0.01}
settings:
  validate: {samples: 20000, plot_axes: [x, y]}
