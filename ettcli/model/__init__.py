"""What is expanded, as plain data: the problem, integrator options, and the ODE system as heyoka expressions (the safe expression parser, networks, gravity fields)."""
