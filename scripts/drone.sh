#!/usr/bin/env bash
# The drone-racing case end to end, from the committed G&CNET (cases/drone_racing/weights/gcnet.h5):
# held-out optimal trajectories -> validation error and closed-loop gate accuracy -> order-4
# ETTs of the gate crossing -> P(within 10 cm of the centre) and distance quantiles -> Monte
# Carlo of the full closed loop -> figures.
# DRONE_TRAIN=1 first remakes the networks: energy-optimal data (ett generate case.yaml, into
# cases/drone_racing/data/), DAgger rounds on the states the closed loop visits (ett train gate.yaml
# --training dagger.yaml: training.mode dagger), closed-loop training on the gate outcome (ett
# train gate.yaml: training.mode closed_loop; about 30 minutes on one core), then the same with a
# penalty on the outcome's curvature in the start (ett train gate.yaml --training smooth.yaml;
# about 35 minutes; about 1.5 hours in all): the committed networks are that chain's
# (weights/gcnet_dagger.h5, weights/gcnet_gate.h5, then weights/gcnet.h5; cases/drone_racing/README.md
# says which runs gave the same weights). DRONE_REFINE=1 remakes the last two stages from the
# committed DAgger network, DRONE_SMOOTH=1 the last one from the committed gcnet_gate.h5.
set -euo pipefail
out="${1:-results}/drone_racing"
mkdir -p "$out"
dr=cases/drone_racing
w="$dr/weights/gcnet.h5"
dist="sqrt(y**2 + z**2)"   # metres from the gate centre at the crossing (the gate plane is x = 0)
if [ "${DRONE_TRAIN:-0}" = 1 ]; then
  ett generate "$dr/case.yaml" --force   # its training.data.file, data/optimal.h5, which dagger.yaml reads
  ett train "$dr/gate.yaml" --training "$dr/dagger.yaml" -o "$out/gcnet_dagger.h5" --force --json \
    > "$out/train_dagger.json"
fi
gate_net="$dr/weights/gcnet_gate.h5"
if [ "${DRONE_TRAIN:-0}" = 1 ] || [ "${DRONE_REFINE:-0}" = 1 ]; then
  base="$dr/weights/gcnet_dagger.h5"
  [ "${DRONE_TRAIN:-0}" = 1 ] && base="$out/gcnet_dagger.h5"
  ett train "$dr/gate.yaml" --init-weights "$base" -o "$out/gcnet_gate.h5" --force --json > "$out/train.json"
  gate_net="$out/gcnet_gate.h5"
fi
if [ "${DRONE_TRAIN:-0}" = 1 ] || [ "${DRONE_REFINE:-0}" = 1 ] || [ "${DRONE_SMOOTH:-0}" = 1 ]; then
  ett train "$dr/gate.yaml" --training "$dr/smooth.yaml" --init-weights "$gate_net" -o "$out/gcnet.h5" --force \
    --json > "$out/train_smooth.json"
  w="$out/gcnet.h5"
fi
# 1. 100 held-out energy-optimal trajectories (a seed no training data used), the network's
#    command error on them, and 500 closed-loop flights from held-out starts in the ETT box
ett generate "$dr/case.yaml" -n 100 --seed 99 -o "$out/heldout.h5" --force -q
python "$dr/closed_loop.py" --weights "$w" --samples 500 --seed 8 --validation "$out/heldout.h5" \
  --json-file "$out/closed_loop.json" | tee "$out/closed_loop.txt"
# 2. the order-4 ETTs of the gate crossing in (x, y, z, vx, vy, vz) under +-0.5 m, +-1 m/s
ett expand "$dr/gate.yaml" --weights "N=$w" -o "$out/ett.h5" --force
# 3. the single map over that box, with the trust estimate: P(within 10 cm) and P(within 14 mm,
#    about the median distance) and the distance's quantiles
ett propagate "$out/ett.h5" --prob "$dist < 0.1" --prob "$dist < 0.014" --quantiles "$dist" --levels 0.5,0.9,0.99 \
  --json-file "$out/propagate.json" --force | tee "$out/propagate.txt"
# 4. the Monte Carlo of the full closed loop over that box (its own draws; the map's figures
#    from an independent draw), which confirms the probabilities or says where the map is off
ett validate "$dr/gate.yaml" "$out/ett.h5" --weights "N=$w" --prob "$dist < 0.1" --prob "$dist < 0.014" \
  --quantiles "$dist" --levels 0.5,0.9,0.99 --samples "${DRONE_MC:-10000}" --seed 4242 \
  --save-samples "$out/samples.h5" --force --json-file "$out/validate.json" | tee "$out/validate.txt"
# 4b. whether any polynomial of order 2, 4 or 6 represents the crossing over that box, however
#     computed: the best least-squares fits on 7,000 of those flights, scored on the other 3,000
python "$dr/polynomial_fit.py" "$out/samples.h5" --levels 0.1,0.014 --json-file "$out/polynomial_fit.json" | tee "$out/polynomial_fit.txt"
# 5. 10% of the box (cases/drone_racing/box_10pct.yaml), where the map's truncation is 1e-4 of
#    the outputs' spread: the distance's quantiles and P(distance < 13.24 mm, about its median)
#    by the map, against the Monte Carlo of the full closed loop on independent samples
ett propagate "$out/ett.h5" -u "$dr/box_10pct.yaml" --prob "$dist < 0.01324" --quantiles "$dist" \
  --levels 0.1,0.5,0.9 --json-file "$out/propagate_10pct.json" --force | tee "$out/propagate_10pct.txt"
ett validate "$dr/gate.yaml" "$out/ett.h5" -u "$dr/box_10pct.yaml" --weights "N=$w" --prob "$dist < 0.01324" \
  --quantiles "$dist" --levels 0.1,0.5,0.9 --samples 10000 --seed 4343 --force \
  --json-file "$out/validate_10pct.json" | tee "$out/validate_10pct.txt"
python "$dr/figures.py" "$out/samples.h5" "$out/plots" --weights "$w"
echo "results in $out: closed_loop.{txt,json}, ett.h5, propagate{,_10pct}.{txt,json}," >&2
echo "  validate{,_10pct}.{txt,json}, polynomial_fit.{txt,json}, samples.h5" >&2
echo "  plots/: gate_crossings.png, trajectories.png" >&2
