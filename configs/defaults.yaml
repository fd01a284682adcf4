# Defaults for every case. A case overrides any of these under its `settings:` key, e.g.
#   settings: {integrator: {tolerance: 1.0e-14}, validate: {samples: 2000}}
# The integrator cache directory is not a setting: --cache-dir, else $ETT_CACHE_DIR, else
# $XDG_CACHE_HOME/ett, else ~/.cache/ett (a case file cannot choose where code is loaded from).

seed: 20240917            # seed of every random draw (propagate sampling, validate Monte Carlo)

integrator:
  tolerance: 2.220446049250313e-16   # heyoka's default: machine epsilon (double precision)
  compact_mode: true                 # keeps the JIT build of large variational systems tractable
  high_accuracy: false

engine:
  # how the flow's multivariate Taylor expansion is computed:
  #   directional  - univariate jets along lattice directions, recovered exactly (fast to build)
  #   multivariate - heyoka's variational equations in all expansion variables at once
  jets: directional
  # threads integrating the directional engine's direction batches (independent: the
  # coefficients do not depend on it); null: every core this process may use
  threads: null
  # how the directional engine integrates its jets:
  #   extrapolation - every direction at once: Gragg-Bulirsch-Stoer extrapolation (order 16,
  #                   row-wise relative tolerance max(integrator.tolerance, 1e-13)) of the jets'
  #                   compiled right-hand side (faster: ettcli/engine/extrapolation.py)
  #   taylor        - heyoka's Taylor method, direction batches of SIMD width
  jet_integrator: extrapolation

cache:
  enabled: true          # cache built integrators on disk, keyed on the system's structure

propagate:
  samples: 1000000       # samples of the polynomial for probabilities and quantiles
  max_moment: 4          # raw/central moments up to this order
  trust_warn: 0.01       # warn when the trust estimate exceeds this fraction of an output's std

validate:
  samples: 10000         # Monte Carlo samples of the full nonlinear system
  batch_size: 8          # heyoka batch integrator width
  threads: null          # null: all cores
  chunk_size: 4096       # samples per chunk (a multiple of batch_size); each chunk has its own seed
  plot_axes: null        # outputs for the event-state figure (2 or 3); null: the first 3 states
  plot_color: density    # colour event states by local density, or by their deviation from nominal
  plot_scale: 1.0        # multiplies deviations in the 'deviation' colouring (e.g. to metres)
  plot_unit: ""          # the unit of the scaled deviations
  max_miss_fraction: 0.001  # more samples than this missing the event: results printed, then exit 3

splitting:               # automatic domain splitting (ett expand --split TOL; docs/ett-format.md)
  tolerance: null        # null: a single map; a number: split until each box's error estimate meets it
  mode: relative         # relative: TOL x each output's std; absolute: TOL in the output's units
  max_depth: 12          # halvings of one box at most; a box there still above TOL is an error
  max_boxes: 256         # sub-domains at most
  k_sigma: null          # normal inputs are split over +-K sigma; null: smallest K with tail mass <= 1e-10
  outputs: null          # the outputs TOL applies to (null: all); the others are carried, unchecked
executor:                # where validate's Monte Carlo runs (--workers N / --scheduler ADDRESS override)
  workers: null          # null: local threads; N: a Dask LocalCluster of N processes on 127.0.0.1
                         # (needs pip install 'ettcli[dask]'); a scheduler address is a flag only

training:                # defaults of a case's `training:` block (ett train)
  epochs: 1000
  batch_size: 16         # observation pairs (trajectory) or samples (cloning) per step
  learning_rate: 0.01    # Adam
  lr_decay: 1.0          # learning rate multiplier after every epoch
  validation_fraction: 0.0
  gradient: auto         # trajectory mode: forward sensitivities or the Taylor adjoint (auto: by size)
  # tolerance: unset: settings.integrator.tolerance (eps). bench/train.py: 1e-8 halves the cost
  # of an iteration on small steps at no accuracy loss; set it per case when speed matters
  checkpoint_every: 50   # epochs between checkpoints (an interrupted run resumes with --resume)
  init_scale: 1.0        # scale of the last layer's initial weights
