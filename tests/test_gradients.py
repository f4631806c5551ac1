"""Forward- and reverse-mode derivatives of the closed loop's metrics agree and are finite
(`metrics.errors` guards the norm at zero), float64."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from test_closed_loop import scenario

from nwmr_jax.references import Figure8
from nwmr_jax.sim import SimSpec, make_rollout


def test_forward_equals_reverse_mode_for_every_pos_metric():
    rollout = make_rollout(SimSpec("kanayama_pi", 1e-3, 300))
    p = scenario(Figure8())

    def f(k_x):
        g = p.gains
        q = dataclasses.replace(
            p, gains=dataclasses.replace(g, kinematic=dataclasses.replace(g.kinematic, k_x=k_x))
        )
        m, _ = rollout(q)
        return jnp.stack([m["pos_ise"], m["pos_iae"], m["pos_rmse"], m["x_e_ise"]])

    x = jnp.asarray(2.0)
    fwd = jax.jit(jax.jacfwd(f))(x)
    rev = jax.jit(jax.jacrev(f))(x)
    assert np.all(np.isfinite(np.asarray(fwd)))
    np.testing.assert_allclose(np.asarray(fwd), np.asarray(rev), rtol=1e-10)
    assert np.all(np.abs(np.asarray(fwd)) > 0)
