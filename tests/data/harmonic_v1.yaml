name: harmonic
state:
- x
- v
parameters:
  k: 2.5
dynamics:
  x: v
  v: -k*x
initial_state:
  x: 0.3
  v: 1.1
event:
  expression: v
  direction: decreasing
  t_max: 10.0
expansion:
  variables:
  - x
  - v
  - k
  order: 4
uncertainty:
  x:
    distribution: normal
    std: 0.01
  v:
    distribution: uniform
    half_width: 0.02
