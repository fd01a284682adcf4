#!/usr/bin/env bash
# The drone-racing case end to end, from the committed G&CNET (cases/drone_racing/weights/gcnet.h5):
# held-out optimal trajectories -> validation error and closed-loop gate accuracy -> order-4
# ETTs of the gate crossing -> P(within 10 cm of the centre) and distance quantiles -> Monte
# Carlo of the full closed loop -> figures.
# DRONE_TRAIN=1 first remakes the network: energy-optimal data (ett generate case.yaml, into
# cases/drone_racing/data/), DAgger rounds on the states the closed loop visits (ett train gate.yaml
# --training dagger.yaml: training.mode dagger), then closed-loop training on the gate outcome
# (ett train gate.yaml: training.mode closed_loop; about 30 minutes on one core; about an hour in
# all): the committed networks are that chain's (weights/gcnet_dagger.h5, then weights/gcnet.h5),
# the same weights on each of the runs so far, on one machine (cases/drone_racing/README.md).
# DRONE_REFINE=1 remakes only the closed-loop training, from the committed DAgger network
# (cases/drone_racing/weights/gcnet_dagger.h5).
# Over the full box the single order-4 map diverges (its trust column says so) and the Monte
# Carlo's figures are the ones to read; step 5 is the box where the single map holds.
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
if [ "${DRONE_TRAIN:-0}" = 1 ] || [ "${DRONE_REFINE:-0}" = 1 ]; then
  base="$dr/weights/gcnet_dagger.h5"
  [ "${DRONE_TRAIN:-0}" = 1 ] && base="$out/gcnet_dagger.h5"
  ett train "$dr/gate.yaml" --init-weights "$base" -o "$out/gcnet.h5" --force --json > "$out/train.json"
  w="$out/gcnet.h5"
fi
# 1. 100 held-out energy-optimal trajectories (a seed no training data used), the network's
#    command error on them, and 500 closed-loop flights from held-out starts in the ETT box
ett generate "$dr/case.yaml" -n 100 --seed 99 -o "$out/heldout.h5" --force -q
python "$dr/closed_loop.py" --weights "$w" --samples 500 --seed 8 --validation "$out/heldout.h5" \
  --json-file "$out/closed_loop.json" | tee "$out/closed_loop.txt"
# 2. the order-4 ETTs of the gate crossing in (x, y, z, vx, vy, vz) under +-0.5 m, +-1 m/s
ett expand "$dr/gate.yaml" --weights "N=$w" -o "$out/ett.h5" --force
# 3. the single map over that box, with the trust estimate (which says it diverges there)
ett propagate "$out/ett.h5" --prob "$dist < 0.1" --prob "$dist < 0.005" --quantiles "$dist" --levels 0.5,0.9,0.99 \
  --json-file "$out/propagate.json" --force | tee "$out/propagate.txt"
# 4. the Monte Carlo of the full closed loop over that box (its own draws): the figures to read
#    there, since the single map diverges; piecewise maps (ett expand --split) are not feasible
#    on this closed loop (README.md, measured by sub_box_errors.py) and are not run here
ett validate "$dr/gate.yaml" "$out/ett.h5" --weights "N=$w" --prob "$dist < 0.1" --prob "$dist < 0.005" \
  --quantiles "$dist" --levels 0.5,0.9,0.99 --samples "${DRONE_MC:-10000}" --seed 4242 \
  --save-samples "$out/samples.h5" --force --json-file "$out/validate.json" | tee "$out/validate.txt"
# 4b. whether any polynomial of order 2, 4 or 6 represents the crossing over that box, however
#     computed: the best least-squares fits on 7,000 of those flights, scored on the other 3,000
python "$dr/polynomial_fit.py" "$out/samples.h5" --json-file "$out/polynomial_fit.json" | tee "$out/polynomial_fit.txt"
# 5. where the single order-4 map holds (10% of the box, cases/drone_racing/box_10pct.yaml):
#    the distance's quantiles and P(distance < 14.4 mm, about its median) by the map, confirmed
#    by the Monte Carlo of the full closed loop on independent samples
ett propagate "$out/ett.h5" -u "$dr/box_10pct.yaml" --prob "$dist < 0.0144" --quantiles "$dist" \
  --levels 0.1,0.5,0.9 --json-file "$out/propagate_10pct.json" --force | tee "$out/propagate_10pct.txt"
ett validate "$dr/gate.yaml" "$out/ett.h5" -u "$dr/box_10pct.yaml" --weights "N=$w" --prob "$dist < 0.0144" \
  --quantiles "$dist" --levels 0.1,0.5,0.9 --samples 10000 --seed 4343 --force \
  --json-file "$out/validate_10pct.json" | tee "$out/validate_10pct.txt"
python "$dr/figures.py" "$out/samples.h5" "$out/plots" --weights "$w"
echo "results in $out: closed_loop.{txt,json}, ett.h5, propagate{,_10pct}.{txt,json}," >&2
echo "  validate{,_10pct}.{txt,json}, polynomial_fit.{txt,json}, samples.h5" >&2
echo "  plots/: gate_crossings.png, trajectories.png" >&2
