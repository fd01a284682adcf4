# 10% of the issue's ETT box (+-5 cm, +-10 cm/s). The order-4 gate map of the committed G&CNET
# (weights/gcnet.h5) is nearly exact here: the trust estimate rates y 2.1e-5, z 2.4e-5, vx 1.4e-4,
# vy 5.2e-5, vz 6.8e-5, t 1.1e-5 of a std (at 25% of the box at most 5.6e-3, at 50% 1.4e-2 for
# y and 9.0e-2 for vx, over the full box 0.12-0.27 for y, z, t while the velocities diverge);
# `validate`'s Monte Carlo of the full closed loop checks it (README.md). The closed-loop stage's
# network (weights/gcnet_gate.h5) held only here: 1.3e-2 for y, diverging at 25% of the box.
x: {distribution: uniform, half_width: 0.05}
y: {distribution: uniform, half_width: 0.05}
z: {distribution: uniform, half_width: 0.05}
vx: {distribution: uniform, half_width: 0.1}
vy: {distribution: uniform, half_width: 0.1}
vz: {distribution: uniform, half_width: 0.1}
