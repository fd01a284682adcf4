"""Automatic domain splitting: piecewise maps, their moments, the splitting driver."""
