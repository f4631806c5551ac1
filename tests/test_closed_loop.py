"""The kanayama_pi closed loop against an independent NumPy implementation, running metrics
against the recorded trajectory, jit / vmap / loop agreement, compile-once, divergence."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_reference import error_metrics, kanayama_pi_loop

from nwmr_jax.disturbances import DisturbanceWindow, Uncertainty
from nwmr_jax.faults import FaultWindow
from nwmr_jax.metrics import MetricParams
from nwmr_jax.references import Circle, Figure8
from nwmr_jax.schemes.ch2 import KanayamaPIGains
from nwmr_jax.sim import InitialCondition, Scenario, SimSpec, make_rollout

DT, N = 1e-3, 6000  # 6 s: faults and disturbances switch on inside the horizon
FAULTS = (
    dict(t_on=1.5, v_b=0.25, v_freq=1.0, w_a=0.3),  # chapter 3.1's fault
    dict(t_on=2.0, t_off=4.0, alpha_1=0.6, du_2=-0.5, mu_R=0.2, mu_L=0.05, v_c=-0.02),
)
DISTS = (
    dict(
        t_on=1.0,
        t_off=5.0,
        v_amp=3.0,
        v_freq=1.0,
        w_amp=2.0,
        w_freq=1.0,
        w_phase=np.pi / 2,
        v_bias=0.2,
    ),
)
OFFSET = (0.3, -0.2, 0.25)
ETA = 0.6


def scenario(ref) -> Scenario:
    return Scenario(
        reference=ref,
        gains=KanayamaPIGains(),
        uncertainty=Uncertainty(eta=ETA),
        initial=InitialCondition(dx=OFFSET[0], dy=OFFSET[1], dtheta=OFFSET[2]),
        metrics=MetricParams(t_settle=2.0),
        faults=tuple(FaultWindow(**f) for f in FAULTS),
        disturbances=tuple(DisturbanceWindow(**d) for d in DISTS),
    )


SPEC = SimSpec("kanayama_pi", DT, N)


@pytest.fixture(scope="module")
def recorded():
    return jax.jit(make_rollout(SPEC, record=True))


@pytest.fixture(scope="module")
def metrics_only():
    return jax.jit(make_rollout(SPEC))


@pytest.mark.parametrize(
    "kind,ref,prm",
    [
        ("circle", Circle(), dict(radius=2.0, omega=0.25, x0=0.0, y0=2.0)),
        ("figure8", Figure8(), dict(amplitude=2.0, omega=0.25, x0=0.0, y0=0.0)),
    ],
)
def test_kanayama_pi_matches_numpy_step_by_step(recorded, kind, ref, prm):
    """float64: every recorded signal equals the NumPy loop within 1e-9 at every step."""
    _, sig = recorded(scenario(ref))
    k = KanayamaPIGains()
    gains = (
        k.kinematic.k_x,
        k.kinematic.k_y,
        k.kinematic.k_theta,
        k.inner.kp_v,
        k.inner.ki_v,
        k.inner.kp_w,
        k.inner.ki_w,
    )
    want = kanayama_pi_loop(
        kind,
        prm,
        N,
        DT,
        OFFSET,
        gains,
        69.263 + 7 * ETA,
        4.729 + 0.5 * ETA,
        faults=FAULTS,
        dists=DISTS,
    )
    for name, ref_values in want.items():
        np.testing.assert_allclose(
            np.asarray(sig[name]), ref_values, rtol=0, atol=1e-9, err_msg=name
        )
    # the faults and the disturbance did act: the inputs are not those of a nominal run
    assert np.ptp(want["u1"][2000:4000]) > 1.0


def test_running_metrics_equal_metrics_of_recorded_trajectory(recorded, metrics_only):
    p = scenario(Figure8())
    m_rec, sig = recorded(p)
    m_run, _ = metrics_only(p)
    t = np.asarray(sig["t"])
    T = N * DT
    x_e, y_e, th = (np.asarray(sig[k]) for k in ("x_e", "y_e", "theta_e"))
    errs = {"x_e": x_e, "y_e": y_e, "theta_e": th, "pos": np.hypot(x_e, y_e)}
    for s, e in errs.items():
        for stat, value in error_metrics(e, DT, T, t >= 2.0).items():
            for m in (m_rec, m_run):
                np.testing.assert_allclose(
                    float(m[f"{s}_{stat}"]), value, rtol=1e-9, err_msg=f"{s}_{stat}"
                )
    u1, u2 = np.asarray(sig["u1"]), np.asarray(sig["u2"])
    np.testing.assert_allclose(float(m_run["effort"]), np.sum(u1**2 + u2**2) * DT, rtol=1e-9)
    # Euclidean MSE is the sum of the axis MSEs (docs/equations.md §14)
    np.testing.assert_allclose(
        float(m_run["pos_mse"]), float(m_run["x_e_mse"] + m_run["y_e_mse"]), rtol=1e-12
    )
    assert not bool(m_run["diverged"])


SHORT = SimSpec("kanayama_pi", 2e-3, 500)


def batch_of(n: int) -> Scenario:
    """n scenarios differing in the initial offset, the fault size and a gain."""
    base = scenario(Figure8())
    ks = jnp.linspace(1.0, 3.0, n)
    init = dataclasses.replace(base.initial, dx=jnp.linspace(-0.4, 0.4, n))
    f0 = dataclasses.replace(base.faults[0], w_a=jnp.linspace(0.0, 0.4, n))
    gains = dataclasses.replace(
        base.gains, kinematic=dataclasses.replace(base.gains.kinematic, k_x=ks)
    )
    return dataclasses.replace(base, initial=init, faults=(f0, base.faults[1]), gains=gains)


def axes_of(p: Scenario):
    return jax.tree.map(lambda a: 0 if jnp.ndim(a) == 1 else None, p)


def take(p: Scenario, i: int) -> Scenario:
    return jax.tree.map(lambda a: a[i] if jnp.ndim(a) == 1 else a, p)


def test_jit_vmap_and_loop_agree_and_compile_once():
    traces = []
    inner = make_rollout(SHORT)

    def counted(p):
        traces.append(1)
        return inner(p)

    pb = batch_of(5)
    batched = jax.jit(jax.vmap(counted, in_axes=(axes_of(pb),)))
    mb, _ = batched(pb)
    assert len(traces) == 1
    # new values, same shapes: no new trace
    pb2 = jax.tree.map(lambda a: a * 1.01 if jnp.ndim(a) == 1 else a, pb)
    mb2, _ = batched(pb2)
    assert len(traces) == 1
    assert not np.allclose(np.asarray(mb2["pos_iae"]), np.asarray(mb["pos_iae"]))
    single = jax.jit(inner)
    for i in range(5):  # a Python loop of single rollouts equals the vmapped batch
        m_jit, _ = single(take(pb, i))
        for name in m_jit:
            np.testing.assert_allclose(
                np.asarray(mb[name])[i],
                np.asarray(m_jit[name]),
                rtol=1e-12,
                atol=1e-15,
                err_msg=name,
            )
    # and the un-jitted rollout (its scan still compiles the step) equals the jitted one
    m_plain, _ = inner(take(pb, 4))
    for name in m_jit:
        np.testing.assert_allclose(
            np.asarray(m_plain[name]),
            np.asarray(m_jit[name]),
            rtol=1e-12,
            atol=1e-15,
            err_msg=name,
        )


def test_divergence_is_flagged_and_metrics_stay_finite():
    """A draw whose state leaves the bound is flagged; its accumulators freeze, finite."""
    spec = SimSpec("kanayama_pi", 2e-3, 500)
    base = scenario(Figure8())
    # the second draw: a bound the robot must cross (it starts 0.3 m off an eight of width 4)
    mp = MetricParams(t_settle=0.0, bound=jnp.array([1e3, 0.35]))
    p = dataclasses.replace(base, metrics=mp)
    axes = jax.tree.map(lambda a: 0 if jnp.ndim(a) == 1 else None, p)
    m, _ = jax.jit(jax.vmap(make_rollout(spec), in_axes=(axes,)))(p)
    assert list(np.asarray(m["diverged"])) == [False, True]
    for name, value in m.items():
        assert np.all(np.isfinite(np.asarray(value, dtype=float))), name
    assert float(m["pos_iae"][1]) < float(m["pos_iae"][0])
    # a non-finite state (a NaN gain) is also caught, with finite metrics
    bad = dataclasses.replace(
        base,
        gains=dataclasses.replace(
            base.gains, inner=dataclasses.replace(base.gains.inner, kp_v=float("nan"))
        ),
    )
    m_nan, _ = jax.jit(make_rollout(spec))(bad)
    assert bool(m_nan["diverged"])
    assert all(np.isfinite(float(v)) for v in m_nan.values())
