"""Truncated multivariate polynomials and the inversion of polynomial maps (numpy only)."""
