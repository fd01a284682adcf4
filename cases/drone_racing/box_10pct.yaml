# 10% of the issue's ETT box (+-5 cm, +-10 cm/s): the largest box of the tried scales (10%,
# 25%, 50%, 100%) over which `ett propagate` rates every output of the order-4 gate map of the
# committed G&CNET as converging (trust y 2.2e-3, z 5.0e-4, vx 1.1e-2, vy 3.7e-3, vz 4.9e-4,
# t 1.6e-4 of a std; at 25% vx and vy diverge, at 100% every output: README.md).
x: {distribution: uniform, half_width: 0.05}
y: {distribution: uniform, half_width: 0.05}
z: {distribution: uniform, half_width: 0.05}
vx: {distribution: uniform, half_width: 0.1}
vy: {distribution: uniform, half_width: 0.1}
vz: {distribution: uniform, half_width: 0.1}
