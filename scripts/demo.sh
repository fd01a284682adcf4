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
ett propagate "$out/ett.h5" --at x=0.05,y=0.08 --json-file "$out/propagate.json" --force | tee "$out/propagate.txt"
# 4. Monte Carlo: the boundary-value problem re-solved for every sampled census
ett validate "$lv/hunt.yaml" "$out/ett.h5" --weights "N=$out/lv_net.h5" --at x=0.05,y=0.08 \
  --plots "$out/plots" --force --json-file "$out/validate.json" | tee "$out/validate.txt"
cp "$out/lv_net.h5.fit.png" "$out/plots/fit_to_data.png"
# 5. two hunting seasons (seasons_1.yaml: the target is the learned model's equilibrium, hunting
#    at most 0.2 per year): ETTs of the start of each season, its moments, +50 hares/+80 lynx,
#    and a Monte Carlo of 1000 re-solved boundary-value problems per season
for k in 1 2; do
  ett expand "$lv/seasons_$k.yaml" --weights "N=$out/lv_net.h5" -o "$out/seasons_$k.h5" --force
  ett propagate "$out/seasons_$k.h5" --at x=0.05,y=0.08 --json-file "$out/seasons_${k}_propagate.json" --force \
    > "$out/seasons_${k}_propagate.txt"
  ett validate "$lv/seasons_$k.yaml" "$out/seasons_$k.h5" --weights "N=$out/lv_net.h5" --at x=0.05,y=0.08 \
    --samples 1000 --save-samples "$out/seasons_${k}_samples.h5" --plots "$out/plots/seasons_$k" --force \
    --json-file "$out/seasons_${k}_validate.json" > "$out/seasons_${k}_validate.txt"
done
# 6. per season: start date, delay (ETT and re-solved), exact moments, histogram vs Monte Carlo
#    on independent draws (plots/season_K_start.png); all in seasons.json
python "$lv/seasons_report.py" "$out/seasons.json" "$out/plots" \
  1 "$out/seasons_1.h5" "$out/seasons_1_validate.json" "$out/seasons_1_samples.h5" \
  2 "$out/seasons_2.h5" "$out/seasons_2_validate.json" "$out/seasons_2_samples.h5" | tee "$out/seasons.txt"
echo "results in $out: lv_net.h5 (the trained network), ett.h5 (the ETTs), propagate.{txt,json}," >&2
echo "  validate.{txt,json}, plots/: fit_to_data.png, trajectory.png (the hunting season)," >&2
echo "  event_time.png (the start-date distribution), histograms.png, event_states.png, error_vs_distance.png" >&2
echo "  two seasons: seasons_{1,2}.h5, seasons_{1,2}_{propagate,validate}.{txt,json}, seasons.{txt,json}," >&2
echo "  plots/season_{1,2}_start.png, plots/seasons_{1,2}/ (trajectory.png: the two-season policy)" >&2
