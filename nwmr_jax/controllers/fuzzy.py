"""Mamdani gain scheduling of the Kanayama gains (section 3.3.2, Tables 3.7-3.9, docs/equations.md
§9).

Each gain k in (k_x, k_y, k_theta) has a 9 x 9 rule table (rows: the error's rate de, columns:
the error e, both NL, NB, NM, NS, Z, PS, PM, PB, PL); k_x is scheduled from (x_e, x_e'), k_y
from (y_e, y_e'), k_theta from (theta_e, theta_e'), the rates from the error dynamics (2.8).
Table 3.9's header reads "k_x"; it is k_theta's table (docs/equations.md §9).

Inference (docs/equations.md §9):
- inputs normalised e_n = sat(e / e_scale), de_n = sat(de / de_scale) to [-1, 1];
- 9 triangles centred at -1, -0.75, ..., 1 with half-width 0.25 on inputs and output (the end
  ones are shoulders on the inputs; on the output universe [-1, 1] they are half triangles);
- min for AND and for implication, max aggregation, centroid defuzzification.

The centroid is computed exactly, in closed form, for the continuous aggregate instead of on
201 sample points (docs/equations.md §9): between two adjacent output centres only two triangles are
non-zero, so on each of the 8 segments the aggregate is max(min(a, 1 - s), min(b, s)) in the
segment's coordinate s in [0, 1], with a, b the two labels' clip levels; it follows the first
term up to the crossing s* and the second after, and both integrals are polynomials. This is
what a 201-point centroid approximates (tests/test_fuzzy.py checks both against a dense NumPy
integration of the aggregate), at a fraction of the cost of sampling.

The output u in [-1, 1] maps to a gain that stays positive, k_target = k0 (1 + spread u)
(docs/equations.md §9: spread 0.5, k in [0.5 k0, 1.5 k0]), and the applied gain follows it through a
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
_THIRD = 1.0 / 3.0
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


def _packed_cells(table: np.ndarray) -> np.ndarray:
    """For each cell (j0, i0) of the 8 x 8 grid of input cells, the labels of its 4 rules
    (j0, i0), (j0, i0 + 1), (j0 + 1, i0), (j0 + 1, i0 + 1) packed 4 bits each: one gather per
    inference instead of four."""
    t = table.astype(np.int32)
    return (t[:-1, :-1] | t[:-1, 1:] << 4 | t[1:, :-1] << 8 | t[1:, 1:] << 12).reshape(-1)


_PACKED = {g: _packed_cells(rule_table(g)) for g in _TABLES}


def _fired(gain: str, e_n: Array, de_n: Array):
    """The (at most) 4 rules that fire: their output labels and strengths.

    The input sets are a partition of unity with at most two neighbours non-zero, so only the
    4 rules of the cell (j0, i0) .. (j0 + 1, i0 + 1) fire: their labels come from the table
    (one gather of the cell's packed labels), their strengths from the two fractional
    positions. Written on scalars (one array per quantity after vmap), which is what makes it
    cheap in the batched closed loop.
    """
    fe, fd = (e_n + 1.0) * 4.0, (de_n + 1.0) * 4.0
    i0 = jnp.clip(jnp.floor(fe), 0.0, 7.0)
    j0 = jnp.clip(jnp.floor(fd), 0.0, 7.0)
    ae, ad = fe - i0, fd - j0  # degree of the upper neighbour of each input
    packed = jnp.asarray(_PACKED[gain])[(j0 * 8 + i0).astype(jnp.int32)]
    labels = tuple((packed >> shift) & 15 for shift in (0, 4, 8, 12))
    strengths = (
        jnp.minimum(1.0 - ad, 1.0 - ae),
        jnp.minimum(1.0 - ad, ae),
        jnp.minimum(ad, 1.0 - ae),
        jnp.minimum(ad, ae),
    )
    return labels, strengths


def _level(labels, strengths, label) -> Array:
    """The clip level of output label `label`: the max strength of the fired rules with it."""
    w = [jnp.where(lab == label, st, 0.0 * st) for lab, st in zip(labels, strengths, strict=True)]
    return jnp.maximum(jnp.maximum(w[0], w[1]), jnp.maximum(w[2], w[3]))


def clip_levels(gain: str, e_n: Array, de_n: Array) -> tuple[Array, ...]:
    """Each output label's clip level, the max over its rules of min(mu_de, mu_e): 9 scalars."""
    labels, strengths = _fired(gain, e_n, de_n)
    return tuple(_level(labels, strengths, label) for label in range(9))


def _segment(a: Array, b: Array) -> tuple[Array, Array]:
    """int_0^1 f ds and int_0^1 s f ds of f = max(min(a, 1 - s), min(b, s))."""
    # crossing of min(a, 1 - s) (non-increasing) and min(b, s) (non-decreasing) on [0, 1]
    s_x = jnp.where(a <= b, jnp.minimum(a, 0.5), jnp.maximum(1.0 - b, 0.5))
    # [0, s_x]: min(a, 1 - s) = a up to p = 1 - a, then 1 - s;
    # [s_x, 1]: min(b, s) = s up to q = b, then b
    p = jnp.clip(1.0 - a, 0.0, s_x)
    q = jnp.clip(b, s_x, 1.0)
    s2, p2, q2 = s_x * s_x, p * p, q * q
    # (products by 1/2 and 1/3: a vector division costs many multiplications)
    i0 = a * p + (s_x - p) + 0.5 * (q2 - 2.0 * s2 + p2) + b * (1.0 - q)
    i1 = 0.5 * (a * p2 + s2 - p2 + b * (1.0 - q2)) + _THIRD * (q2 * q - 2.0 * s2 * s_x + p2 * p)
    return i0, i1


def centroid(levels) -> Array:
    """Exact centroid of max_L min(levels[L], triangle_L(y)) over y in [-1, 1] (9 levels)."""
    area = moment = 0.0
    for seg in range(8):
        i0, i1 = _segment(levels[seg], levels[seg + 1])
        # back to y = c_L + 0.25 s (dy = 0.25 ds); the common factor 0.25 cancels in the ratio
        area = area + i0
        moment = moment + float(CENTRES[seg]) * i0 + HALF_WIDTH * i1
    return moment / jnp.where(area > 0, area, 1.0)


def _span(table: np.ndarray) -> int:
    b = np.stack([table[:-1, :-1], table[:-1, 1:], table[1:, :-1], table[1:, 1:]])
    return int((b.max(0) - b.min(0)).max())


# the labels fired in one input cell span at most SPAN[gain] labels (2 for k_x, 3 for k_y and
# k_theta), so the aggregate is zero outside the SPAN + 2 segments from the lowest fired
# label - 1 on
SPAN = {g: _span(rule_table(g)) for g in _TABLES}


def fast_centroid(gain: str, e_n: Array, de_n: Array) -> Array:
    """`centroid(clip_levels(...))` over only the segments the fired rules reach."""
    labels, strengths = _fired(gain, e_n, de_n)
    low = jnp.minimum(jnp.minimum(labels[0], labels[1]), jnp.minimum(labels[2], labels[3]))
    first = low - 1  # the segment [c_low - 1, c_low] carries low's left half
    span = SPAN[gain]
    lv = [_level(labels, strengths, first + k) for k in range(span + 3)]
    area = moment = 0.0
    for k in range(span + 2):
        seg = first + k
        valid = (seg >= 0) & (seg <= 7)  # segments outside [-1, 1] do not count
        i0, i1 = _segment(lv[k], lv[k + 1])
        i0, i1 = jnp.where(valid, i0, 0.0), jnp.where(valid, i1, 0.0)
        area = area + i0
        moment = moment + (-1.0 + HALF_WIDTH * seg.astype(i0.dtype)) * i0 + HALF_WIDTH * i1
    return moment / jnp.where(area > 0, area, 1.0)


def infer(gain: str, e: Array, de: Array, e_scale: Array, de_scale: Array) -> Array:
    """Mamdani output u in [-1, 1] of `gain`'s table for error e and its rate de."""
    # (by the reciprocal of the unbatched scale: a vector division costs many products)
    e_n = jnp.clip(e * (1.0 / e_scale), -1.0, 1.0)
    de_n = jnp.clip(de * (1.0 / de_scale), -1.0, 1.0)
    return fast_centroid(gain, e_n, de_n)


@pytree_dataclass
class FuzzyParams:
    """Scheduling of the Kanayama gains around the nominal k0 (docs/equations.md §9's defaults)."""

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
