#!/usr/bin/env bash
# The comet-67P landing end to end (issue 13): the neural 250 m altitude manifold and the BGOE
# optimal examples -> clone the SIREN G&CNET -> its validation and closed-loop landing check ->
# order-4 ETTs of the state at the manifold -> the certificate (|v_rel| <= 0.5 m/s, quantiles)
# -> Monte Carlo of the full closed loop on independent draws -> the figure.
# COMET_TRAIN=0 skips steps 1-2 and flies the committed weights.
set -euo pipefail
out="${1:-results}/comet_67p"
mkdir -p "$out"
c=cases/comet_67p
v_rel="sqrt(vx**2 + vy**2 + vz**2)"
if [ "${COMET_TRAIN:-1}" = "1" ]; then
  # 1. the altitude network h: 30,000 seeded points' signed distance to the mesh, 80 epochs
  #    (writes data/altitude.h5 and weights/altitude.h5)
  rm -f "$c/data/altitude.h5"
  ett train "$c/manifold.yaml" --force --json > "$out/train_manifold.json"
  # 2. 1,500 BGOE arcs in the 262-mascon field (about 1 minute), then clone the G&CNET
  #    (300 epochs, about 1 minute); writes data/bgoe.h5 and weights/gc.h5 (+ log, fit, summary)
  rm -f "$c/data/bgoe.h5"
  ett train "$c/gcnet.yaml" --force --json > "$out/train.json"
fi
if [ ! -f "$c/data/bgoe.h5" ]; then
  # COMET_TRAIN=0 on a fresh clone: the BGOE data (not committed; step 3 reads its held-out
  # arcs) made as step 2 makes them, the same bytes for the same seed
  ett generate "$c/gcnet.yaml" -q
fi
# 3. validation error on the held-out arcs and closed-loop landings from their starts (2,973 mascons)
python "$c/gcnet_check.py" "$out/gcnet_check.json" --write-starts
# 4. order-4 ETTs of the state where the lander descends through the neural 250 m manifold,
#    w.r.t. initial x, y, z and m (about 2 minutes cold)
ett expand "$c/landing.yaml" -o "$out/ett.h5" --force
# 5. the certificate from the polynomial: P(|v_rel| <= 0.5 m/s), P(|v_rel| <= 0.43 m/s) (near
#    the median: the sharp comparison) and |v_rel|'s quantiles
ett propagate "$out/ett.h5" --prob "$v_rel <= 0.5" --prob "$v_rel <= 0.43" --quantiles "$v_rel" \
  --levels 0.5,0.99 --samples 200000 --seed 1 --json-file "$out/propagate.json" --force | tee "$out/propagate.txt"
# 6. the Monte Carlo of the full closed loop (the network in the 2,973-mascon field, each flight
#    stopped on the manifold network's zero) on other draws (seed 2) than step 5's
ett validate "$c/landing.yaml" "$out/ett.h5" --prob "$v_rel <= 0.5" --prob "$v_rel <= 0.43" --quantiles "$v_rel" \
  --levels 0.5,0.99 -n 1000 --seed 2 --save-samples "$out/samples.h5" --force --json-file "$out/validate.json" \
  | tee "$out/validate.txt"
python "$c/figures.py" "$out/samples.h5" "$out/comet_landing.png"
echo "results in $out: train_manifold.json, train.json, gcnet_check.json, ett.h5, propagate.{txt,json}," >&2
echo "  validate.{txt,json}, samples.h5, comet_landing.png" >&2
