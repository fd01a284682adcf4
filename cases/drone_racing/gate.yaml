# The drone-racing case (issue 14), closed loop: the Bebop quadcopter of case.yaml (the same
# model; units, frames and sources are documented there) with its commands u1..u4 given by
# a G&CNET, a SIREN 16->[32,32,32]->4 (2,788 parameters) cloned from the energy-optimal
# trajectories of `ett generate case.yaml` (data/optimal.h5). The network's
# outputs are the commands in [-1, 1] (not clipped: the data span |u| <= 0.26).
#
# STATUS: weights/gcnet.h5 is trained by ett alone: cloning, then DAgger rounds (OCP labels on the
# states the closed loop visits: `ett train gate.yaml --training dagger.yaml`, whose network is
# weights/gcnet_dagger.h5), then closed-loop training on the gate outcome (the training block
# below: `ett train gate.yaml`, whose network is weights/gcnet_gate.h5), since cloning the optimal
# trajectories alone misses the gate (README.md: a 300-epoch plain cloning run missed 9 of 50
# held-out starts), then the same closed-loop training with a penalty on the outcome's curvature
# in the start (`ett train gate.yaml --training smooth.yaml`), without which no single order-4
# map of the crossing holds over the ETT box. `DRONE_TRAIN=1 make drone` remakes all three
# networks; their held-out figures are in README.md.
# The event: crossing the gate plane x = gx (centre (0, 0, 0), normal +x) in +x.
name: drone_racing_gate
description: Bebop quadcopter closed by a cloned SIREN G&CNET, crossing a racing gate.
units: {x: m, y: m, z: m, vx: m/s, vy: m/s, vz: m/s, phi: rad, theta: rad, psi: rad, p: rad/s, q: rad/s,
        r: rad/s, w1: rpm, w2: rpm, w3: rpm, w4: rpm, t: s}
state: [x, y, z, vx, vy, vz, phi, theta, psi, p, q, r, w1, w2, w3, w4]
parameters:
  g: 9.81                      # m/s^2, along +z (down)
  Ix: 9.06e-4                  # kg m^2
  Iy: 1.242e-3
  Iz: 2.054e-3
  kx: 1.07933887e-5            # drag, (m/s^2) / ((m/s) rpm)
  ky: 9.65250793e-6
  kz: 2.7862899e-5             # thrust loss with vertical body speed, (m/s^2) / ((m/s) rpm)
  kw: 4.36301076e-8            # thrust, (m/s^2) / rpm^2
  kh: 6.25501332e-2            # thrust change with horizontal body speed, (m/s^2) / (m/s)^2
  kp: 1.4119331e-9             # roll moment, N m / rpm^2
  kpv: -7.97101848e-3          # N m / (m/s)
  kq: 1.21601884e-9            # pitch moment, N m / rpm^2
  kqv: 1.29263739e-2           # N m / (m/s)
  kr1: 2.57035545e-6           # yaw moment, N m / rpm
  kr2: 4.10923364e-7           # N m / (rpm/s)
  krr: 8.12932607e-4           # yaw damping, N m / (rad/s)
  tau: 0.06                    # rotor time constant, s
  wmin: 3000.0                 # rotor speed at command -1, rpm
  wmax: 12000.0                # rotor speed at command +1, rpm
  gx: 0.0                      # gate centre (world NED), m; its normal is +x
definitions:
  wc1: wmin + 0.5*(N[0] + 1)*(wmax - wmin)     # commanded rotor speeds, rpm
  wc2: wmin + 0.5*(N[1] + 1)*(wmax - wmin)
  wc3: wmin + 0.5*(N[2] + 1)*(wmax - wmin)
  wc4: wmin + 0.5*(N[3] + 1)*(wmax - wmin)
  dw1: (wc1 - w1)/tau                        # first-order rotor dynamics, rpm/s
  dw2: (wc2 - w2)/tau
  dw3: (wc3 - w3)/tau
  dw4: (wc4 - w4)/tau
  cph: cos(phi)
  sph: sin(phi)
  cth: cos(theta)
  sth: sin(theta)
  cps: cos(psi)
  sps: sin(psi)
  R11: cth*cps                               # R = Rz(psi) Ry(theta) Rx(phi), body -> world
  R12: sph*sth*cps - cph*sps
  R13: cph*sth*cps + sph*sps
  R21: cth*sps
  R22: sph*sth*sps + cph*cps
  R23: cph*sth*sps - sph*cps
  R31: -sth
  R32: sph*cth
  R33: cph*cth
  vbx: R11*vx + R21*vy + R31*vz              # body-frame velocity R^T v
  vby: R12*vx + R22*vy + R32*vz
  vbz: R13*vx + R23*vy + R33*vz
  wsum: w1 + w2 + w3 + w4
  T: -kw*(w1**2 + w2**2 + w3**2 + w4**2) - kh*(vbx**2 + vby**2) - kz*vbz*wsum   # body z, m/s^2
  Dx: -kx*vbx*wsum
  Dy: -ky*vby*wsum
  Mx: kp*(w1**2 - w2**2 - w3**2 + w4**2) + kpv*vby
  My: kq*(w1**2 + w2**2 - w3**2 - w4**2) + kqv*vbx
  Mz: kr1*(-w1 + w2 - w3 + w4) + kr2*(-dw1 + dw2 - dw3 + dw4) - krr*r
