# 10% of the issue's ETT box (+-5 cm, +-10 cm/s), where the order-4 gate map of the committed
# G&CNET holds: `validate`'s Monte Carlo confirms its moments (within 0.93 standard errors), its
# probability and quantiles (README.md). The trust estimate rates y 1.3e-2, z 6.9e-4, vx 4.2e-3,
# vy 1.0e-3, vz 2.1e-3, t 4.0e-4 of a std; at 25% of the box y and vx diverge, at 100% every output.
x: {distribution: uniform, half_width: 0.05}
y: {distribution: uniform, half_width: 0.05}
z: {distribution: uniform, half_width: 0.05}
vx: {distribution: uniform, half_width: 0.1}
vy: {distribution: uniform, half_width: 0.1}
vz: {distribution: uniform, half_width: 0.1}
