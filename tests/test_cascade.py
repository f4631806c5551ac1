"""The part protocols (observers.Observer, controllers.InnerLoop) and `schemes.cascade`.

- every observer object: init/estimate/update under jit and vmap over measurements equal the
  loop of single runs (float64, 1e-12), its estimates are the names it declares, and its
  update feeds the module's own step the input its equations name;
- cascade: `kanayama_smc_eso` (a cascade) equals the hand-written step it replaced, bit for
  bit in float64 on a short faulty run, and so does a cascade whose gains class is built
  from the parts; swapping the IFO for the FO is one argument and the FO then estimates the
  fault.
"""

import contextlib
import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax import config
from nwmr_jax.barrier import materialize
from nwmr_jax.controllers import InnerLoop, VelocityCommand, adaptive_smc, ipid, pi_smc, pid
from nwmr_jax.controllers.pi_smc import PI_SMC, pi_smc_init, pi_smc_step
from nwmr_jax.observers import Context, Observer, eso, fo, higo, ido, ifo, ultralocal
from nwmr_jax.references import evaluate
from nwmr_jax.robot import error_dynamics
from nwmr_jax.schemes import SCHEMES, Command, Scheme
from nwmr_jax.schemes.cascade import cascade
from nwmr_jax.schemes.ch3_3 import SMCESOGains
from nwmr_jax.schemes.common import KANAYAMA, compensated_command, error_meas, kanayama_law
from nwmr_jax.sim import make_rollout

DT, N = 1e-3, 200
T = np.arange(N) * DT


class Meas(NamedTuple):
    x: Any
    y: Any
    theta: Any
    v: Any
    w: Any


def _table(scheme: str, horizon: float, **extra) -> dict:
    """A short faulty, disturbed figure-eight (chapter 3.3's case 2 with the fault from 0.5 s)."""
    t = {
        "scheme": scheme,
        "sim": {"dt": DT, "horizon": horizon, "record_every": 1},
        "reference": {"kind": "figure8", "amplitude": 2.0, "omega": 0.25},
        "initial": {"dx": 0.3, "dy": -0.2, "dtheta": 0.2},
        "metrics": {"t_settle": 0.5 * horizon},
        "faults": [{"t_on": 0.5, "v_b": 0.3, "v_freq": 1.0, "w_a": 0.2}],
        "disturbances": [{"v_amp": 6.0, "v_freq": 5.0, "w_amp": 5.0, "w_freq": 4.0}],
    }
    t.update(extra)
    return t


@contextlib.contextmanager
def registered(scheme: Scheme):
    """`scheme` in the registry for the duration of a test only."""
    assert scheme.name not in SCHEMES
    SCHEMES[scheme.name] = scheme
    try:
        yield scheme
    finally:
        del SCHEMES[scheme.name]


# --- the observer protocol ---------------------------------------------------------------

VELOCITY = config.from_table(_table("kanayama_smc_eso", 0.1), "<test>").scenario
TORQUE = config.from_table(
    _table("gismc", 0.1, disturbances=[], model={"kind": "torque", "d": 0.1}), "<test>"
).scenario

OBSERVERS = {
    "fo": (fo.FO, fo.FOParams(), VELOCITY),
    "ifo": (ifo.IFO, ifo.IFOParams(), VELOCITY),
    "eso": (eso.ESO, eso.ESOParams(), VELOCITY),
    "higo": (higo.HIGO, higo.HiGOParams(), TORQUE),
    "ido": (ido.IDO, ido.IDOParams(), TORQUE),
    "ultralocal_algebraic": (ultralocal.ALGEBRAIC, ultralocal.UltraLocalParams(), VELOCITY),
    "ultralocal_difference": (ultralocal.DIFFERENCE, ultralocal.UltraLocalParams(), VELOCITY),
}


