"""The vehicle's physics: 6-DOF dynamics, thrusters, and the world (tank, obstacles, ring)."""
