# The smoothing stage of the drone's G&CNET (README.md, "The G&CNET"): `ett train gate.yaml
# --training smooth.yaml` continues gate.yaml's closed-loop training from its network
# (weights/gcnet_gate.h5) with a penalty on the gate outcome's curvature in the start
# (training.closed_loop.curvature, docs/case-format.md). The closed-loop stage makes the
# crossing point accurate, not smooth: the best order-4 polynomial of the start leaves two
# thirds of its spread over the ETT box unexplained (polynomial_fit.py), so no single order-4
# map can hold there. Each step flies 43 starts from the ETT box, each with two copies displaced
# by half a standard deviation along a random direction, and adds the outputs' squared second
# differences along those steps, in units of 5 mm and 5 cm/s (and 0.05 s), times 3: a second
# difference of 5 mm in y costs three times the terminal loss of a crossing 10 cm off the centre.
# Chosen from three settings run once each (README.md). No monitor: the last step's
# network is kept (the monitor selects by gate accuracy, which the penalty trades for
# smoothness). Paths are relative to gate.yaml.
training:
  mode: closed_loop
  network: N
  epochs: 300                  # steps, each on 43 starts and their 86 displaced copies
  batch_size: 43
  learning_rate: 3.0e-5
  lr_decay: 1.0
  seed: 77
  checkpoint_every: 25
  closed_loop:
    init_weights: weights/gcnet_gate.h5
    step: 0.02                 # s, RK4, as gate.yaml's stage
    terminal: "(y**2 + z**2)/0.1**2 + (vx - 2)**2 + vy**2 + vz**2"
    running: "N[0]**2 + N[1]**2 + N[2]**2 + N[3]**2"
    anchor: {weight: 0.01, scale: 0.01}
    curvature:
      weight: 3.0
      offset: 0.5              # standard deviations of the ETT box's uniform inputs (0.14 m, 0.29 m/s)
      outputs: {y: 0.005, z: 0.005, vx: 0.05, vy: 0.05, vz: 0.05, t: 0.05}
    lost: {penalty: 100, scale: 0.1}
    stop: "abs(phi) > 1.4 or abs(theta) > 1.4"
    gradient_clip: 1.0
