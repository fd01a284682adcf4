# The comet-landing case's dynamics (issue 13, item 2): a ~100 kg lander in the rotating,
# body-fixed frame of 67P/Churyumov-Gerasimenko. SI units throughout (m, s, kg).
#   r' = v,  v' = g(r) - 2 w x v - w x (w x r) + (Tmax u / m) i,  m' = -Tmax u / (Isp g0)
# with w = (0, 0, w) (rotation period 12.40396 h about z, the mesh's largest-inertia axis) and
# g(r) the homogeneous body (GM = 666.2 m^3/s^2) as 2,973 mascons (shape/mascons.csv, made by
# make_mascons.py; 0.21 % largest acceleration error 250 m - 5 km above the surface, see
# README.md). The throttle u in [0, 1] and the unit thrust direction (ix, iy, iz) are
# parameters here (0: a ballistic descent); the G&CNET that will set them is not built yet.
# Lander: m0 = 100 kg (Philae's class), Tmax = 2 N (thrust-to-weight ~100 at 2 km, where g is
# ~2e-4 m/s^2, so braking arcs last minutes), Isp = 300 s (bipropellant / green-propellant
# class). Target: the head-lobe site (-573.194, -1823.624, 1086.907) m (centroid of face 602 of the
# mesh, 1.9 deg local slope, normal (-0.2791, -0.4385, 0.8543)), at rest in the body frame (v = 0).
# The state is mapped 30 minutes after release from rest 2 km above the site along its normal.
name: comet_67p_descent
description: Lander in 67P's rotating frame (mascon gravity, thrust and mass); state after 30 minutes.
units: {t: s, x: m, y: m, z: m, vx: m/s, vy: m/s, vz: m/s, m: kg}
state: [x, y, z, vx, vy, vz, m]
parameters:
  w: 1.4070739290181356e-4     # 2 pi / (12.40396 h): within 67P's measured 12.4043 +- 0.0007 h (README)
  Tmax: 2.0                    # N
  Isp: 300.0                   # s
  g0: 9.80665                  # m/s^2
  u: 0.0                       # throttle in [0, 1]
  ix: 0.0                      # thrust direction (unit vector)
  iy: 0.0
  iz: 1.0
gravity:
  kind: mascons
  file: shape/mascons.csv
  position: [x, y, z]
  acceleration: [gx, gy, gz]
  potential: U
definitions:
  jacobi: 0.5*(vx**2 + vy**2 + vz**2) - 0.5*w**2*(x**2 + y**2) - U
dynamics:
  x: vx
  y: vy
  z: vz
  vx: gx + 2*w*vy + w**2*x + Tmax*u*ix/m
  vy: gy - 2*w*vx + w**2*y + Tmax*u*iy/m
  vz: gz + Tmax*u*iz/m
  m: -Tmax*u/(Isp*g0)
initial_state: {x: -1131.3505, y: -2700.5895, z: 2795.5302, vx: 0.0, vy: 0.0, vz: 0.0, m: 100.0}
event: {time: 1800.0}
expansion: {variables: [x, y, z, m], order: 2}
outputs: [x, y, z, vx, vy, vz, m]
