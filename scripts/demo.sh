#!/usr/bin/env bash
# The main job: the Lotka-Volterra case end to end (train -> expand -> propagate -> validate).
set -euo pipefail
out="${1:-results}/lotka_volterra"
mkdir -p "$out"
lv=cases/lotka_volterra
# 1. learn the hare/lynx dynamics from the 1900-1920 records (a neural ODE, 18 parameters)
ett train "$lv/learn.yaml" -o "$out/lv_net.h5" --force
# 2. ETTs of the optimal start of the hunting season (time-optimal control on the learned model)
ett expand "$lv/hunt.yaml" --weights "N=$out/lv_net.h5" -o "$out/ett.h5" --force
# 3. exact moments of the start date under N(0, 30^2) hares, N(0, 20^2) lynx; +50 hares, +80 lynx
ett propagate "$out/ett.h5" --at x=0.05,y=0.08 --json-file "$out/propagate.json" | tee "$out/propagate.txt"
# 4. Monte Carlo: the boundary-value problem re-solved for every sampled census
ett validate "$lv/hunt.yaml" "$out/ett.h5" --weights "N=$out/lv_net.h5" --at x=0.05,y=0.08 \
  --plots "$out/plots" --force --json-file "$out/validate.json" | tee "$out/validate.txt"
cp "$out/lv_net.h5.fit.png" "$out/plots/fit_to_data.png"
echo "results in $out: lv_net.h5 (the trained network), ett.h5 (the ETTs), propagate.{txt,json}," >&2
echo "  validate.{txt,json}, plots/: fit_to_data.png, trajectory.png (the hunting season)," >&2
echo "  event_time.png (the start-date distribution), histograms.png, event_states.png, error_vs_distance.png" >&2
