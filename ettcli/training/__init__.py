"""Training networks in the dynamics: one loop for trajectory fitting and behavioural cloning."""
