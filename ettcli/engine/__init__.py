"""From a problem to a map: integrators, directional jets, the event map, segmented problems."""