def _signals(dx):
    """A smooth measured motion near the figure-eight's start and commands/inputs along it."""
    t = jnp.asarray(T)
    meas = Meas(
        dx + 0.4 * t,
        -0.1 + 0.05 * jnp.sin(3 * t),
        0.2 + 0.3 * t,
        0.4 + 0.1 * jnp.cos(2 * t),
        0.3 + 0.0 * t,
    )
    cmd = Command(2.0 * jnp.sin(5 * t), -1.0 + 0.0 * t, 0.5 + 0.0 * t, 0.2 * jnp.cos(t))
    return meas, cmd


def _context(p, meas, t):
    ref = evaluate(p.reference, t)
    return Context(p.model, p.limits, meas, ref, error_meas(meas, ref), t, DT)


def _observe(obs: Observer, params, p):
    def run(dx):
        meas, cmd = _signals(dx)
        ctx0 = _context(p, jax.tree.map(lambda a: a[0], meas), jnp.asarray(0.0))
        s0 = obs.init(params, ctx0._replace(t=None))  # t is None at init

        def body(s, inp):
            m, c, t = inp
            ctx = _context(p, m, t)
            return obs.update(params, s, ctx, c), obs.estimate(params, s, ctx)

        return jax.lax.scan(body, s0, (meas, cmd, jnp.asarray(T)))[1]

    return run


@pytest.mark.parametrize("name", sorted(OBSERVERS))
def test_observer_protocol_jit_vmap_and_names(name):
    """jit(vmap) over a batch of measurements equals the jitted single runs (float64, rtol
    1e-12, atol 1e-12: the IDO's xi^3 = 1e6 gain turns the last-bit differences of the batched
    and the scalar program into 4e-14); the estimate dict has exactly the declared names, each
    finite with the batch shape."""
    obs, params, p = OBSERVERS[name]
    assert isinstance(obs, Observer) and dataclasses.is_dataclass(obs.params)
    assert isinstance(params, obs.params)
    run = _observe(obs, params, p)
    dxs = jnp.asarray([-0.2, 0.0, 0.3])
    batched = jax.jit(jax.vmap(run))(dxs)
    assert set(batched) == set(obs.signals)
    single = jax.jit(run)
    for i, dx in enumerate(dxs):
        one = single(dx)
        for k in obs.signals:
            assert np.shape(batched[k]) == (3, N)
            assert np.all(np.isfinite(np.asarray(batched[k])))
            np.testing.assert_allclose(
                np.asarray(batched[k])[i], np.asarray(one[k]), rtol=1e-12, atol=1e-12
            )


