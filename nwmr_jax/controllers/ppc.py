"""Prescribed performance (4.28)-(4.31) and the global integral sliding-mode law (4.33)-(4.36)
of chapter 4, per output channel (docs/equations.md §11 and §12).

Prescribed performance (Bechlioulis & Rovithakis 2008): the funnel
rho(t) = (rho_0 - rho_inf) exp(-c t) + rho_inf (4.28) and the constraint
-sd rho < e < su rho (4.29). The transformation e = rho H(z*) with
H(z) = (su e^z - sd e^-z) / (e^z + e^-z) (4.30)-(4.31) has the inverse
    z* = 1/2 ln((lam + sd) / (su - lam)),   lam = e / rho,
with lam clamped to (-sd, su) shrunk by `clamp` (docs/equations.md §11: 1e-3) against the log
singularity, and the derivative z*' = r (e' - rho' e / rho), r = (1/(2 rho)) [1/(lam + sd) + 1/(su -
lam)]. A bounded z* keeps e strictly inside the funnel.

GISMC (docs/equations.md §12, after Choi et al. 2001 for the global term): the surface is
    delta = z*' + 2 k0 z* + k0^2 int z* dt - p(t),   p(t) = delta_0(0) exp(-lam_p t),
with delta_0(0) = z*'(0) + 2 k0 z*(0), so that delta(0) = 0 (no reaching phase). With
z*'' = r e'' + Phi, the law that makes delta' = -k2 delta - k1 tanh(delta / phi) asks for the
error acceleration
    e'' = (1/r) (-Phi - 2 k0 z*' - k0^2 z* + p' - k2 delta - k1 tanh(delta / phi)),
    Phi = r' (e' - rho' e / rho) - r (rho'/rho) e' - r ((rho'' rho - rho'^2) / rho^2) e,
with r' the total derivative of r(e, t) (a `jax.jvp`). With e = z1 - z1_d this is
z1'' = z1_d'' + e'', and the plant's N tau + Q + z3 = z1'' gives the torque (the scheme solves
the 2 x 2 system, docs/equations.md §12: z1 = the centre of mass, N = J M^-1 B invertible).
(4.33) writes z2_hat for z*' and (4.36) leaves out z1_d'' and the PPC Jacobian: corrected
as docs/equations.md §11-12 says.

What the funnel asks of the disturbance estimate: an error z3_tilde enters delta' as
r z3_tilde, and r ~ 1/rho grows to 1/rho_inf = 200 m^-1 at the defaults. On the double
integrator of tests/test_ppc.py (kappa defaults) an estimate error of 0.05 sin 2t keeps the
error inside the funnel; 0.5 sin 2t drove lam into the clamp, where the law loses its grip,
and the error ended at 19 mm against a 5.7 mm funnel. Hence the IDO with xi = 100 (docs/equations.md
§10).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..params import leaf, pytree_dataclass


@pytree_dataclass
class PPCParams:
    """Funnel (4.28)-(4.29) and transformation (4.30); defaults of docs/equations.md §11."""

    rho0: float = leaf(2.0, "funnel width rho_0 at t = 0; must exceed |e(0)|", gt=0, unit="m")
    rho_inf: float = leaf(0.005, "steady funnel width rho_inf", gt=0, unit="m")
    c: float = leaf(1.0, "funnel decay rate c of (4.28)", gt=0, unit="1/s")
    s_u: float = leaf(1.0, "upper bound factor su of (4.29): e < su rho", gt=0)
    s_d: float = leaf(1.0, "lower bound factor sd of (4.29): e > -sd rho", gt=0)
    clamp: float = leaf(1.0e-3, "lam = e/rho is kept this far inside (-sd, su)", gt=0, lt=0.5)


@pytree_dataclass
class GISMCParams:
    """Global integral sliding surface (4.33) and reaching law (4.36); the defaults of
    docs/equations.md §12."""

    kappa0: float = leaf(2.0, "surface gain kappa_0 (double pole of the error dynamics)", gt=0)
    kappa1: float = leaf(1.0, "switching gain kappa_1 of tanh(delta/phi)", ge=0)
    kappa2: float = leaf(15.0, "linear reaching gain kappa_2", ge=0, unit="1/s")
    lam_p: float = leaf(3.0, "decay rate lambda_p of the global term p(t)", gt=0, unit="1/s")
    phi: float = leaf(0.05, "boundary layer of tanh(delta/phi)", gt=0)


def funnel(p: PPCParams, t: Array) -> tuple[Array, Array, Array]:
    """(rho, rho', rho'') of (4.28) at t."""
    a = (p.rho0 - p.rho_inf) * jnp.exp(-p.c * t)
    return a + p.rho_inf, -p.c * a, p.c**2 * a


def _lam(p: PPCParams, e: Array, rho: Array) -> Array:
    return jnp.clip(e / rho, -p.s_d + p.clamp, p.s_u - p.clamp)


def transform(p: PPCParams, e: Array, rho: Array) -> Array:
    """z* = 1/2 ln((lam + sd)/(su - lam)), the inverse of e = rho H(z*)."""
    lam = _lam(p, e, rho)
    return 0.5 * jnp.log((lam + p.s_d) / (p.s_u - lam))


def H(p: PPCParams, z: Array) -> Array:
    """(4.30): H(z) = (su e^z - sd e^-z) / (e^z + e^-z)."""
    return (p.s_u * jnp.exp(z) - p.s_d * jnp.exp(-z)) / (jnp.exp(z) + jnp.exp(-z))


def jacobian(p: PPCParams, e: Array, rho: Array) -> Array:
    """r = dz*/de = (1/(2 rho)) [1/(lam + sd) + 1/(su - lam)]."""
    lam = _lam(p, e, rho)
    return 0.5 / rho * (1.0 / (lam + p.s_d) + 1.0 / (p.s_u - lam))


class Transformed(NamedTuple):
    z: Array  # z*
    dz: Array  # z*'
    r: Array  # dz*/de
    phi: Array  # z*'' - r e''


def transformed(p: PPCParams, t: Array, e: Array, de: Array) -> Transformed:
    """z*, z*' = r (e' - rho' e/rho), r and Phi (docs/equations.md §11-12) at (t, e, e')."""
    rho, drho, ddrho = funnel(p, t)

    def r_of(e_, t_):
        return jacobian(p, e_, funnel(p, t_)[0])

    r, dr = jax.jvp(r_of, (e, t), (de, jnp.ones_like(t)))
    u = de - drho * e / rho
    phi = dr * u - r * (drho / rho) * de - r * ((ddrho * rho - drho**2) / rho**2) * e
    return Transformed(transform(p, e, rho), r * u, r, phi)


class GISMCState(NamedTuple):
    """Integral of z* and the initial value delta_0(0) of the global term, per channel."""

    int_a: Array
    int_b: Array
    p0_a: Array
    p0_b: Array


def _untransformed(e: Array, de: Array) -> Transformed:
    """The identity in place of the funnel: z* = e, r = 1, Phi = 0."""
    return Transformed(e, de, jnp.ones_like(e), jnp.zeros_like(e))


def gismc_init(
    g: GISMCParams, pp: PPCParams, t0: Array, e, de, prescribed: bool = True, glob: bool = True
) -> GISMCState:
    """delta_0(0) = z*'(0) + 2 k0 z*(0) per channel (e, de: pairs (a, b)), so delta(0) = 0;
    without the global term (`glob=False`) p = 0. `prescribed=False` drops the funnel."""
    p0 = []
    for ei, dei in zip(e, de, strict=True):
        tr = transformed(pp, t0, ei, dei) if prescribed else _untransformed(ei, dei)
        p0.append((tr.dz + 2.0 * g.kappa0 * tr.z) * (1.0 if glob else 0.0))
    zero = 0.0 * p0[0]
    return GISMCState(zero, zero, p0[0], p0[1])


def gismc_step(
    g: GISMCParams,
    pp: PPCParams,
    s: GISMCState,
    t: Array,
    e,
    de,
    dt: float,
    prescribed: bool = True,
    switch_gains=None,
) -> tuple[GISMCState, tuple[Array, Array], tuple[Array, Array]]:
    """The error accelerations (e_a'', e_b'') the law asks for, and the surfaces (delta_a,
    delta_b); the integral of z* advances by forward Euler.

    `prescribed=False`: the same sliding law on the raw error (z* = e, an integral sliding
    mode; the baselines of Table 4.3). `switch_gains`: per-channel switching gains in place of
    kappa_1 (an adaptive law's estimates)."""
    decay = jnp.exp(-g.lam_p * t)
    k1s = (g.kappa1, g.kappa1) if switch_gains is None else switch_gains
    acc, deltas, zs = [], [], []
    for ei, dei, integral, p0, k1 in zip(
        e, de, (s.int_a, s.int_b), (s.p0_a, s.p0_b), k1s, strict=True
    ):
        tr = transformed(pp, t, ei, dei) if prescribed else _untransformed(ei, dei)
        pt = p0 * decay
        delta = tr.dz + 2.0 * g.kappa0 * tr.z + g.kappa0**2 * integral - pt
        rhs = (
            -tr.phi
            - 2.0 * g.kappa0 * tr.dz
            - g.kappa0**2 * tr.z
            - g.lam_p * pt
            - g.kappa2 * delta
            - k1 * jnp.tanh(delta / g.phi)
        )
        acc.append(rhs / tr.r)
        deltas.append(delta)
        zs.append(tr.z)
    new = GISMCState(s.int_a + zs[0] * dt, s.int_b + zs[1] * dt, s.p0_a, s.p0_b)
    return new, (acc[0], acc[1]), (deltas[0], deltas[1])
