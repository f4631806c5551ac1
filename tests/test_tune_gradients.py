"""Gradient modes of the tune objective (float64): forward mode (all tangents in one pass),
reverse mode over a checkpointed scan, plain reverse mode and central differences agree
through a few hundred closed-loop steps of two schemes; the checkpointed gradient's XLA
memory does not grow with the horizon (the plain one's does)."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nwmr_jax import tuning as T
from nwmr_jax.tuning.gradients import forward_value_and_grad, segments_for
from nwmr_jax.tuning.objective import make_objective

ROOT = Path(__file__).resolve().parents[1]

KANAYAMA = f"""
base = "{(ROOT / "configs" / "figure8_faults.toml").as_posix()}"
scheme = "kanayama_pi"
n_draws = 3
seed = 5
heldout_draws = 0
[override]
sim = {{ dt = 0.005, horizon = HORIZON, record_every = 1 }}
metrics = {{ t_settle = 0.5 }}
disturbances = [{{ t_on = 0.2, t_off = 0.8, v_amp = 3.0, v_freq = 1.0, w_amp = 2.0 }}]
faults = [{{ t_on = 0.3, w_a = 0.3 }}]
[[gain]]
key = "gains.kinematic.k_x"
[[gain]]
key = "gains.kinematic.k_theta"
[[gain]]
key = "gains.inner.kp_v"
[[gain]]
key = "gains.inner.ki_w"
[objective]
pos_ise = 1.0
theta_e_iae = 0.1
effort = 1e-5
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.3
high = 0.3
"""

GISMC = f"""
base = "{(ROOT / "configs" / "ch4.toml").as_posix()}"
scheme = "gismc"
n_draws = 2
seed = 1
heldout_draws = 0
[override]
sim = {{ dt = 0.001, horizon = 0.3, record_every = 1 }}
metrics = {{ t_settle = 0.1 }}
[[gain]]
key = "gains.gismc.kappa0"
[[gain]]
key = "gains.gismc.kappa2"
[[gain]]
key = "gains.ppc.c"
[objective]
pos_iae = 1.0
effort = 1e-6
[[draw]]
key = "initial.dy"
dist = "uniform"
low = -0.2
high = 0.2
"""


def _spec(text: str, tmp_path: Path, name: str) -> T.TuneSpec:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return T.load_spec(path)


@pytest.fixture(scope="module", params=["kanayama_pi", "gismc"])
def case(request, tmp_path_factory):
    """(spec, batch, x0, forward vg, checkpointed vg, plain vg), each jitted once."""
    text = KANAYAMA.replace("HORIZON", "1.0") if request.param == "kanayama_pi" else GISMC
    spec = _spec(text, tmp_path_factory.mktemp("g"), request.param)
    batch = T.make_batch(spec)
    x0 = jnp.asarray([g.start for g in spec.gains], jnp.float64)
    n = spec.config.spec.n_steps
    assert n in (200, 300)
    fwd = jax.jit(forward_value_and_grad(make_objective(spec)))
    # 7 segments of n // 7 steps and a shorter last one: the remainder path is exercised
    ckpt = jax.jit(jax.value_and_grad(make_objective(spec, segments=7), has_aux=True))
    plain = jax.jit(jax.value_and_grad(make_objective(spec), has_aux=True))
    return spec, batch, x0, fwd, ckpt, plain


def test_checkpointed_reverse_equals_plain_reverse(case):
    spec, batch, x0, _, ckpt, plain = case
    (jc, _), gc = ckpt(x0, batch.values, batch.mask)
    (jp, _), gp = plain(x0, batch.values, batch.mask)
    assert float(jc) == pytest.approx(float(jp), rel=1e-13)
    np.testing.assert_allclose(np.asarray(gc), np.asarray(gp), rtol=1e-10, atol=0)
    assert np.all(np.abs(np.asarray(gp)) > 0)


def test_forward_reverse_and_central_differences_agree(case):
    """Forward vs checkpointed reverse: 1e-7 relative (measured ~1e-13). Central differences
    with h = 1e-5 |x_i|: truncation O(h^2 |J'''|) and rounding ~ eps |J| / h are both below
    1e-9 relative here, so 1e-7 |dJ/dx_i| (+ 1e-10 |J| / |x_i| for rounding) must hold."""
    spec, batch, x0, fwd, ckpt, _ = case
    (jf, (terms, n_div)), gf = fwd(x0, batch.values, batch.mask)
    (jr, _), gr = ckpt(x0, batch.values, batch.mask)
    assert int(n_div) == 0 and float(jf) == pytest.approx(float(jr), rel=1e-13)
    gf, gr = np.asarray(gf), np.asarray(gr)
    np.testing.assert_allclose(gf, gr, rtol=1e-7, atol=0)
    for i, key in enumerate(spec.keys):
        h = 1e-5 * abs(float(x0[i]))
        e = jnp.zeros_like(x0).at[i].set(h)
        jp = float(fwd(x0 + e, batch.values, batch.mask)[0][0])
        jm = float(fwd(x0 - e, batch.values, batch.mask)[0][0])
        fd = (jp - jm) / (2 * h)
        tol = 1e-7 * abs(gf[i]) + 1e-10 * abs(float(jf)) / abs(float(x0[i]))
        assert abs(gf[i] - fd) <= tol, (key, gf[i], fd)
        assert abs(gf[i]) > 100 * tol, (key, gf[i])


def _temp_bytes(spec: T.TuneSpec, segments) -> int:
    batch = T.make_batch(spec)
    x0 = jnp.asarray([g.start for g in spec.gains], jnp.float64)
    vg = jax.jit(jax.value_and_grad(make_objective(spec, segments=segments), has_aux=True))
    return vg.lower(x0, batch.values, batch.mask).compile().memory_analysis().temp_size_in_bytes


def test_checkpointed_gradient_memory_does_not_grow_with_the_horizon(tmp_path):
    """XLA's memory analysis (compiled, not run) of the gradient at 400 and 1600 steps,
    segments of 200 steps (2 and 8 segments): the checkpointed temp memory (segments + 200
    stored carries) stays within 1.2x; the plain scan's
    (residuals of every step) grows about 4x, so the check can fail."""
    temps = {}
    for h in (2.0, 8.0):
        spec = _spec(KANAYAMA.replace("HORIZON", str(h)), tmp_path, f"h{h}")
        n = spec.config.spec.n_steps
        temps[h] = (_temp_bytes(spec, segments_for(n, 200)), _temp_bytes(spec, None))
    (c2, p2), (c8, p8) = temps[2.0], temps[8.0]
    assert c8 <= 1.2 * c2, temps
    assert p8 >= 3.0 * p2 and p8 > 3 * c8, temps


def test_checkpointed_gradient_memory_flat_at_long_horizons(tmp_path):
    """At the tuner's own segment length (1000 steps), 2000 vs 40000 steps: temp memory within
    1.2x. The segment carries grow (2 vs 40 of them, a few hundred bytes each), nothing of the
    horizon's length may be stored: the scan's step-index array (4 bytes a step, 160 kB
    here) made the 45 s gradient of `nwmr bench --tune` 1.39x the 5 s one."""
    temps = {}
    for h in (10.0, 200.0):
        spec = _spec(KANAYAMA.replace("HORIZON", str(h)), tmp_path, f"long{h:g}")
        n = spec.config.spec.n_steps
        temps[n] = _temp_bytes(spec, segments_for(n))
    assert sorted(temps) == [2000, 40000]
    assert temps[40000] <= 1.2 * temps[2000], temps


def test_forward_mode_memory_flat_in_the_horizon(tmp_path):
    """Forward mode (the primal and the tangents in one scan) stores nothing of the horizon's
    length: the step index is carried, not scanned over (an arange of the steps made the
    45 s forward-mode gradient of `nwmr bench --tune` 0.18 MB against 0.02 MB at 5 s)."""
    temps = {}
    for h in (10.0, 200.0):
        spec = _spec(KANAYAMA.replace("HORIZON", str(h)), tmp_path, f"fwd{h:g}")
        batch = T.make_batch(spec)
        x0 = jnp.asarray([g.start for g in spec.gains], jnp.float64)
        vg = jax.jit(forward_value_and_grad(make_objective(spec)))
        c = vg.lower(x0, batch.values, batch.mask).compile().memory_analysis()
        temps[spec.config.spec.n_steps] = c.temp_size_in_bytes
    assert sorted(temps) == [2000, 40000]
    assert temps[40000] <= 1.2 * temps[2000], temps


def test_auto_mode_by_number_of_gains(tmp_path):
    spec = _spec(KANAYAMA.replace("HORIZON", "1.0"), tmp_path, "auto")
    assert spec.gradient == "auto" and T.gradient_mode(spec) == "forward"
    many = spec.__class__(**{**spec.__dict__, "gains": spec.gains * 4})
    assert len(many.gains) > T.FORWARD_MAX_GAINS and T.gradient_mode(many) == "reverse"
    assert segments_for(45000) == 45 and segments_for(900) == 1
    assert math.ceil(2001 / 1000) == segments_for(2001)


SHARDED = r"""
import json, os, re, sys, tempfile
from pathlib import Path
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from nwmr_jax import tuning as T
from nwmr_jax.batching import local_mesh
from nwmr_jax.tuning.gradients import make_value_and_grad
d = Path(tempfile.mkdtemp()); (d / "k.toml").write_text(sys.argv[1])
spec = T.load_spec(d / "k.toml")
mesh2 = local_mesh()
mesh1 = jax.sharding.Mesh(np.array(jax.devices()[:1]), ("batch",))
b2, b1 = T.make_batch(spec, mesh2), T.make_batch(spec, mesh1)
x0 = jnp.asarray([g.start for g in spec.gains], jnp.float64)


def loop_collectives(hlo):
    # all-reduce instructions inside the while-loop bodies (one rendezvous per step)
    bodies = set(re.findall(r"body=%?([\w.\-]+)", hlo))
    n = 0
    for comp in re.split(r"\n(?=\S)", hlo):
        name = re.match(r"(?:ENTRY )?%?([\w.\-]+)", comp)
        if name and name.group(1) in bodies:
            n += comp.count(" all-reduce(")
    return n


out = {"devices": len(jax.devices()), "padded": int(b2.mask.shape[0])}
for mode in ("forward", "reverse"):
    f2 = make_value_and_grad(spec, b2, mesh2, mode)
    (j2, (t2, n2)), g2 = f2(x0, b2.values, b2.mask)
    (j1, (t1, n1)), g1 = make_value_and_grad(spec, b1, mesh1, mode)(x0, b1.values, b1.mask)
    hlo = f2.lower(x0, b2.values, b2.mask).compile().as_text()
    out[mode] = {
        "j": [float(j2), float(j1)], "g2": np.asarray(g2).tolist(), "g1": np.asarray(g1).tolist(),
        "terms": [{k: float(v) for k, v in t2.items()}, {k: float(v) for k, v in t1.items()}],
        "collectives": [hlo.count(c) for c in ("all-reduce(", "all-gather(", "all-to-all(",
                        "collective-permute(")],
        "in_loops": loop_collectives(hlo),
    }
print(json.dumps(out))
"""


def test_sharded_gradient_equals_one_device():
    """3 draws on 2 CPU devices (padded to 4, one masked) through `jax.shard_map`: value,
    terms and gradient equal the one-device computation to 1e-12 (float64; the sums differ
    in order only), in forward and reverse mode; the program's collectives are the final
    psum only (no all-gather: the draws stay on their device through the scan)."""
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    text = KANAYAMA.replace("HORIZON", "0.6")
    out = subprocess.run(
        [sys.executable, "-c", SHARDED, text], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 2 and r["padded"] == 4
    for mode in ("forward", "reverse"):
        m = r[mode]
        assert m["j"][0] == pytest.approx(m["j"][1], rel=1e-12)
        np.testing.assert_allclose(m["g2"], m["g1"], rtol=1e-12)
        for k, v in m["terms"][1].items():
            assert m["terms"][0][k] == pytest.approx(v, rel=1e-12)
        all_reduce, *others = m["collectives"]
        assert 1 <= all_reduce <= 4 and others == [0, 0, 0], m["collectives"]
        assert m["in_loops"] == 0, m  # plain jit's reverse mode had one in the backward loop
