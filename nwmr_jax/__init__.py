"""nwmr_jax: Monte-Carlo studies of fault-tolerant trajectory tracking for wheeled mobile robots."""

__version__ = "0.1.0"