def test_observer_updates_feed_their_equations():
    """One update of ESO, HiGO and IDO equals the module's step with the input its equations
    name, computed here from the model's coefficients: a = k1 u1 + k2 v (ESO, docs/equations.md §4),
    b = B_hat tau (HiGO, 3.16), u = N tau + Q with N = J B_hat on the centre of mass (IDO,
    4.10, docs/equations.md §12); the fault observers get the commanded velocities."""
    meas, cmd = _signals(0.1)
    m, c = jax.tree.map(lambda a: a[7], meas), jax.tree.map(lambda a: a[7], cmd)
    tk = jnp.asarray(T[7])

    ctx = _context(VELOCITY, m, tk)
    k1, k2, k3, k4 = (float(x) for x in VELOCITY.model.coefficients())
    pe = eso.ESOParams()
    s = eso.ESO.init(pe, ctx)._replace(Dv_hat=jnp.asarray(0.3))
    want = eso.step(
        pe, s, eso.VelocityMeas(m.v, m.w), (k1 * c.u1 + k2 * m.v, k3 * c.u2 + k4 * m.w), DT
    )
    _same(eso.ESO.update(pe, s, ctx, c), want)
    pf = fo.FOParams()
    s = fo.FO.init(pf, ctx)
    _same(fo.FO.update(pf, s, ctx, c), fo.step(pf, s, ctx.err, (c.v_c, c.w_c), DT))
    assert fo.FO.estimate(pf, s, ctx)["dv"] == fo.estimate(pf, s, ctx.err)[0]

    ctx = _context(TORQUE, m, tk)
    mod = TORQUE.model
    # B_hat tau from the (v, omega) accelerations of unit torques: B_hat is linear in tau
    b = np.array([mod.input_accel(1.0, 0.0), mod.input_accel(0.0, 1.0)], dtype=float).T
    bt = b @ np.array([float(c.u1), float(c.u2)])
    ph = higo.HiGOParams()
    s = higo.HIGO.init(ph, ctx)
    _same(
        higo.HIGO.update(ph, s, ctx, c),
        higo.step(ph, s, higo.PoseMeas(m.x, m.y, m.theta), tuple(bt), DT),
    )

    d, th, v, w = float(mod.d), float(m.theta), float(m.v), float(m.w)
    cs, sn = np.cos(th), np.sin(th)
    jac = np.array([[cs, -d * sn], [sn, d * cs]])
    djac = w * np.array([[-sn, -d * cs], [cs, -d * sn]])
    cor = np.asarray(mod.coriolis_accel(v, w), dtype=float)
    u = jac @ bt + djac @ np.array([v, w]) + jac @ cor
    z1 = higo.PoseMeas(m.x + d * cs, m.y + d * sn, None)
    pi_ = ido.IDOParams()
    s = ido.IDO.init(pi_, ctx)
    np.testing.assert_allclose(
        [float(s.z1a), float(s.z2a), float(s.z2b)], [float(z1.x), *(jac @ [v, w])], rtol=1e-14
    )
    _same(
        ido.IDO.update(pi_, s, ctx, c),
        ido.step(pi_, s, ido.OutputMeas(z1.x, z1.y), tuple(u), DT),
        rtol=1e-13,
    )


def _same(a, b, rtol=0.0):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=1e-15)


def test_inner_loops_follow_the_protocol():
    """Every inner-loop object names its gains class and its rates flag, and PI's step is
    pid.pi_step on the measured velocities."""
    loops = {
        pid.PI: False,
        pid.PID: False,
        ipid.IPID: True,
        pi_smc.PI_SMC: True,
        adaptive_smc.ADAPTIVE_SMC: True,
        adaptive_smc.FIXED_SMC: True,
    }
    for loop, rates in loops.items():
        assert isinstance(loop, InnerLoop) and loop.rates is rates
        assert dataclasses.is_dataclass(loop.gains)
    m = Meas(0.0, 0.0, 0.0, jnp.asarray(0.4), jnp.asarray(0.1))
    ctx = Context(VELOCITY.model, VELOCITY.limits, m, None, None, 0.0, DT)
    g = pid.PIGains()
    s = pid.PI.init(g, ctx)._replace(i_v=jnp.asarray(0.02))
    new, (u1, u2), est = pid.PI.step(g, s, ctx, VelocityCommand(0.5, 0.2), {})
    assert est == {}
    assert float(u1) == pytest.approx(g.kp_v * 0.1 + g.ki_v * 0.02, rel=1e-14)
    assert float(u2) == pytest.approx(g.kp_w * 0.1, rel=1e-14)
    assert float(new.i_v) == pytest.approx(0.02 + 0.1 * DT, rel=1e-14)


# --- cascade: same numbers as the hand-written scheme ---------------------------------------


class _HandState(NamedTuple):
    smc: Any
    obs: Any
    eso: Any


def _hand_init(gains, ctx):
    """kanayama_smc_eso as it was written by hand before the cascade (reference copy)."""
    meas, ref = ctx.meas, ctx.ref
    return _HandState(
        pi_smc_init(0.0 * meas.v),
        ifo.init(gains.observer, error_meas(meas, ref)),
        eso.init(gains.eso, eso.VelocityMeas(meas.v, meas.w)),
    )


