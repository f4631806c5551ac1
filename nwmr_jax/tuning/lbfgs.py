"""L-BFGS with a backtracking line search on the host (`optimizer.name = "lbfgs"`, and the
polish after CMA-ES).

The direction is optax's L-BFGS (`optax.scale_by_lbfgs`: the two-loop recursion over the last
`MEMORY` steps), a tiny jitted function, and its first step after a start or a reset of the
memory has length 1 (optax's is the gradient itself below length 1: a gradient of 1e-3 in u
took steps of 1e-3, and every reset on a kinked objective went back to them); the line
search runs here, on the host, one call of the tune's compiled value-and-gradient per trial
point (forward mode for few gains). Why not `optax.lbfgs` as it is: its zoom line search runs
inside the update as a `while_loop` that traces the objective a second time (a second compile
of the closed loop) and differentiates it in reverse mode (4-6x the cost of forward mode
here), and its trial points cannot be counted against the budget, rejected by the
non-finite rule or written to history.csv. Why not SciPy's L-BFGS-B: at the first non-finite
trial (a diverged draw) it stops and reports convergence instead of backtracking.

Optimizer coordinates u: z = z0 + S u (z the tuned gains' unconstrained coordinates, S a
matrix): for `lbfgs` S = sigma I (the first trial step has length sigma in z), for the polish
S = sigma B D from CMA-ES's final state (C = B D^2 B^T), so the first trial step is one
standard deviation of CMA-ES's last search distribution along the preconditioned gradient.

The line search (Nocedal & Wright, Algorithm 3.1, with their safeguarded quadratic step):
from step t = 1 along d = -P g, a trial is accepted only where the objective is finite and
lower than the accepted point's by at least c1 t |g.d| (Armijo, c1 = 1e-4), so the objective
never goes up; a non-finite trial is rejected and the step halved (the trial point moves
halfway back to the accepted point, the rule of every tuner here); a finite trial that is
not low enough moves to the minimum of the quadratic through it, within [0.1 t, 0.5 t]. A
pair (s, y) with s.y <= 0 (no curvature information) resets the memory. Stops: "converged"
(`tol` over `window` accepted steps, or a zero gradient), "stalled" (no decrease after
`MAX_HALVINGS` shortened trials), "budget" / "steps" (the ledger cannot pay one more trial),
"max_retries" (more consecutive non-finite trials than `max_retries`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .stopping import converged

MEMORY = 10  # the (s, y) pairs L-BFGS keeps
C1 = 1e-4  # Armijo's sufficient decrease
MAX_HALVINGS = 10  # a trial step down to ~1e-3 of the first before the search stalls


def minimize(
    evaluate: Callable[[np.ndarray], tuple[float, np.ndarray, bool]],
    refuse: Callable[[], str],
    f0: float,
    g0: np.ndarray,
    tol: float,
    window: int,
    max_retries: int,
) -> str:
    """L-BFGS from u = 0 (objective f0, gradient g0 there); return the stop reason.

    evaluate(u) -> (objective, gradient in u, finite): one trial point (the caller records
    it, charges it and keeps the best); refuse() -> "" if one more trial may be paid, else
    the reason ("budget", "steps").
    """
    import optax  # deferred, as loop.make_optimizer does: only a gradient phase needs it

    tx = optax.scale_by_lbfgs(memory_size=MEMORY)
    update = jax.jit(tx.update)
    u = np.zeros_like(g0)
    f, g = float(f0), np.asarray(g0, np.float64)
    state = tx.init(jnp.asarray(u))
    direction, state = update(jnp.asarray(g), state, jnp.asarray(u))
    bests, fails, fresh = [f], 0, True
    while True:
        if not np.any(g):
            return "converged"
        d = -np.asarray(direction, np.float64)
        slope = float(g @ d)
        if not slope < 0:  # not a descent direction: restart from the scaled gradient
            state = tx.init(jnp.asarray(u))
            direction, state = update(jnp.asarray(g), state, jnp.asarray(u))
            d = -np.asarray(direction, np.float64)
            slope, fresh = float(g @ d), True
        if fresh:  # without curvature pairs the first trial step has length 1 (sigma in z)
            d, slope = d / np.linalg.norm(d), slope / np.linalg.norm(d)
            fresh = False
        t, shortened = 1.0, 0
        while True:
            if reason := refuse():
                return reason
            f_t, g_t, ok = evaluate(u + t * d)
            if ok and f_t <= f + C1 * t * slope:
                break
            if not ok:
                fails += 1
                if fails > max_retries:
                    return "max_retries"
                t *= 0.5
            else:
                fails = 0
                q = -slope * t * t / (2.0 * (f_t - f - slope * t))
                t = float(np.clip(q, 0.1 * t, 0.5 * t))
            shortened += 1
            if shortened > MAX_HALVINGS:
                return "stalled"
        fails = 0
        u_new, g_new = u + t * d, np.asarray(g_t, np.float64)
        if float((u_new - u) @ (g_new - g)) <= 0:  # no curvature: forget the memory
            state, fresh = tx.init(jnp.asarray(u_new)), True
        direction, state = update(jnp.asarray(g_new), state, jnp.asarray(u_new))
        u, f, g = u_new, float(f_t), g_new
        bests.append(f)
        if converged(bests, tol, window):
            return "converged"
