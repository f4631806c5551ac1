"""Mamdani gain scheduling of the Kanayama gains (section 3.3.2, Tables 3.7-3.9, notes 9).

Each gain k in (k_x, k_y, k_theta) has a 9 x 9 rule table (rows: the error's rate de, columns:
the error e, both NL, NB, NM, NS, Z, PS, PM, PB, PL); k_x is scheduled from (x_e, x_e'), k_y
from (y_e, y_e'), k_theta from (theta_e, theta_e'), the rates from the error dynamics (2.8).
Table 3.9's header reads "k_x"; it is k_theta's table (notes 9).

Inference (notes 9):
- inputs normalised e_n = sat(e / e_scale), de_n = sat(de / de_scale) to [-1, 1];
- 9 triangles centred at -1, -0.75, ..., 1 with half-width 0.25 on inputs and output (the end
  ones are shoulders on the inputs; on the output universe [-1, 1] they are half triangles);
- min for AND and for implication, max aggregation, centroid defuzzification.

The centroid is computed exactly, in closed form, for the continuous aggregate instead of on
201 sample points (notes 9): between two adjacent output centres only two triangles are
non-zero, so on each of the 8 segments the aggregate is max(min(a, 1 - s), min(b, s)) in the
segment's coordinate s in [0, 1], with a, b the two labels' clip levels; it follows the first
term up to the crossing s* and the second after, and both integrals are polynomials. This is
what a 201-point centroid approximates (tests/test_fuzzy.py checks both against a dense NumPy
integration of the aggregate), at a fraction of the cost of sampling.

The output u in [-1, 1] maps to a gain that stays positive, k_target = k0 (1 + spread u)
(notes 9: spread 0.5, k in [0.5 k0, 1.5 k0]), and the applied gain follows it through a
first-order lag of time constant tau (exact for a held target), since V holds 1/k_y.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from ..params import leaf, pytree_dataclass
from .kinematic import KanayamaGains

LABELS = ("NL", "NB", "NM", "NS", "Z", "PS", "PM", "PB", "PL")
CENTRES = np.linspace(-1.0, 1.0, 9)
HALF_WIDTH = 0.25

# rows: de = NL .. PL; columns: e = NL .. PL (Tables 3.7, 3.8, 3.9 as printed)
_TABLES = {
    "k_x": """
        PM PM PM PM PM PB PB PB PL
        PM PM PM PM PM PB PB PB PL
        PS PM PM PM PM PM PB PB PL
        PS PS PS PS PS PM PM PM PB
        Z  Z  Z  Z  Z  PS PM PM PB
        NS NS Z  Z  Z  PS PS PS PS
        NM NM NS NS NS NS Z  PS PS
        NL NB NM NS Z  Z  Z  PS PS
        NL NB NM NS Z  Z  Z  PS PS
    """,
    "k_y": """
        PB PM PS Z  NS NS NM NB NL
        PB PM PM Z  NS NS NM NB NL
        PB PM PM Z  NS NS NM NM NL
        PL PB PM PS Z  NS NS NM NB
        PL PB PM PS Z  Z  NS NS NB
        PL PB PM PS Z  Z  NS NS NM
        PL PB PM PS Z  Z  NS Z  PS
        PL PB PB PS Z  Z  Z  Z  PS
        PL PB PB PS Z  Z  Z  Z  PS
    """,
    "k_theta": """
        PB PM PM Z  NS NS NM NB NL
        PB PM PM Z  NS NS NM NB NL
        PL PB PM PS Z  NS NS NM NB
        PL PB PM PS Z  Z  NS NS NM
        PL PB PM PS Z  Z  NS NS NM
        PL PB PM PS Z  Z  NS Z  PS
        PL PB PM PS Z  Z  NS Z  PS
        PL PB PB PS Z  Z  Z  Z  PS
        PL PB PB PS Z  Z  Z  Z  PS
    """,
}


def rule_table(gain: str) -> np.ndarray:
    """The 9 x 9 table of output label indices (0 = NL .. 8 = PL) of `gain`, [de, e]."""
    rows = [r.split() for r in _TABLES[gain].strip().splitlines()]
    table = np.array([[LABELS.index(c) for c in r] for r in rows], dtype=np.int32)
    assert table.shape == (9, 9)
    return table


def _cells_by_label(table: np.ndarray) -> np.ndarray:
    """For each output label, the flat indices of its rule cells, padded with 81 (a zero)."""
    flat = table.reshape(-1)
    cells = [np.flatnonzero(flat == label) for label in range(9)]
    width = max(1, max(len(c) for c in cells))
    out = np.full((9, width), 81, dtype=np.int32)
    for label, c in enumerate(cells):
        out[label, : len(c)] = c
    return out


_CELLS = {g: _cells_by_label(rule_table(g)) for g in _TABLES}


def memberships(x: Array) -> Array:
    """Degrees of the 9 input sets for x already in [-1, 1] (a partition of unity), shape (9,)."""
    return jnp.maximum(0.0, 1.0 - jnp.abs(x - CENTRES) / HALF_WIDTH)


def clip_levels(gain: str, e_n: Array, de_n: Array) -> Array:
    """Each output label's clip level: the max over its rules of min(mu_de, mu_e), shape (9,)."""
    w = jnp.minimum(memberships(de_n)[:, None], memberships(e_n)[None, :]).reshape(81)
    w = jnp.concatenate([w, jnp.zeros((1,), w.dtype)])
    return jnp.max(w[_CELLS[gain]], axis=1)


