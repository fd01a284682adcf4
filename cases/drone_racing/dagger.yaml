# The DAgger stage of the drone's G&CNET (README.md, "The G&CNET"): `ett train gate.yaml
# --training dagger.yaml` trains gate.yaml's network N in dagger mode instead of its own
# closed-loop block (paths below are relative to gate.yaml). From the energy-optimal pairs of
# `ett generate case.yaml` (data/optimal.h5), each round flies the network from 200 starts in
# that data's initial box, records the state every 0.25 s, solves case.yaml's optimal-control
# problem from 600 of the recorded states and trains on the aggregate. Three stages, as the
# script this mode replaced ran them (rounds 4 + 3 + 3, seeds 101, 102, 104; the last keeps the
# network that scored best on the monitor flights).
training:
  mode: dagger
  network: N
  data: {file: data/optimal.h5}   # the base pairs: ett generate case.yaml (1,000 trajectories, the settings' seed)
  epochs: 60                     # after each round's aggregation (stages may say otherwise)
  batch_size: 1024
  learning_rate: 1.0e-3
  lr_decay: 0.97
  seed: 101
  dagger:
    labels_from: case.yaml
    first_epochs: 150            # cloning on the base pairs before the first round
    first_learning_rate: 3.0e-3
    first_lr_decay: 0.98
    flights: 200
    record_every: 0.25           # s
    tolerance: 1.0e-10
    labels: 600
    # states the optimal-control problem can start from: inside its +-60 deg path bounds (with
    # a margin) and before the gate plane
    label_if: "abs(phi) < 1.0 and abs(theta) < 1.0 and x < gx - 0.05"
    # a tumble ends a flight: |roll| or |pitch| at 80 deg (the Euler rates are singular at 90 deg)
    stop_events: ["phi**2 - 1.3962634015954636**2", "theta**2 - 1.3962634015954636**2"]
    stages:
      - {rounds: 4, seed: 101}              # training.epochs (60) after each round
      - {rounds: 3, epochs: 100, seed: 102}
      - {rounds: 3, epochs: 100, seed: 104, keep: best}
    monitor: {flights: 100, seed: 7, success: "sqrt(y**2 + z**2) < 0.1"}
