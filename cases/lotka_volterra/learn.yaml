# Step 1 of the Lotka-Volterra case: learn the dynamics of hares (x) and lynx (y) from the
# Hudson's Bay records 1900-1920 with a neural ODE of 18 parameters,
#     x' = x N1(x, y),   y' = y N2(x, y),   N a 2->[2,2]->2 tanh network,
# trained on consecutive observations (the paper's loss). Units: time in years since 1900,
# populations in thousands of animals. `ett train` writes weights/lv_net.h5, which the
# control problem (hunt.yaml) uses.
name: lotka_volterra_learn
description: Neural ODE (18 parameters) of hare/lynx populations learned from the 1900-1920 records.
units: {t: year since 1900, x: thousand hares, y: thousand lynx}
state: [x, y]
networks:
  N:
    inputs: [x, y]
    hidden: [2, 2]
    outputs: 2
    activation: tanh
    input_bounds: [[0, 80], [0, 60]]     # the populations' range, mapped to [-1, 1]
    weights: weights/lv_net.h5
dynamics:
  x: x*N[0]
  y: y*N[1]
initial_state: {x: 30.0, y: 4.0}        # the 1900 census
event: {time: 20.0}                     # (expand of this file: the 1920 state, as STTs)
expansion: {variables: [x, y], order: 2}
training:
  mode: trajectory
  data:
    file: data/hare_lynx_1900_1920.csv
    time: year
    time_offset: 1900
    states: {x: hares, y: lynx}
  epochs: 3000
  batch_size: 5
  learning_rate: 0.01
  lr_decay: 0.999
  loss_scale: {x: 10.0, y: 10.0}
