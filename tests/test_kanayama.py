"""Kanayama (2.6) on the kinematic plant: the Lyapunov function of docs/equations.md §1 never
increases, and the error converges, from 20 random initial errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from nwmr_jax.controllers.kinematic import KanayamaGains, VelocityLimits
from nwmr_jax.metrics import MetricParams
from nwmr_jax.references import Figure8
from nwmr_jax.sim import InitialCondition, Scenario, SimSpec, make_rollout

DT = 2e-3
N = 12500  # 25 s


def test_lyapunov_never_increases_and_error_converges():
    rng = np.random.default_rng(7)
    n = 20
    init = InitialCondition(
        dx=jnp.asarray(rng.uniform(-0.5, 0.5, n)),
        dy=jnp.asarray(rng.uniform(-0.5, 0.5, n)),
        dtheta=jnp.asarray(rng.uniform(-1.0, 1.0, n)),
    )
    g = KanayamaGains()
    p = Scenario(
        reference=Figure8(),
        gains=g,
        limits=VelocityLimits(v_max=100.0, w_max=100.0),  # V' <= 0 holds without saturation
        initial=init,
        metrics=MetricParams(t_settle=20.0),
    )
    axes = dataclasses.replace(
        jax.tree.map(lambda _: None, p),
        initial=InitialCondition(
            dx=0, dy=0, offset=None, offset_angle=None, dtheta=0, v=None, w=None
        ),
    )
    m, sig = jax.jit(
        jax.vmap(make_rollout(SimSpec("kanayama", DT, N), record=True), in_axes=(axes,))
    )(p)
    x_e, y_e, th = (np.asarray(sig[k]) for k in ("x_e", "y_e", "theta_e"))
    V = 0.5 * (x_e**2 + y_e**2) + (1.0 - np.cos(th)) / g.k_y
    dV = np.diff(V, axis=1)
    # V' = -k_x x_e^2 - (k_th/k_y) sin^2 th_e <= 0 in continuous time. The sampled loop holds
    # the command over dt while the reference moves on, an O(dt) forcing of the error
    # dynamics that does not vanish with the error: per step it can raise V by at most
    # |dV/de| * |forcing| * dt ~ sqrt(2V) * a_ref * dt^2 (a_ref ~ |v_d'|, |w_d'| < 1 here),
    # plus the O(dt^2) V of the discretisation. That is the allowance; V must not rise beyond it.
    allowance = DT**2 * (10.0 * V[:, :-1] + np.sqrt(2.0 * V[:, :-1])) + 1e-15
    assert np.all(dV <= allowance), float(np.max(dV - allowance))
    assert np.min(dV) < -1e-3 * DT  # V does fall, and fast at the start
    assert np.all(V[:, -1] < 1e-3 * V[:, 0])
    t = np.asarray(sig["t"][0])
    late = t >= 20.0
    assert np.max(np.abs(x_e[:, late])) < 1e-3
    assert np.max(np.abs(y_e[:, late])) < 1e-3
    assert np.max(np.abs(th[:, late])) < 1e-3
    # the running max after t_settle agrees
    assert float(jnp.max(m["pos_max"])) < 1e-3
