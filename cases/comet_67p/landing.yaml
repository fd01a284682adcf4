# The comet case's certified landing (issue 13, items 4 and 6): the lander of gcnet.yaml flown
# by its cloned SIREN G&CNET (weights/gc.h5, `ett train gcnet.yaml`) in the case's 2,973-mascon
# field (shape/mascons.csv; the optimal examples were generated in the 262-mascon field).
# The network's 4 outputs are mapped to the control as
#   throttle  u = 1 / (1 + exp(-gc[0]))          (gc[0] was cloned on the logit of BGOE's u*)
#   direction i = gc[1:4] / |gc[1:4]|             (cloned on BGOE's unit i* = -lambda_v/|lambda_v|)
# Event: the lander descends through 250 m above the comet's surface - the zero of the altitude
# network h (manifold.yaml, item 5: fitted to the mesh's signed distance). Its initial state is the first
# point of BGOE arc 678 (held out of training; held_out_starts.csv), 3000 s before touchdown.
name: comet_67p_landing
description: G&CNET-guided descent onto 67P's head lobe; event at 250 m above the surface (a neural manifold).
units: {t: s, x: m, y: m, z: m, vx: m/s, vy: m/s, vz: m/s, m: kg}
state: [x, y, z, vx, vy, vz, m]
parameters:
  w: 1.4070739290181356e-4     # 2 pi / (12.40396 h): within 67P's measured 12.4043 +- 0.0007 h (README)
  Tmax: 0.05                   # N (README: why not descent.yaml's 2 N)
  Isp: 300.0                   # s
  g0: 9.80665                  # m/s^2
  xt: -573.194                 # the site: face 602's centroid and unit normal
  yt: -1823.624
  zt: 1086.907
  nx: -0.2791
  ny: -0.4385
  nz: 0.8543
gravity:
  kind: mascons
  file: shape/mascons.csv
  position: [x, y, z]
  acceleration: [gx, gy, gz]
  potential: U
networks:
  gc:
    inputs: [x, y, z, vx, vy, vz, m]
    hidden: [32, 32, 32]
    outputs: 4
    activation: sin
    omega0: 30
    input_bounds: [[-2100, 1000], [-3400, -650], [480, 2520], [-1.1, 1.0], [-0.7, 1.1], [-1.0, 0.3], [90.0, 100.0]]
    weights: weights/gc.h5
  h:                           # the neural 250 m altitude manifold (manifold.yaml, item 5):
    inputs: [x, y, z]          # (signed distance to the mesh - 250 m) / 1 km
    hidden: [32, 32]
    outputs: 1
    activation: sin
    omega0: 3
    input_bounds: [[-1700, 100], [-3100, -1400], [600, 3100]]
    weights: weights/altitude.h5
definitions:
  height: nx*(x - xt) + ny*(y - yt) + nz*(z - zt)
  thr: 1/(1 + exp(-gc[0]))
  acc: Tmax*thr/(m*sqrt(gc[1]**2 + gc[2]**2 + gc[3]**2 + 1.0e-3))   # README: the 1e-3
  v_rel: sqrt(vx**2 + vy**2 + vz**2)     # the body frame is the surface's: relative velocity
dynamics:
  x: vx
  y: vy
  z: vz
  vx: gx + 2*w*vy + w**2*x + acc*gc[1]
  vy: gy - 2*w*vx + w**2*y + acc*gc[2]
  vz: gz + acc*gc[3]
  m: -Tmax*thr/(Isp*g0)
initial_state: {x: -634.0413169215095, y: -2697.193746780644, z: 2222.924427448321, vx: -0.13528946572771672,
                vy: 0.6812250121791258, vz: -0.8110259497422478, m: 99.83833933457137}
event:
  expression: h[0]             # the network's zero: 250 m above the irregular surface, descending
  direction: decreasing
  t_max: 6000.0
expansion: {variables: [x, y, z, m], order: 4}
outputs: [x, y, z, vx, vy, vz, m, t]
uncertainty:
  x: {distribution: uniform, half_width: 25.0}
  y: {distribution: uniform, half_width: 25.0}
  z: {distribution: uniform, half_width: 25.0}
  m: {distribution: uniform, half_width: 0.1}
