#!/usr/bin/env bash
# The main job: ETTs of the shipped Kepler-sphere case.
set -euo pipefail
out="${1:-results}"
mkdir -p "$out"
ett expand cases/kepler_sphere/case.yaml -o "$out/kepler_sphere.h5" --force
echo "ETT file: $out/kepler_sphere.h5" >&2
