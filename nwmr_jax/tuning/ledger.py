"""What a tune spends: forward-equivalents, candidates, gradients and wall time, per phase.

One `Ledger` runs through every phase of a tune (CMA-ES and its restarts, the polish, a
gradient method), so a history row's counts and `wall_s` keep running across phases and the
manifest's totals are the sums of the phases'. The unit is the forward-equivalent: one
objective evaluation of one candidate over the batch of draws costs 1, one value-and-gradient
costs `gradient_cost` (its CPU time over a forward pass's, measured once per run by
`measure_gradient_cost`, or `optimizer.gradient_cost` when given). A CMA-ES generation costs
its number of candidates (padded copies of the start at step 0 are not counted).

The cap is the whole tune's: `optimizer.budget` forward-equivalents (0: none) and
`optimizer.steps` history rows after the start (every generation, gradient step and line-search
trial is a row), polish included; `nwmr tune --steps N` sets the latter.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import jax

ROUNDS = 5  # interleaved timing rounds of the gradient cost; the fastest of each counts


class Ledger:
    """The running cost of one tune (see the module docstring)."""

    def __init__(self, budget: float = 0.0, steps: int = 0, gradient_cost: float = 1.0):
        self.budget = float(budget)  # forward-equivalents, 0: no cap
        self.steps = int(steps)  # history rows after the start, 0: no cap
        self.gradient_cost = float(gradient_cost)
        self.t0 = time.perf_counter()
        self.candidates = 0
        self.gradients = 0
        self.rows = 0  # history rows (the start included)
        self.phases: dict[str, dict] = {}

    @property
    def spent(self) -> float:
        return self.candidates + self.gradient_cost * self.gradients

    def wall(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        """Forward-equivalents left (inf without a budget)."""
        return self.budget - self.spent if self.budget > 0 else math.inf

    def steps_left(self) -> float:
        """History rows left after the start (inf without a cap)."""
        return self.steps - max(0, self.rows - 1) if self.steps > 0 else math.inf

    def refusal(
        self, candidates: int = 0, gradients: int = 0, slack: float = 0.0, slack_rows: int = 0
    ) -> str:
        """ "" if one more row of this cost fits the step cap and the budget, keeping `slack`
        forward-equivalents and `slack_rows` rows for a later phase; else "steps" or
        "budget", the cap it would break."""
        if self.steps_left() - slack_rows < 1:
            return "steps"
        if candidates + self.gradient_cost * gradients > self.left() - slack + 1e-9:
            return "budget"
        return ""

    def charge(self, phase: str, candidates: int = 0, gradients: int = 0) -> dict:
        """Count one history row of `phase`; return the row's running totals."""
        self.candidates += candidates
        self.gradients += gradients
        self.rows += 1
        p = self.phases.setdefault(
            phase, {"candidates": 0, "gradients": 0, "forward_equivalents": 0.0, "rows": 0}
        )
        p["candidates"] += candidates
        p["gradients"] += gradients
        p["forward_equivalents"] += candidates + self.gradient_cost * gradients
        p["rows"] += 1
        return self.totals()

    def totals(self) -> dict:
        return {
            "forward_equivalents": round(self.spent, 6),
            "candidates": self.candidates,
            "gradients": self.gradients,
            "wall_s": self.wall(),
        }

    def report(self) -> dict:
        """The manifest's `cost`: the totals, the cap and each phase's share."""
        return {
            **self.totals(),
            "gradient_cost_x_forward": self.gradient_cost,
            "budget": self.budget,
            "steps": self.steps,
            "phases": {k: dict(v) for k, v in self.phases.items()},
        }


def cpu_times(progs: dict[str, Callable], *args, rounds: int = ROUNDS) -> dict[str, float]:
    """CPU time (all threads) of each program on `args`: the fastest of `rounds` rounds after
    a warm-up call each, the programs interleaved within a round, so that a slow stretch of a
    shared machine slows every program alike instead of one ratio."""
    for f in progs.values():
        jax.block_until_ready(f(*args))
    best = dict.fromkeys(progs, math.inf)
    for _ in range(rounds):
        for name, f in progs.items():
            t = time.process_time()
            jax.block_until_ready(f(*args))
            best[name] = min(best[name], time.process_time() - t)
    return best


def measure_gradient_cost(forward: Callable, vg: Callable, *args, rounds: int = ROUNDS) -> float:
    """The value-and-gradient's CPU time over the forward pass's (`cpu_times`), at least 1."""
    t = cpu_times({"forward": forward, "vg": vg}, *args, rounds=rounds)
    return max(1.0, t["vg"] / max(t["forward"], 1e-9))


def flops_ratio(forward, vg) -> float | None:
    """The compiled value-and-gradient's flops over the forward pass's (XLA's cost analysis of
    the two compiled programs): the gradient's price in arithmetic, the same on every run of
    a program (its CPU time is not: docs/tuning.md "The default"); None where XLA gives no
    flops (a stand-in without them)."""

    def flops(c) -> float:
        a = c.cost_analysis()
        a = a[0] if isinstance(a, list) else a
        return float((a or {}).get("flops", 0.0))

    try:
        f, g = flops(forward), flops(vg)
    except (AttributeError, TypeError):  # not a compiled program
        return None
    return g / f if f > 0 and g > 0 else None
