# Step 2 of the binary-asteroid case: the landing dispersion of a Juventas-like cubesat on
# Dimorphos, on the learned Hamiltonian neural ODE of learn.yaml (H = H_CR3BP + s N(q), the
# same 941-parameter SIREN). A ballistic descent released 335 m from Dimorphos' centre, on
# the side facing the primary, reaches the event sphere of radius 180 m about Dimorphos
# after 68 minutes (the nominal was designed by integrating backwards 0.6 time units from a
# landing point in the direction (-0.6, 0.6, 0.5) with an inward speed of 4.4 cm/s). ETTs at
# order 4 w.r.t. the initial x and y; uncertainty uniform +-3.5 m in each. Units: length
# 1.19 km, time 6830 s (the rotating frame's 1/n); 1190 converts lengths to metres.
name: binary_asteroid_land
description: Ballistic landing on Dimorphos on a learned neural Hamiltonian; dispersion on the 180 m sphere.
units: {t: 6830 s, x: 1.19 km, y: 1.19 km, z: 1.19 km}
state: [x, y, z, px, py, pz]
parameters:
  mu: 0.007962962962962963
  s: 0.01
  R: 0.15126050420168066        # 180 m: the event sphere about Dimorphos
networks:
  N:
    inputs: [x, y, z]
    hidden: [20, 20, 20]
    outputs: 1
    activation: sin
    omega0: 3
    input_bounds: [[0.0, 2.0], [-1.0, 1.0], [-1.0, 1.0]]
    weights: weights/n_theta.h5
definitions:
  r1: sqrt((x + mu)**2 + y**2 + z**2)
  r2: sqrt((x - 1 + mu)**2 + y**2 + z**2)
hamiltonian:
  coordinates: [x, y, z]
  momenta: [px, py, pz]
  expression: 0.5*(px**2 + py**2 + pz**2) + y*px - x*py - (1 - mu)/r1 - mu/r2 + s*N[0]
initial_state: {x: 0.735052794632, y: 0.043263402777, z: 0.10566558896,
                px: 0.318446220869, py: 1.03501762057, pz: 0.0341075189642}
event:
  expression: (x - 1 + mu)**2 + y**2 + z**2 - R**2
  direction: decreasing
  t_max: 2.0
expansion: {variables: [x, y], order: 4}
outputs: [x, y, z, px, py, pz, t]
uncertainty:
  x: {distribution: uniform, half_width: 0.0029411764705882353}   # 3.5 m
  y: {distribution: uniform, half_width: 0.0029411764705882353}
settings:
  validate: {samples: 5000, plot_axes: [x, y, z], plot_color: deviation, plot_scale: 1190.0, plot_unit: m}
