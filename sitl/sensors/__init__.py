"""The simulated sensors: the camera that detects the ring."""