dynamics:
  x: vx
  y: vy
  z: vz
  vx: R11*Dx + R12*Dy + R13*T
  vy: R21*Dx + R22*Dy + R23*T
  vz: g + R31*Dx + R32*Dy + R33*T
  phi: p + (sph*q + cph*r)*sth/cth
  theta: cph*q - sph*r
  psi: (sph*q + cph*r)/cth
  p: (Mx - (Iz - Iy)*q*r)/Ix                 # I w' = M - w x I w
  q: (My - (Ix - Iz)*p*r)/Iy
  r: (Mz - (Iy - Ix)*p*q)/Iz
  w1: dw1
  w2: dw2
  w3: dw3
  w4: dw4
networks:
  N:
    inputs: [x, y, z, vx, vy, vz, phi, theta, psi, p, q, r, w1, w2, w3, w4]
    hidden: [32, 32, 32]
    outputs: 4
    activation: sin
    omega0: 3
    input_bounds: [[-5.0, 0.5], [-2.5, 2.5], [-2.5, 2.5], [-2.5, 3.5], [-3.0, 3.0], [-2.5, 2.5],
                   [-1.1, 1.1], [-1.1, 1.1], [-2.5, 2.5], [-7.5, 7.5], [-7.5, 7.5], [-1.0, 1.0],
                   [6500, 8500], [6500, 8500], [6500, 8500], [6500, 8500]]   # spans the training data
    weights: weights/gcnet.h5
# nominal start: 3 m before the gate, at rest, level, rotors at hover
initial_state: {x: -3.0, y: 0.0, z: 0.0, vx: 0.0, vy: 0.0, vz: 0.0, phi: 0.0, theta: 0.0, psi: 0.0,
                p: 0.0, q: 0.0, r: 0.0, w1: 7497.41181, w2: 7497.41181, w3: 7497.41181, w4: 7497.41181}
event:
  expression: x - gx
  direction: increasing
  t_max: 10.0
expansion: {variables: [x, y, z, vx, vy, vz], order: 4}
outputs: [y, z, vx, vy, vz, t]
uncertainty:
  x: {distribution: uniform, half_width: 0.5}
  y: {distribution: uniform, half_width: 0.5}
  z: {distribution: uniform, half_width: 0.5}
  vx: {distribution: uniform, half_width: 1.0}
  vy: {distribution: uniform, half_width: 1.0}
  vz: {distribution: uniform, half_width: 1.0}
# The third stage (weights/gcnet_gate.h5, README.md): closed-loop training from the DAgger network
# (weights/gcnet_dagger.h5) on the gate outcome itself, by differentiable simulation of this
# closed loop (`ett train gate.yaml`: about 30 minutes on one core); smooth.yaml's fourth stage
# continues from it.
training:
  mode: closed_loop
  network: N
  epochs: 250                  # steps, each on batch_size new flights from the ETT box (uncertainty)
  batch_size: 128
  learning_rate: 1.0e-5
  lr_decay: 1.0
  seed: 77
  checkpoint_every: 25
  closed_loop:
    init_weights: weights/gcnet_dagger.h5
    step: 0.02                 # s, RK4 (the rotors' time constant is 0.06 s)
    # the gate's 10 cm and the OCP's crossing velocity (2, 0, 0) m/s, per 1 m/s
    terminal: "(y**2 + z**2)/0.1**2 + (vx - 2)**2 + vy**2 + vz**2"
    running: "N[0]**2 + N[1]**2 + N[2]**2 + N[3]**2"   # the OCP's energy, integrated to the gate
    anchor: {weight: 0.01, scale: 0.01}   # near the energy-optimal commands (0.01: a command error that matters)
    lost: {penalty: 100, scale: 0.1}      # a flight short of the plane: pulled towards it, per 10 cm
    stop: "abs(phi) > 1.4 or abs(theta) > 1.4"   # a tumble (rad; the Euler rates are singular at 90 deg pitch)
    gradient_clip: 1.0
    monitor: {flights: 100, seed: 7, every: 25, success: "sqrt(y**2 + z**2) < 0.1"}
