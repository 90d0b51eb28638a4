"""Reference trajectories (lemniscate, square, waypoint paths) and the shipped mine map."""