def _hand_step(gains, cstate, ctx):
    model, limits, meas, ref, t, dt = ctx.model, ctx.limits, ctx.meas, ctx.ref, ctx.t, ctx.dt
    em = error_meas(meas, ref)
    f_v, f_w = ifo.estimate(gains.observer, cstate.obs, em, dt)

    def command(x_e, y_e, th_e, v_d, w_d):
        e = fo.ErrorMeas(x_e, y_e, th_e, v_d, w_d)
        return compensated_command(gains.kinematic, limits, e, gains.compensate, f_v, f_w)

    rates = error_dynamics(em.x_e, em.y_e, em.theta_e, meas.v, meas.w, ref.v, ref.w, f_v, f_w)
    (v_c, w_c), (dv_c, dw_c) = jax.jvp(command, tuple(em), (*rates, ref.dv, ref.dw))
    v_c, w_c, dv_c, dw_c = materialize((v_c, w_c, dv_c, dw_c), t)
    est = eso.estimate(gains.eso, cstate.eso)
    k = model.coefficients()
    smc, (u1, u2) = pi_smc_step(
        gains.smc, cstate.smc, k, (v_c, w_c, dv_c, dw_c), meas.v, meas.w, (est["Dv"], est["Dw"]), dt
    )
    u1, u2 = model.saturate(u1, u2)
    vm = eso.VelocityMeas(meas.v, meas.w)
    new_eso = eso.step(
        gains.eso, cstate.eso, vm, (k[0] * u1 + k[1] * meas.v, k[2] * u2 + k[3] * meas.w), dt
    )
    new = _HandState(smc, ifo.step(gains.observer, cstate.obs, em, (v_c, w_c), dt), new_eso)
    return new, Command(u1, u2, v_c, w_c), {"dv": f_v, "dw": f_w, **est}


HORIZON = 1.5


def _run(name: str, gains=None):
    cfg = config.from_table(_table(name, HORIZON), "<test>")
    p = cfg.scenario if gains is None else dataclasses.replace(cfg.scenario, gains=gains)
    return jax.jit(make_rollout(cfg.spec, record=True))(p)


@pytest.fixture(scope="module")
def smc_eso():
    return _run("kanayama_smc_eso")


def _assert_bitwise(a, b):
    (ma, sa), (mb, sb) = a, b
    assert set(sa) == set(sb) and set(ma) == set(mb)
    for k in sa:
        assert np.array_equal(np.asarray(sa[k]), np.asarray(sb[k]), equal_nan=True), k
    for k in ma:
        assert np.array_equal(np.asarray(ma[k]), np.asarray(mb[k]), equal_nan=True), k


def test_cascade_equals_hand_written_bit_for_bit(smc_eso):
    """The registered kanayama_smc_eso (a cascade) and its hand-written step: every recorded
    signal and metric identical in float64 over 1.5 s with a fault and a disturbance."""
    hand = Scheme("_hand_smc_eso", "velocity", SMCESOGains, _hand_init, _hand_step, "test")
    with registered(hand):
        ref = _run("_hand_smc_eso")
    assert np.asarray(ref[1]["dv_hat"]).std() > 0.01  # the fault was estimated (not all zero)
    _assert_bitwise(smc_eso, ref)


def test_cascade_with_built_gains_equals_registered(smc_eso):
    """gains=None builds the gains class from the parts (same groups, `compensate` because the
    IFO estimates dv, dw); with the same values the closed loop is kanayama_smc_eso's."""
    built = cascade(
        KANAYAMA, PI_SMC, {"observer": ifo.IFO, "eso": eso.ESO}, inner_key="smc", name="_built"
    )
    g, b = SMCESOGains(), built.gains()
    names = {f.name: type(getattr(b, f.name)) for f in dataclasses.fields(b)}
    assert names == {f.name: type(getattr(g, f.name)) for f in dataclasses.fields(g)}
    assert b.smc == g.smc and b.eso == g.eso and b.compensate == g.compensate
    gains = built.gains(**{k: getattr(g, k) for k in names})
    with registered(built):
        _assert_bitwise(_run("_built", gains), smc_eso)


