# A simple pendulum released at a wide, uncertain amplitude: the time and speed at its first
# crossing of the vertical. Units: g / L = 1. The period of a pendulum depends strongly on its
# amplitude (it diverges at theta = pi), so over theta0 in [0.6, 2.2] a single order-4 map is
# off by more than 10% of the output's spread; `ett expand --split 0.01` (or settings.splitting)
# splits the box until each piece meets the tolerance (tests/test_splitting.py).
name: pendulum_wide
description: Pendulum from a wide uncertain amplitude to its first crossing of theta = 0.
state: [theta, omega]
parameters: {w2: 1.0}
dynamics:
  theta: omega
  omega: -w2*sin(theta)
initial_state: {theta: 1.4, omega: 0.0}
event:
  expression: theta
  direction: decreasing
  t_max: 20.0
expansion: {variables: [theta, omega], order: 4}
outputs: [omega, t]
uncertainty:
  theta: {distribution: uniform, low: 0.001, high: 1.0}
  omega: {distribution: normal, std: 0.1}
settings:
  splitting: {tolerance: 0.01, mode: relative, max_depth: 10, max_boxes: 128}
