"""Planning: min-jerk primitives, sound feasibility/collision checks, goal sampling, planner."""
