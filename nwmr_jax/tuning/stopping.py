"""When a tune stops: the convergence test shared by every optimizer."""

from __future__ import annotations


def converged(best: list[float], tol: float, window: int) -> bool:
    """The best objective improved by at most `tol` (relative) over the last `window` steps."""
    if tol <= 0 or len(best) <= window:
        return False
    old, new = best[-1 - window], best[-1]
    return old - new <= tol * abs(old)
