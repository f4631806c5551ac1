"""State, disturbance and fault observers, one module each, as (init, step) pairs."""
