# The drone-racing case (issue 14), step 1: the Bebop quadcopter model identified by Ferede et
# al., flown open loop with constant commands toward a racing gate. The G&CNET that closes the
# loop (SIREN 16->[32,32,32]->4) does not exist yet: the commands are the parameters u1..u4
# (in [-1, 1]) until then; replacing `u1` by the network's first output in `wc1` (and so on) is
# the only change the closed loop needs.
#
# Frames and units (SI except the rotor speeds):
#   x, y, z       position in a world NED frame (z down), m
#   vx, vy, vz    velocity in the world frame, m/s
#   phi, theta, psi   Euler angles Z-Y-X (yaw psi, then pitch theta, then roll phi), rad;
#                 R = Rz(psi) Ry(theta) Rx(phi) maps body to world
#   p, q, r       body rates, rad/s
#   w1..w4        rotor speeds in rpm (not rad/s: the coefficients are identified in rpm;
#                 the hover speed sqrt(g / (4 k_w)) = 7,497 rpm lies inside the rotor range only
#                 in rpm). Rotors: 1 front-left, 2 front-right, 3 rear-right, 4 rear-left (from
#                 the signs of Mx, My: rotors 1, 4 roll right (+Mx), rotors 1, 2 pitch up (+My)).
#   t             s
# Mass: the published model (arXiv 2304.13460, v' = g e_z + R F, I w' = -w x I w + M) has no
# mass: F = [Dx, Dy, T] is a specific force (m/s^2), identified per unit mass from accelerometer
# data, so k_w, k_h, k_z, k_x, k_y are per unit mass; M is a moment (N m) divided by I (kg m^2).
# Check: hover needs sqrt(g / (4 k_w)) = 7,497 rpm, inside the rotor range.
# Rotor range: 3,000..12,000 rpm, the range of the issue's reference facts (published sources
# differ: 3,000..11,000 or 3,000..12,000 rpm). It is also the range for which hover sits at the
# centre of the commands (u = -0.0006), so the minimum-energy cost sum(u^2) measures effort away
# from hover; with 11,000 hover would need u = +0.12 on every rotor.
name: drone_racing
description: Bebop quadcopter (Ferede et al.'s identified model, 16 states) flying open loop toward a racing gate.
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
  # commands in [-1, 1]; these hold hover: u = 2 (sqrt(g / (4 kw)) - wmin) / (wmax - wmin) - 1
  u1: -0.000575153
  u2: -0.000575153
  u3: -0.000575153
  u4: -0.000575153
definitions:
  wc1: wmin + 0.5*(u1 + 1)*(wmax - wmin)     # commanded rotor speeds, rpm
  wc2: wmin + 0.5*(u2 + 1)*(wmax - wmin)
  wc3: wmin + 0.5*(u3 + 1)*(wmax - wmin)
  wc4: wmin + 0.5*(u4 + 1)*(wmax - wmin)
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
# Open loop (until the G&CNET exists): level flight at 2 m/s, 0.5 m before the gate plane
# x = gx, rotors at hover speed and hover commands. Uncontrolled, the drone pitches up at
# k_qv vx / Iy = 21 rad/s^2 (the rotors' blade flapping), so the crossing (t = 0.29 s) comes at
# theta = 0.82 rad; even over a box 10x smaller than the issue's +-0.5 m / +-1 m/s (which needs
# the closed loop) `ett propagate` rates the order-2 map's trust at 0.17 of a std (vz).
initial_state: {x: -0.5, y: 0.0, z: 0.0, vx: 2.0, vy: 0.0, vz: 0.0, phi: 0.0, theta: 0.0, psi: 0.0,
                p: 0.0, q: 0.0, r: 0.0, w1: 7497.41181, w2: 7497.41181, w3: 7497.41181, w4: 7497.41181}
event:
  expression: x - gx
  direction: increasing
  t_max: 2.0
expansion: {variables: [x, y, z, vx, vy, vz], order: 2}
outputs: [y, z, vx, vy, vz, theta, t]
uncertainty:
  x: {distribution: uniform, half_width: 0.05}
  y: {distribution: uniform, half_width: 0.05}
  z: {distribution: uniform, half_width: 0.05}
  vx: {distribution: uniform, half_width: 0.1}
  vy: {distribution: uniform, half_width: 0.1}
  vz: {distribution: uniform, half_width: 0.1}
training:
  mode: cloning
  data:
    file: data/optimal.h5
    generator:                 # ett generate: energy-optimal trajectories to the gate (ettcli/generators/collocation.py)
      kind: collocation
      method: hermite-simpson
      controls: [u1, u2, u3, u4]
      control_bounds: {u1: [-1, 1], u2: [-1, 1], u3: [-1, 1], u4: [-1, 1]}
      state_bounds: {phi: [-1.0471975512, 1.0471975512], theta: [-1.0471975512, 1.0471975512]}   # +-60 deg
      initial:                 # around the nominal start (-3, 0, 0) m at rest, 2x the ETT box
        x: [-4.0, -2.0]
        y: [-1.0, 1.0]
        z: [-1.0, 1.0]
        vx: [-2.0, 2.0]
        vy: [-2.0, 2.0]
        vz: [-2.0, 2.0]
      final: {x: 0.0, y: 0.0, z: 0.0, vx: 2.0, vy: 0.0, vz: 0.0}   # the gate centre, crossing at 2 m/s along +x
      final_time: {guess: 2.0, min: 0.3, max: 8.0}
      time_weight: 0.01         # J = int sum(u^2) dt + 0.01 tf: without it tf runs to its bound (see ettcli/generators/collocation.py)
      intervals: 30
      trajectories: 1000
      multistart: false
