# A 3D lander with mass, closed by a 7->[32,32,32]->4 SIREN (2,500 parameters, the size of
# the paper's comet G&CNET). Nondimensional units. Random but fixed weights
# (make_weights.py, seed 2): the benchmark case of bench/expand.py.
name: siren_lander3d
description: 3D lander with a 2,500-parameter SIREN G&CNET correction; event at altitude z = 0.05.
state: [x, y, z, vx, vy, vz, m]
parameters: {g: 1.0, kp: 0.8, kd: 1.6, vdes: -0.3, c: 0.05, h: 0.05}
networks:
  u:
    inputs: [x, y, z, vx, vy, vz, m]
    hidden: [32, 32, 32]
    outputs: 4
    activation: sin
    omega0: 30
    input_bounds: [[-1, 1], [-1, 1], [0, 2], [-1, 1], [-1, 1], [-1, 0.5], [0.5, 1.0]]
    weights: weights/u.h5
dynamics:
  x: vx
  y: vy
  z: vz
  vx: -kp*x - kd*vx + 0.2*tanh(u[0])/m
  vy: -kp*y - kd*vy + 0.2*tanh(u[1])/m
  vz: -kd*(vz - vdes) + 0.2*tanh(u[2])/m
  m: -c*(1 + 0.5*tanh(u[3]))
initial_state: {x: 0.4, y: -0.2, z: 1.0, vx: 0.1, vy: 0.05, vz: -0.5, m: 1.0}
event:
  expression: z - h
  direction: decreasing
  t_max: 20.0
expansion: {variables: [x, y, vx, vy], order: 4}
uncertainty:
  x: {distribution: uniform, half_width: 0.005}
  y: {distribution: uniform, half_width: 0.005}
  vx: {distribution: uniform, half_width: 0.002}
  vy: {distribution: uniform, half_width: 0.002}