def test_one_argument_swaps_the_fault_observer(smc_eso):
    """kanayama_smc_eso with the FO (2.35) instead of the IFO: one argument. Metrics finite;
    the FO's estimate closes in on the true fault (2.7): over the last 0.2 s of the run its
    error falls (0.075 -> 0.017, measured) and ends within 10 % of the fault's size (measured
    7 %: the FO sees the commanded minus the realised velocity, which also holds what the SMC
    leaves of the disturbance)."""
    swapped = cascade(
        KANAYAMA, PI_SMC, {"observer": fo.FO, "eso": eso.ESO}, inner_key="smc", name="_fo"
    )
    assert isinstance(swapped.gains().observer, fo.FOParams)
    with registered(swapped):
        metrics, sig = _run("_fo")
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())
    assert not bool(metrics["diverged"])
    late = np.asarray(sig["t"]) >= HORIZON - 0.2
    dv_hat, dv_true = np.asarray(sig["dv_hat"])[late], np.asarray(sig["dv_true"])[late]
    size = np.max(np.abs(np.asarray(sig["dv_true"])))
    assert size > 0.2
    err = np.abs(dv_hat - dv_true)
    assert np.all(np.diff(err) < 0) and err[-1] < 0.1 * size
    # the IFO and the FO estimate differently (the swap changed the loop)
    assert not np.array_equal(np.asarray(sig["dv_hat"]), np.asarray(smc_eso[1]["dv_hat"]))


def test_cascade_rejects_what_does_not_fit():
    """Wrong part types fail when the scheme is built; two observers of the same signal, a
    fault observer without `compensate`, and rates along estimated velocities without a
    velocity observer fail when the step is traced, each naming the problem."""
    with pytest.raises(TypeError, match=r"observers\['eso'\] is a module, not an Observer"):
        cascade(KANAYAMA, PI_SMC, {"eso": eso}, name="_bad", gains=SMCESOGains)
    with pytest.raises(TypeError, match="inner is a Observer, not an InnerLoop"):
        cascade(KANAYAMA, eso.ESO, name="_bad", gains=SMCESOGains)
    p = VELOCITY
    m = Meas(*(jnp.asarray(x) for x in (0.1, -0.1, 0.2, 0.4, 0.1)))
    ref = evaluate(p.reference, jnp.asarray(0.0))

    def trace(s, g):
        c = s.init(g, Context(p.model, p.limits, m, ref, None, None, DT))
        return s.step(g, c, Context(p.model, p.limits, m, ref, None, jnp.asarray(0.0), DT))

    two = cascade(KANAYAMA, PI_SMC, {"eso": eso.ESO, "eso2": eso.ESO}, inner_key="smc", name="_2")
    with pytest.raises(ValueError, match=r"two observers estimate \['Dv', 'Dw', 'v', 'w'\]"):
        trace(two, two.gains())
    no_c = cascade(KANAYAMA, pid.PI, {"observer": fo.FO}, name="_no_c", gains=FOPIGains)
    with pytest.raises(TypeError, match="FOPIGains has no leaf `compensate`"):
        trace(no_c, FOPIGains())
    est = cascade(kanayama_law("estimated"), PI_SMC, inner_key="smc", name="_est")
    with pytest.raises(ValueError, match="needs an observer that estimates `v`, `w`"):
        trace(est, est.gains())


@dataclasses.dataclass(frozen=True)
class FOPIGains:
    kinematic: Any = dataclasses.field(default_factory=lambda: SMCESOGains().kinematic)
    observer: Any = dataclasses.field(default_factory=fo.FOParams)
    inner: Any = dataclasses.field(default_factory=pid.PIGains)
