# A planar lander closed by a SIREN guidance & control network (the neural path of ett end
# to end). Nondimensional units (g = 1). The network's weights are random but fixed: drawn
# with the paper's SIREN initialisation by make_weights.py (seed 1), not trained; the case
# exercises a neural right-hand side, not a particular policy.
name: siren_lander
description: Planar lander with a SIREN G&CNET correction; event at touchdown altitude z = 0.05.
state: [x, z, vx, vz]
parameters: {g: 1.0, kp: 0.8, kd: 1.6, vdes: -0.3, h: 0.05}
networks:
  u:
    inputs: [x, z, vx, vz]
    hidden: [16, 16]
    outputs: 2
    activation: sin
    omega0: 30
    input_bounds: [[-1, 1], [0, 2], [-1, 1], [-1, 0.5]]
    weights: weights/u.h5
definitions:
  thrust_z: g - kd*(vz - vdes) + 0.2*tanh(u[1])
dynamics:
  x: vx
  z: vz
  vx: -kp*x - kd*vx + 0.2*tanh(u[0])
  vz: -g + thrust_z
initial_state: {x: 0.4, z: 1.0, vx: 0.1, vz: -0.5}
event:
  expression: z - h
  direction: decreasing
  t_max: 20.0
expansion: {variables: [x, z, vx, vz], order: 4}
uncertainty:
  x: {distribution: normal, std: 0.005}
  z: {distribution: normal, std: 0.005}
  vx: {distribution: uniform, half_width: 0.005}
  vz: {distribution: uniform, half_width: 0.005}
