# 10% of the issue's ETT box (+-5 cm, +-10 cm/s), where the order-4 gate map of the committed
# G&CNET holds: `validate`'s Monte Carlo confirms its moments (within 1.7 standard errors), its
# probability and quantiles (README.md). The trust estimate rates y 1.2e-3, z 2.7e-3, vx 4.7e-3,
# vy 3.3e-3, t 4.0e-4 of a std and vz `diverging` (conservative there: vz's measured rms error is
# 0.1% of its std); at 7.5% every output converges, at 25% vy and vz diverge, at 100% every output.
x: {distribution: uniform, half_width: 0.05}
y: {distribution: uniform, half_width: 0.05}
z: {distribution: uniform, half_width: 0.05}
vx: {distribution: uniform, half_width: 0.1}
vy: {distribution: uniform, half_width: 0.1}
vz: {distribution: uniform, half_width: 0.1}
