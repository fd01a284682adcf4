#!/usr/bin/env bash
# The main job on the shipped Kepler-sphere case: expand -> propagate -> validate.
set -euo pipefail
out="${1:-results}/kepler_sphere"
mkdir -p "$out"
case=cases/kepler_sphere/case.yaml
ett expand "$case" -o "$out/ett.h5" --force
ett propagate "$out/ett.h5" --json \
  --quantiles "sqrt((x-nominal.x)**2 + (y-nominal.y)**2)" --levels 0.1,0.75,0.9,0.999 \
  --prob "sqrt(vx**2 + vy**2) < 1.15" > "$out/propagate.json"
ett propagate "$out/ett.h5" --quantiles "sqrt((x-nominal.x)**2 + (y-nominal.y)**2)" --levels 0.1,0.75,0.9,0.999 \
  --prob "sqrt(vx**2 + vy**2) < 1.15" | tee "$out/propagate.txt"
ett validate "$case" "$out/ett.h5" --plots "$out/plots" --force \
  --quantiles "sqrt((x-nominal.x)**2 + (y-nominal.y)**2)" --levels 0.1,0.75,0.9,0.999 \
  --prob "sqrt(vx**2 + vy**2) < 1.15" | tee "$out/validate.txt"
echo "results in $out: ett.h5, propagate.json/.txt, validate.txt, plots/*.png" >&2
