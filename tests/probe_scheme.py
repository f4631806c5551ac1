"""Test-only schemes whose metric is a known function of their gains (tests of robust/).

On the kinematic plant the commanded (v, omega) is applied as it is, and the metric
effort = sum over the N steps of dt (u1^2 + u2^2); a scheme that commands u1 = sqrt(c + f(x))
and u2 = 0, with x its gains, has effort = horizon * (c + f(x)) exactly: a metric that is a
known function of four drawn keys, through the same batches, draws and files as any scheme.

- `ishigami`: f = sin x1 + 7 sin^2 x2 + 0.1 x3^4 sin x1 (Ishigami and Homma 1990; x4 has no
  effect), c = 11 > -min f = 1 + 0.1 pi^4 on [-pi, pi]^3. Its Sobol indices are known in
  closed form (`ishigami_indices`).
- `peak`: f = -sum_i w_i (x_i - a_i)^2 with its maximum f = 0 at x = a = PEAK (inside a box
  of [-1, 1]^4), c = 20: the worst case of effort (its largest value) is at a.

Importing this module registers nothing (the registry is global: a scheme registered while
pytest collects would show in every other test's key reference); `registered()` adds them
for the tests that use them and removes them after.
"""

from __future__ import annotations

import contextlib
import math

import jax.numpy as jnp

import nwmr_jax as nw

PEAK = (0.3, -0.45, 0.6, -0.2)
WEIGHTS = (1.0, 2.0, 0.5, 1.5)


@nw.pytree_dataclass
class ProbeGains:
    x1: float = nw.leaf(0.0, "first input")
    x2: float = nw.leaf(0.0, "second input")
    x3: float = nw.leaf(0.0, "third input")
    x4: float = nw.leaf(0.0, "fourth input")


def _init(gains, ctx):
    return ()


def _scheme(name: str, f, c: float, doc: str) -> nw.Scheme:
    def step(gains, cstate, ctx):
        u1 = jnp.sqrt(c + f(gains))
        u2 = jnp.zeros_like(u1)
        return cstate, nw.Command(u1, u2, u1, u2), {}

    return nw.Scheme(name, "kinematic", ProbeGains, _init, step, doc)


def ishigami(g, a: float = 7.0, b: float = 0.1):
    return jnp.sin(g.x1) + a * jnp.sin(g.x2) ** 2 + b * g.x3**4 * jnp.sin(g.x1)


def peak(g):
    x = (g.x1, g.x2, g.x3, g.x4)
    return -sum(w * (xi - ai) ** 2 for w, xi, ai in zip(WEIGHTS, x, PEAK, strict=True))


def ishigami_indices(a: float = 7.0, b: float = 0.1) -> tuple[tuple, tuple]:
    """(S1, ST) of x1..x4 for x uniform on [-pi, pi]^4 (x4 unused), in closed form."""
    p = math.pi
    v1 = 0.5 * (1 + b * p**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * p**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return (v1 / v, v2 / v, 0.0, 0.0), ((v1 + v13) / v, v2 / v, v13 / v, 0.0)


SCHEMES = (
    _scheme("probe_ishigami", ishigami, 11.0, "test only: effort = horizon (11 + Ishigami(x))"),
    _scheme("probe_peak", peak, 20.0, "test only: effort = horizon (20 - |x - a|_w^2)"),
)


@contextlib.contextmanager
def registered():
    """The probe schemes registered inside the block, removed after it."""
    for s in SCHEMES:
        nw.register(s, overwrite=True)
    try:
        yield
    finally:
        for s in SCHEMES:
            nw.unregister(s.name)
