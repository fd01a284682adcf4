#!/usr/bin/env bash
# The comet-67P landing end to end (issue 13): BGOE optimal examples -> clone the SIREN
# G&CNET -> its validation and closed-loop landing check -> order-4 ETTs of the 250 m event
# -> the certificate (|v_rel| <= 0.5 m/s, 99% quantile) -> Monte Carlo of the full closed
# loop -> the figure. COMET_TRAIN=0 skips steps 1-2 and flies the committed weights.
set -euo pipefail
out="${1:-results}/comet_67p"
mkdir -p "$out"
c=cases/comet_67p
v_rel="sqrt(vx**2 + vy**2 + vz**2)"
if [ "${COMET_TRAIN:-1}" = "1" ]; then
  # 1-2. 1,500 BGOE arcs in the 262-mascon field (about 1 minute), then clone the network
  #      (300 epochs, about 5 minutes); writes data/bgoe.h5 and weights/gc.h5 (+ log, fit, summary)
  rm -f "$c/data/bgoe.h5"
  ett train "$c/gcnet.yaml" --force --json > "$out/train.json"
fi
# 3. validation error on the held-out arcs, closed-loop landings from their starts (2,973 mascons),
#    and the certificate by Monte Carlo alone (1,000 flights, seed 7; about 15 minutes on one thread)
python "$c/gcnet_check.py" "$out/gcnet_check.json" --write-starts --mc 1000
# 4. order-3 ETTs (multivariate engine; order 4 and the directional engine: README) of the state at 250 m above the site, w.r.t. initial x, y, z and m
ett expand "$c/landing.yaml" -o "$out/ett.h5" --force
# 5. the certificate from the polynomial: P(|v_rel| <= 0.5 m/s) and |v_rel|'s quantiles
ett propagate "$out/ett.h5" --prob "$v_rel <= 0.5" --quantiles "$v_rel" --levels 0.5,0.99 --samples 200000 --seed 1 \
  --json-file "$out/propagate.json" --force | tee "$out/propagate.txt"
#    and with the initial position's uncertainty only (the map's mass terms are not trustworthy: README)
ett propagate "$out/ett.h5" -u "$c/position_uncertainty.yaml" --prob "$v_rel <= 0.5" --quantiles "$v_rel" \
  --levels 0.5,0.99 --samples 200000 --seed 1 --json-file "$out/propagate_position.json" --force \
  | tee "$out/propagate_position.txt"
# 6. the Monte Carlo of the full closed loop (the network in the 2,973-mascon field)
ett validate "$c/landing.yaml" "$out/ett.h5" --prob "$v_rel <= 0.5" --quantiles "$v_rel" --levels 0.5,0.99 \
  --save-samples "$out/samples.h5" --force --json-file "$out/validate.json" | tee "$out/validate.txt"
python "$c/figures.py" "$out/samples.h5" "$out/comet_landing.png"
echo "results in $out: train.json, gcnet_check.json, ett.h5, propagate.{txt,json}, validate.{txt,json}," >&2
echo "  samples.h5, comet_landing.png" >&2
