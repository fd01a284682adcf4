#!/usr/bin/env bash
# The binary-asteroid case end to end: truth arcs -> train the Hamiltonian neural ODE ->
# expand the landing -> landing-dispersion quantiles -> Monte Carlo check -> figures.
set -euo pipefail
out="${1:-results}/binary_asteroid"
mkdir -p "$out"
ba=cases/binary_asteroid
dist="1190*sqrt((x-nominal.x)**2 + (y-nominal.y)**2 + (z-nominal.z)**2)"   # metres from the nominal landing
# 1. the training data from the synthetic truth (identical to the shipped data/arcs.h5; a test checks it)
python "$ba/truth.py" --out "$out/arcs.h5" --arcs 400 --held-out 40 --force
# 2. learn the primary's irregular field: H = H_CR3BP + s N(q), 941 parameters (about 2 minutes)
ett train "$ba/learn.yaml" -o "$out/n_theta.h5" --force
# ... checked on the 40 held-out truth arcs against the plain CR3BP (the README's 4 cm / 85 cm)
python "$ba/held_out.py" --weights "$out/n_theta.h5" --json-file "$out/held_out.json" | tee "$out/held_out.txt"
# 3. ETTs of the landing on the 180 m sphere about Dimorphos, order 4 in the initial x and y
ett expand "$ba/land.yaml" --weights "N=$out/n_theta.h5" -o "$out/ett.h5" --force
# 4. the landing dispersion under uniform +-3.5 m: quantiles of the distance to the nominal point
ett propagate "$out/ett.h5" --quantiles "$dist" --levels 0.1,0.75,0.9,0.999 \
  --json-file "$out/propagate.json" --force | tee "$out/propagate.txt"
# 5. the Monte Carlo of the full learned dynamics, and the figures
ett validate "$ba/land.yaml" "$out/ett.h5" --weights "N=$out/n_theta.h5" --quantiles "$dist" \
  --levels 0.1,0.75,0.9,0.999 --plots "$out/plots" --save-samples "$out/samples.h5" --force \
  --json-file "$out/validate.json" | tee "$out/validate.txt"
python "$ba/figures.py" "$out/samples.h5" "$out/plots" --weights "$out/n_theta.h5"
echo "results in $out: n_theta.h5 (trained), held_out.{txt,json}, ett.h5, propagate.{txt,json}, validate.{txt,json}, samples.h5," >&2
echo "  plots/: landing_points.png, orbits.png, event_states.png, histograms.png, ..." >&2
