"""Mamdani gain scheduling (Tables 3.7-3.9, docs/equations.md §9) against a dense NumPy Mamdani, and
the FB-IFO-SMC-ESO closed loop (section 3.3)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax import config
from nwmr_jax.controllers import fuzzy
from nwmr_jax.shipped import config_dir
from nwmr_jax.sim import make_rollout

GAINS = ("k_x", "k_y", "k_theta")


def numpy_mamdani(table: np.ndarray, e_n: float, de_n: float, points: int) -> float:
    """All 81 rules, min AND / implication, max aggregation, centroid by the trapezoid rule on
    `points` points of [-1, 1]; triangles of half-width 0.25 at -1, -0.75, ..., 1."""
    c = np.linspace(-1.0, 1.0, 9)

    def mu(x):
        return np.maximum(0.0, 1.0 - np.abs(x - c) / 0.25)

    y = np.linspace(-1.0, 1.0, points)
    out_sets = np.maximum(0.0, 1.0 - np.abs(y[None, :] - c[:, None]) / 0.25)  # (9, points)
    agg = np.zeros_like(y)
    m_e, m_de = mu(e_n), mu(de_n)
    for j in range(9):  # de
        for i in range(9):  # e
            w = min(m_de[j], m_e[i])
            if w > 0:
                agg = np.maximum(agg, np.minimum(w, out_sets[table[j, i]]))
    return float(np.trapezoid(y * agg, y) / np.trapezoid(agg, y))


@pytest.fixture(scope="module")
def samples():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.0, 1.0, (40, 2))
    grid = np.array([[a, b] for a in (-1.0, -0.6, 0.0, 0.3, 1.0) for b in (-1.0, 0.125, 1.0)])
    return np.concatenate([pts, grid])


@pytest.mark.parametrize("gain", GAINS)
def test_exact_centroid_matches_dense_numpy_mamdani(gain, samples):
    table = fuzzy.rule_table(gain)
    f = jax.jit(lambda e, de: fuzzy.centroid(fuzzy.clip_levels(gain, e, de)))
    fast = jax.jit(lambda e, de: fuzzy.fast_centroid(gain, e, de))  # what `infer` runs
    for e_n, de_n in samples:
        got = float(f(e_n, de_n))
        # float64; the trapezoid rule on 200001 points is within ~1e-9 of the integral
        want = numpy_mamdani(table, e_n, de_n, 200_001)
        assert got == pytest.approx(want, abs=1e-8), (gain, e_n, de_n)
        assert float(fast(e_n, de_n)) == pytest.approx(got, abs=1e-14), (gain, e_n, de_n)
        # the 201-point centroid of docs/equations.md §9 is an approximation of the same value
        assert abs(numpy_mamdani(table, e_n, de_n, 201) - got) < 1e-2


def test_tables_as_printed():
    """Spot checks of the transcription against Tables 3.7-3.9 ([de, e], NL..PL)."""
    lab = {g: np.array(fuzzy.LABELS)[fuzzy.rule_table(g)] for g in GAINS}
    assert list(lab["k_x"][0]) == ["PM"] * 5 + ["PB"] * 3 + ["PL"]
    assert list(lab["k_x"][:, 0]) == ["PM", "PM", "PS", "PS", "Z", "NS", "NM", "NL", "NL"]
    assert list(lab["k_y"][6]) == ["PL", "PB", "PM", "PS", "Z", "Z", "NS", "Z", "PS"]
    assert list(lab["k_theta"][2]) == ["PL", "PB", "PM", "PS", "Z", "NS", "NS", "NM", "NB"]
    for g in GAINS:  # zero error and rate: rule Z -> Z in every table
        assert lab[g][4, 4] == "Z"


def test_zero_error_keeps_the_nominal_gains():
    p = fuzzy.FuzzyParams()
    k0 = fuzzy.KanayamaGains()
    zero = jnp.zeros(())
    t = fuzzy.targets(p, k0, (zero, zero, zero), (zero, zero, zero))
    np.testing.assert_allclose([float(t.k_x), float(t.k_y), float(t.k_theta)], [2.0, 10.0, 4.0])


def test_output_range_and_gain_bounds(samples):
    p = fuzzy.FuzzyParams()
    k0 = fuzzy.KanayamaGains()
    e = jnp.asarray(samples[:, 0] * 2.0)  # beyond e_scale: saturates
    de = jnp.asarray(samples[:, 1] * 3.0)
    t = jax.vmap(lambda a, b: fuzzy.targets(p, k0, (a, a, a), (b, b, b)))(e, de)
    for g, k in zip(GAINS, t, strict=True):
        kk = getattr(k0, g)
        assert np.all(np.asarray(k) >= 0.5 * kk - 1e-12) and np.all(np.asarray(k) <= 1.5 * kk)


def test_lag_is_the_exact_exponential():
    p = fuzzy.FuzzyParams(tau=0.05)
    s = fuzzy.init(fuzzy.KanayamaGains(), jnp.zeros(()))
    target = fuzzy.FuzzyState(jnp.asarray(3.0), jnp.asarray(5.0), jnp.asarray(6.0))
    dt, n = 1e-3, 80
    for _ in range(n):
        s = fuzzy.lag(p, s, target, dt)
    decay = np.exp(-n * dt / 0.05)
    np.testing.assert_allclose(float(s.k_x), 3.0 + (2.0 - 3.0) * decay, rtol=1e-12)
    np.testing.assert_allclose(float(s.k_y), 5.0 + (10.0 - 5.0) * decay, rtol=1e-12)


def _cfg(stem: str, horizon: float, scheme: str | None = None):
    cfg = config.load(config_dir() / f"{stem}.toml")
    n = round(horizon / cfg.spec.dt)
    spec = dataclasses.replace(cfg.spec, n_steps=n, record_every=10)
    if scheme is not None:
        spec = dataclasses.replace(spec, scheme=scheme)
    return cfg, spec


def test_without_spread_it_is_kanayama_smc_eso():
    """spread = 0 keeps every gain at k0 with zero rate: the loop is kanayama_smc_eso's."""
    cfg, spec = _cfg("ch3_3_case2", 3.0)
    g = cfg.scenario.gains
    p = dataclasses.replace(
        cfg.scenario, gains=dataclasses.replace(g, fuzzy=fuzzy.FuzzyParams(spread=0.0))
    )
    _, s_f = jax.jit(make_rollout(spec, record=True))(p)
    from nwmr_jax.schemes.ch3_3 import SMCESOGains

    base = SMCESOGains(
        kinematic=g.kinematic, observer=g.observer, compensate=g.compensate, smc=g.smc, eso=g.eso
    )
    spec_b = dataclasses.replace(spec, scheme="kanayama_smc_eso")
    _, s_b = jax.jit(make_rollout(spec_b, record=True))(dataclasses.replace(p, gains=base))
    for k in ("x", "y", "theta", "v", "omega", "u1", "u2", "dv_hat", "Dv_hat"):
        np.testing.assert_allclose(np.asarray(s_f[k]), np.asarray(s_b[k]), rtol=0, atol=1e-12)


