# 5% of the issue's ETT box (+-2.5 cm, +-5 cm/s): the largest box of the tried scales (5%, 10%,
# 20%, 100%) over which `ett propagate` rates the order-4 gate map of the committed G&CNET as
# converging for the crossing point (trust y 8e-3, z 3e-3 of a std); over the full
# +-0.5 m / +-1 m/s box the map diverges (README.md).
x: {distribution: uniform, half_width: 0.025}
y: {distribution: uniform, half_width: 0.025}
z: {distribution: uniform, half_width: 0.025}
vx: {distribution: uniform, half_width: 0.05}
vy: {distribution: uniform, half_width: 0.05}
vz: {distribution: uniform, half_width: 0.05}
