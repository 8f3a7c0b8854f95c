"""The vehicle and its world: parameters, tank, obstacles, thrust curve, rotations (pure numpy)."""