def centroid(levels: Array) -> Array:
    """Exact centroid of max_L min(levels[L], triangle_L(y)) over y in [-1, 1]."""
    a, b = levels[:-1], levels[1:]
    # crossing of min(a, 1 - s) (non-increasing) and min(b, s) (non-decreasing) on [0, 1]
    s_x = jnp.where(a <= b, jnp.minimum(a, 0.5), jnp.maximum(1.0 - b, 0.5))
    # [0, s_x]: min(a, 1 - s) = a up to p = 1 - a, then 1 - s
    p = jnp.clip(1.0 - a, 0.0, s_x)
    i0 = a * p + (s_x - p) - (s_x**2 - p**2) / 2
    i1 = a * p**2 / 2 + (s_x**2 - p**2) / 2 - (s_x**3 - p**3) / 3
    # [s_x, 1]: min(b, s) = s up to q = b, then b
    q = jnp.clip(b, s_x, 1.0)
    i0 = i0 + (q**2 - s_x**2) / 2 + b * (1.0 - q)
    i1 = i1 + (q**3 - s_x**3) / 3 + b * (1.0 - q**2) / 2
    # back to y = c_L + 0.25 s (dy = 0.25 ds); the common factor 0.25 cancels in the ratio
    area = jnp.sum(i0)
    moment = jnp.sum(CENTRES[:-1] * i0 + HALF_WIDTH * i1)
    return moment / jnp.where(area > 0, area, 1.0)


def infer(gain: str, e: Array, de: Array, e_scale: Array, de_scale: Array) -> Array:
    """Mamdani output u in [-1, 1] of `gain`'s table for error e and its rate de."""
    e_n = jnp.clip(e / e_scale, -1.0, 1.0)
    de_n = jnp.clip(de / de_scale, -1.0, 1.0)
    return centroid(clip_levels(gain, e_n, de_n))


@pytree_dataclass
class FuzzyParams:
    """Scheduling of the Kanayama gains around the nominal k0 (notes 9's defaults)."""

    e_scale: float = leaf(0.5, "error that saturates the fuzzy input, e_n = sat(e/e_scale)", gt=0)
    de_scale: float = leaf(1.0, "error rate that saturates the rate input", gt=0, unit="1/s")
    spread: float = leaf(0.5, "gain range k0 (1 +- spread); < 1 keeps the gains > 0", ge=0, lt=1)
    tau: float = leaf(0.05, "time constant of the first-order lag on the gains", gt=0, unit="s")


GAINS = ("k_x", "k_y", "k_theta")


class FuzzyState(NamedTuple):
    """The applied (lagged) gains."""

    k_x: Array
    k_y: Array
    k_theta: Array


def init(k0: KanayamaGains, zero: Array) -> FuzzyState:
    """Start at the nominal gains."""
    return FuzzyState(k0.k_x + zero, k0.k_y + zero, k0.k_theta + zero)


def targets(p: FuzzyParams, k0: KanayamaGains, errors, rates) -> FuzzyState:
    """k_target = k0 (1 + spread u) per gain, u from its table at (e, de)."""
    out = []
    for g, e, de in zip(GAINS, errors, rates, strict=True):
        u = infer(g, e, de, p.e_scale, p.de_scale)
        out.append(getattr(k0, g) * (1.0 + p.spread * u))
    return FuzzyState(*out)


def gains(s: FuzzyState) -> KanayamaGains:
    return KanayamaGains(k_x=s.k_x, k_y=s.k_y, k_theta=s.k_theta)


def lag(p: FuzzyParams, s: FuzzyState, target: FuzzyState, dt: float) -> FuzzyState:
    """Exact first-order lag step towards a held target: k + (target - k)(1 - exp(-dt/tau))."""
    a = 1.0 - jnp.exp(-dt / p.tau)
    return FuzzyState(*(k + a * (kt - k) for k, kt in zip(s, target, strict=True)))


def rates(p: FuzzyParams, s: FuzzyState, target: FuzzyState) -> FuzzyState:
    """The lag's time derivatives (target - k) / tau at the start of the period."""
    return FuzzyState(*((kt - k) / p.tau for k, kt in zip(s, target, strict=True)))
