"""Statistics of a map: distributions, exact moments, probabilities, quantiles, trust."""
