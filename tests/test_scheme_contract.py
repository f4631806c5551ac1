"""The scheme contract (nwmr_jax.testing.check_scheme) on every registered scheme: one
compile of jvp(vmap(rollout)) per scheme over a 0.1 s horizon, finite metrics and no
divergence on its default scenario, a finite derivative of pos_iae in one gain, its gains in
the key reference. A user runs the same function on their own scheme.

The derivative is also checked against a central difference of the same compiled program's
values (float64), so "finite" is not the only thing asserted."""

from __future__ import annotations

import pytest

import nwmr_jax as nw
from nwmr_jax.schemes import SCHEMES
from nwmr_jax.testing import SchemeContractError, check_scheme

HORIZON = 0.1


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_scheme_contract(name):
    report = check_scheme(name, horizon=HORIZON)
    assert report["compiles"] == 1 and report["finite"]
    assert report["gain"].startswith("gains.")
    # forward mode vs a central difference (h = 1e-4 k, float64): 1e-4 relative
    assert report["fd_rel_err"] < 1e-4, report["fd_rel_err"]


def test_contract_catches_a_broken_scheme():
    """A scheme whose command is NaN after 50 ms breaks the contract (its metrics are not
    finite, or the draw diverges), and one whose gains have no doc is named."""
    import jax.numpy as jnp

    base = nw.get_scheme("kanayama")

    def step(gains, cstate, ctx):
        cstate, cmd, est = base.step(gains, cstate, ctx)
        bad = jnp.where(ctx.t > 0.05, jnp.nan, 1.0)
        return cstate, cmd._replace(u1=cmd.u1 * bad), est

    with pytest.raises(SchemeContractError, match="scheme 'broken'"):
        check_scheme(base._replace(name="broken", step=step), horizon=HORIZON)

    from nwmr_jax.params import pytree_dataclass

    @pytree_dataclass
    class Undocumented:
        k: float = 1.0

    with pytest.raises(SchemeContractError, match="gains.k has no doc"):
        check_scheme(base._replace(name="undoc", gains=Undocumented))
