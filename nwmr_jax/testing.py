"""The scheme contract: what every registered scheme satisfies, runnable on your own.

`check_scheme(scheme)` checks its gains' docs, then traces the scheme once on a tiny scenario
(`contract.trace`, what loading a plugin runs: its init/step signatures, the structure of what
step returns, no traced value used as a Python number), then builds its default scenario
(default gains and model), compiles one `jit` of the forward-mode derivative of a `vmap`ped
rollout over two initial offsets with respect to one gain, and checks, from that single
compiled function:

- it compiles once: a second batch of different numbers reuses the executable;
- every metric is finite (a detection delay `*_delay` may be +inf: no fault is detected in
  the default scenario, which has none) and no draw diverges over a short horizon;
- d(pos_iae)/d(gain) is finite (the closed loop is differentiable in its gains); the report
  also holds d(pos_ise)/d(gain) against a central difference of the same compiled program
  (`fd_rel_err`, meaningful in float64);
- the key reference (`nwmr keys`) lists every gain of the scheme, with its doc.

The built-in schemes run it in `tests/test_scheme_contract.py`; a user runs it on theirs,
`nwmr_jax.check_scheme(my_scheme)` (the example below).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .config import key_reference
from .contract import SchemeContractError, trace
from .schemes import SCHEMES, Scheme, get_scheme
from .sim import make_rollout


def gain_keys(gains_cls: type, prefix: str = "gains") -> list[str]:
    """The dotted keys of every numeric leaf of a gains dataclass, in field order."""
    out = []
    for f in dataclasses.fields(gains_cls):
        d = f.default if f.default is not dataclasses.MISSING else None
        if d is None and f.default_factory is not dataclasses.MISSING:
            d = f.default_factory()
        if dataclasses.is_dataclass(d):
            out.extend(gain_keys(type(d), f"{prefix}.{f.name}"))
        elif isinstance(d, (int, float)) and not isinstance(d, bool):
            out.append(f"{prefix}.{f.name}")
    return out


def check_scheme(
    scheme: str | Scheme,
    *,
    horizon: float = 0.2,
    dt: float = 0.001,
    gain: str | None = None,
    overrides: dict | None = None,
) -> dict[str, Any]:
    """Check `scheme` against the contract (module docstring); return what was measured.

    `gain`: the gain to differentiate (default: the first float gain); `overrides`: changes to
    the default scenario (dotted keys, as `scenario`), e.g. where a scheme's checks need them.
    Raises `SchemeContractError` naming the broken rule.

    >>> import nwmr_jax as nw
    >>> report = nw.check_scheme("kanayama", gain="gains.k_theta")
    >>> report["compiles"], report["grad"] != 0.0
    (1, True)
    """
    # deferred: pandas (api); testing imports no pandas at the top
    from .api import batch, scenario, sim_spec, with_leaf

    s = get_scheme(scheme)
    where = f"scheme {s.name!r}"
    keys = gain_keys(s.gains)
    if not keys:
        raise SchemeContractError(f"{where}: its gains {s.gains.__name__} have no number")
    missing = [k for k in keys if "doc" not in _field(s.gains, k.split(".")[1:]).metadata]
    if missing:
        raise SchemeContractError(
            f"{where}: {missing[0]} has no doc: declare it with params.leaf(default, doc, ...)"
        )
    if SCHEMES.get(s.name) is s:
        ref = key_reference()
        absent = [k for k in keys if f"| `{k}` |" not in ref]
        if absent:
            raise SchemeContractError(f"{where}: the key reference does not list {absent[0]}")
    gain = gain or next(
        (k for k in keys if isinstance(_default(s.gains, k.split(".")[1:]), float)), keys[0]
    )
    if gain not in keys:
        raise SchemeContractError(f"{where}: gain {gain!r} is not one of its gains {keys}")
    trace(s)  # signature, structure, concretisation: one line, before anything compiles

    p = scenario(s, {"metrics.t_settle": 0.0, **(overrides or {})})
    rollout = make_rollout(sim_spec(s, dt=dt, horizon=horizon), record=False)
    k0 = float(_default(s.gains, gain.split(".")[1:]))

    def metrics_of(k, pb, axes):
        return jax.vmap(lambda q: rollout(with_leaf(q, gain, k))[0], in_axes=(axes,))(pb)

    pb, axes = batch(p, {"initial.dy": np.array([0.02, 0.05])})

    @jax.jit
    def value_and_tangent(k, pb):
        return jax.jvp(lambda kk: metrics_of(kk, pb, axes), (k,), (jnp.ones_like(k),))

    k = jnp.asarray(k0, jnp.result_type(float))
    m, dm = value_and_tangent(k, pb)
    pb2, _ = batch(p, {"initial.dy": np.array([-0.03, 0.01])})
    m2, _ = value_and_tangent(k, pb2)
    compiles = value_and_tangent._cache_size()
    if compiles != 1:
        raise SchemeContractError(f"{where}: compiled {compiles} times for two equal batches")
    for name, values in (*m.items(), *m2.items()):
        a = np.asarray(values, np.float64)
        # a detection delay is +inf by definition where nothing is detected (no fault here)
        ok = ~np.isnan(a) & ((a == np.inf) if name.endswith("_delay") else np.isfinite(a))
        if not np.all(ok | np.isfinite(a)):
            raise SchemeContractError(f"{where}: metric {name} is not finite: {a}")
    if np.any(np.asarray(m["diverged"])) or np.any(np.asarray(m2["diverged"])):
        raise SchemeContractError(f"{where}: a draw diverged on its default scenario")
    grad = np.asarray(dm["pos_iae"], np.float64)
    if not np.all(np.isfinite(grad)):
        raise SchemeContractError(f"{where}: d pos_iae / d {gain} is not finite: {grad}")
    # the tangent against a central difference of the same compiled program (no new compile)
    h = 1e-4 * max(abs(k0), 1.0)
    up, _ = value_and_tangent(k + h, pb)
    down, _ = value_and_tangent(k - h, pb)
    fd = (np.asarray(up["pos_ise"], np.float64) - np.asarray(down["pos_ise"], np.float64)) / (2 * h)
    tangent = np.asarray(dm["pos_ise"], np.float64)
    fd_err = float(np.max(np.abs(tangent - fd) / np.maximum(np.abs(fd), 1e-12)))
    return {
        "scheme": s.name,
        "fd_rel_err": fd_err,
        "gain": gain,
        "compiles": compiles,
        "metrics": {n: np.asarray(v, np.float64).tolist() for n, v in m.items()},
        "grad": float(grad.mean()),
        "finite": all(math.isfinite(x) for x in grad.tolist()),
    }


def _field(cls: type, parts: list[str]) -> dataclasses.Field:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    f = fields[parts[0]]
    if len(parts) == 1:
        return f
    return _field(type(_default_of(f)), parts[1:])


def _default(cls: type, parts: list[str]) -> Any:
    return _default_of(_field(cls, parts))


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()
