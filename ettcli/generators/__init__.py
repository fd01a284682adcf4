"""Where training examples come from: optimal control (BGOE, collocation) and sampled targets; one dispatch by kind."""
