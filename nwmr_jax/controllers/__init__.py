"""Controllers: kinematic tracking laws (outer loop) and velocity/torque laws (inner loop)."""