def test_case1_tracks_within_bound():
    """Theorem 3.6 / section 3.3.3 case 1 (circle, disturbance (3.78)), 10 s in float64: the
    errors stay bounded and settle: |p_e| <= 1 cm after t_settle = 5 s (measured 3.4 mm at
    30 s in float32), no divergence."""
    cfg, spec = _cfg("ch3_3_case1", 10.0)
    m, sig = jax.jit(make_rollout(spec, record=True))(cfg.scenario)
    assert not bool(m["diverged"])
    assert float(m["pos_max"]) < 0.01
    assert float(m["theta_e_max"]) < 0.02


def test_float32_fast_centroid_matches_float64():
    """The sweeps run in float32: the windowed centroid there against the 9-level one in
    float64 on 2000 random inputs; tolerance 2e-6 (measured 3.4e-7)."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (2000, 2)).astype(np.float32)
    for g in GAINS:
        f64 = jax.jit(jax.vmap(lambda a, b, g=g: fuzzy.centroid(fuzzy.clip_levels(g, a, b))))(
            jnp.asarray(pts[:, 0], jnp.float64), jnp.asarray(pts[:, 1], jnp.float64)
        )
        jax.config.update("jax_enable_x64", False)
        try:
            f32 = jax.jit(jax.vmap(lambda a, b, g=g: fuzzy.fast_centroid(g, a, b)))(
                jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1])
            )
            assert f32.dtype == jnp.float32
            f32 = np.asarray(f32, np.float64)
        finally:
            jax.config.update("jax_enable_x64", True)
        np.testing.assert_allclose(f32, np.asarray(f64), rtol=0, atol=2e-6, err_msg=g)
