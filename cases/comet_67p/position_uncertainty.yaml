# the initial-position part of landing.yaml's uncertainty only (mass fixed): see README, the certificate
x: {distribution: uniform, half_width: 25.0}
y: {distribution: uniform, half_width: 25.0}
z: {distribution: uniform, half_width: 25.0}
