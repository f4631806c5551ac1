"""`nwmr bench`: robot-steps per second of the metrics-only batch, and a NumPy peer.

The batch is the one a sweep with the default [plots] metrics compiles: every metric group
except those on demand (the torque plant's com_*, `metrics.asked`).

The scenario is that of `configs/figure8_faults.toml` (figure-eight, chapter 3.1's velocity
fault from t = 8 s, chapter 3.2's disturbance on [10, 35) s, 10 % mass and inertia error),
shifted so that the fault and the disturbance act from t = 0, with the initial offset and the
fault size drawn (batched leaves) and everything else unbatched. A robot-step is one control
period of one draw. Measured per scheme, batch size, device set (one device vs all local
devices) and dtype: compile time (lower + compile), the run time of one warm call, and XLA's
memory estimate for the executable (arguments + outputs + temporaries); the process's peak RSS
is in the header.

`numpy_kanayama_pi` is the vectorized NumPy implementation of `kanayama_pi` that a user would
write: the same equations (Kanayama (2.6), PI inner loop, DC-servo velocity dynamics (2.30),
input/velocity faults, disturbances, RK4 with zero-order hold) over arrays of draws, with the
same running metrics. `tests/test_bench.py` checks it against the JAX rollout in float64.
"""

from __future__ import annotations

import dataclasses
import resource
import time
from pathlib import Path

import jax
import numpy as np

from . import budget, config
from .batching import batched_rollout, batched_scenario
from .config import MAX_STEPS, ConfigError
from .dtype import float_dtype
from .machine import machine
from .outdir import Lock, claim, prepare
from .robot import PLANTS
from .schemes import SCHEMES
from .tables import markdown_table

DT = 0.001
DEFAULT_SIZES = (1, 64, 1024, 8192, 65536)
DRAWN = ("initial.dx", "initial.dy", "faults.0.w_a")
# noisy variants (issue 10): pose and velocity noise, each draw its own stream (sensors.draw);
# the target is >= 0.6x the noise-free throughput of the same scheme
NOISY = {
    "kanayama_pi_fo": {"std_x": 0.002, "std_y": 0.002, "std_theta": 0.002, "std_v": 0.01,
                       "std_w": 0.02},
}  # fmt: skip
NOISY_SUFFIX = "+noise"


def bench_table(scheme: str, steps: int) -> dict:
    """The benchmark scenario as a config table (figure8_faults, fault/disturbance from 0)."""
    t = {
        "scheme": scheme,
        "sim": {"dt": DT, "horizon": steps * DT},
        "reference": {"kind": "figure8", "amplitude": 2.0, "omega": 0.25},
        "uncertainty": {"mass_rel": 0.1, "inertia_rel": 0.1},
        "initial": {"dx": 0.3, "dy": -0.2, "dtheta": 0.2},
        "metrics": {"t_settle": 0.5 * steps * DT},
        "faults": [{"t_on": 0.0, "v_b": 0.25, "v_freq": 1.0, "w_a": 0.3}],
        "disturbances": [
            {
                "t_on": 0.0,
                "t_off": 35.0,
                "v_amp": 3.0,
                "v_freq": 1.0,
                "w_amp": 2.0,
                "w_freq": 1.0,
                "w_phase": 1.5707963267948966,
            },
        ],  # fmt: skip
    }
    if not PLANTS[SCHEMES[scheme].plant].has_motors:
        t["disturbances"] = []  # the kinematic plant has no velocity dynamics to disturb
    return t


def draws(n: int, dtype) -> dict[str, np.ndarray]:
    u = np.linspace(0.0, 1.0, n, dtype=np.float64)
    return {
        "initial.dx": (0.3 * np.cos(7.0 * u)).astype(dtype),
        "initial.dy": (0.2 * np.sin(5.0 * u)).astype(dtype),
        "faults.0.w_a": (0.5 * u).astype(dtype),
    }


REPEATS = 3  # timed runs after a warm-up run; the figure is the fastest
REPEAT_BUDGET_S = 3.0  # fewer timed runs where one takes longer than this / REPEATS


def best_time(run, repeats: int = REPEATS, budget_s: float = REPEAT_BUDGET_S) -> float:
    """The fastest of up to `repeats` timed calls of `run()` after one untimed warm-up call
    (first-call allocation), stopping early once `budget_s` is spent (at least one timed call).

    The fastest, not the mean: on a shared machine other jobs only ever slow a run down."""
    run()
    best, spent = float("inf"), 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        dt = time.perf_counter() - t0
        best, spent = min(best, dt), spent + dt
        if spent >= budget_s:
            break
    return best


def measure(scheme: str, n: int, steps: int, devices, noisy: bool = False) -> dict:
    """Compile and time one metrics-only batch of `n` draws on `devices` (with the sensor
    noise of `NOISY[scheme]` and one noise stream per draw if `noisy`): `best_time`."""
    # deferred: pandas (sweep_spec loads it); bench imports no pandas at the top
    from .sweep_spec import DEFAULT_PLOT_METRICS, NOISE_DRAW

    table = bench_table(scheme, steps)
    if noisy:
        table["sensors"] = dict(NOISY[scheme])
    cfg = config.from_table(table, "<bench>")
    # the metrics a sweep with the default [plots] compiles (no com_*: `metrics.asked`)
    cfg = dataclasses.replace(cfg, spec=cfg.spec.asking(DEFAULT_PLOT_METRICS))
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    dtype = np.dtype(float_dtype())
    row = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    values = draws(n, dtype)
    keys = DRAWN
    if noisy:
        values[NOISE_DRAW] = np.arange(n, dtype=np.int32)
        keys = (*DRAWN, NOISE_DRAW)
    vals = {k: jax.device_put(v, row) for k, v in values.items()}
    p = batched_scenario(cfg.scenario, vals)
    t0 = time.perf_counter()
    compiled = batched_rollout(cfg, keys, mesh).lower(p).compile()
    compile_s = time.perf_counter() - t0
    run_s = best_time(lambda: jax.block_until_ready(compiled(p)))
    mem = compiled.memory_analysis()
    nbytes = None
    if mem is not None:
        nbytes = sum(
            getattr(mem, k, 0) or 0
            for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")
        )
    return {
        "scheme": scheme + (NOISY_SUFFIX if noisy else ""),
        "impl": "jax",
        "batch": n,
        "devices": len(devices),
        "dtype": str(dtype),
        "steps": steps,
        "compile_s": round(compile_s, 3),
        "run_s": round(run_s, 4),
        "robot_steps_per_s": n * steps / run_s,
        "xla_bytes": nbytes,
    }


# --- the NumPy peer ------------------------------------------------------------------------


def numpy_kanayama_pi(cfg, values: dict[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
    """`kanayama_pi` over arrays of draws in vectorized NumPy (float64), metrics only.

    Every number comes from `cfg.scenario`, the drawn keys of `values` (DRAWN) replace theirs.
    """
    p = cfg.scenario
    ref, mod, unc, lim, g = p.reference, p.model, p.uncertainty, p.limits, p.gains
    n = len(next(iter(values.values())))
    dx0 = values.get("initial.dx", np.full(n, p.initial.dx))
    dy0 = values.get("initial.dy", np.full(n, p.initial.dy))
    faults = [
        {f: np.asarray(getattr(w, f), float) for f in w.__dataclass_fields__} for w in p.faults
    ]
    if "faults.0.w_a" in values:
        faults[0]["w_a"] = values["faults.0.w_a"]
    dists = [{f: float(getattr(d, f)) for f in d.__dataclass_fields__} for d in p.disturbances]

    def k_of(m, inertia):
        gg = mod.N * mod.k_a / mod.R_a
        return (
            gg / (mod.r * m),
            -2.0 * gg * mod.N * mod.k_b / (mod.r**2 * m),
            mod.h * gg / (mod.r * inertia),
            -2.0 * mod.h**2 * gg * mod.N * mod.k_b / (mod.r**2 * inertia),
        )

    m_true = mod.m * (1.0 + unc.mass_rel) + unc.m_per_eta * unc.eta
    i_true = mod.I * (1.0 + unc.inertia_rel) + unc.I_per_eta * unc.eta
    k1, k2, k3, k4 = k_of(m_true, i_true)
    A, om = ref.amplitude, ref.omega

    def reference(t):
        s1, c1, s2, c2 = np.sin(om * t), np.cos(om * t), np.sin(2 * om * t), np.cos(2 * om * t)
        xd, yd = ref.x0 + A * s1, ref.y0 + 0.5 * A * s2
        dx, dy = A * om * c1, A * om * c2
        ddx, ddy = -A * om**2 * s1, -2 * A * om**2 * s2
        v2 = dx * dx + dy * dy
        return xd, yd, np.arctan2(dy, dx), np.sqrt(v2), (dx * ddy - dy * ddx) / v2

    def deriv(t, x, y, th, v, w, u1, u2, tk):
        # the windows switch at control instants t_k (faults.py); the sinusoids run in t
        for f in faults:
            on = float(f["t_on"] <= tk < f["t_off"])
            u1 = u1 + on * ((f["alpha_1"] - 1.0) * u1 + f["du_1"])
            u2 = u2 + on * ((f["alpha_2"] - 1.0) * u2 + f["du_2"])
        d_v = d_w = 0.0
        for d in dists:
            on = float(d["t_on"] <= tk < d["t_off"])
            d_v += on * (d["v_amp"] * np.sin(d["v_freq"] * t + d["v_phase"]) + d["v_bias"])
            d_w += on * (d["w_amp"] * np.sin(d["w_freq"] * t + d["w_phase"]) + d["w_bias"])
        fv = np.zeros_like(v)
        fw = np.zeros_like(w)
        h = mod.h
        for f in faults:
            on = float(f["t_on"] <= tk < f["t_off"])
            wr, wl = f["mu_R"] * (v + h * w), f["mu_L"] * (v - h * w)
            sv = np.sin(f["v_freq"] * t + f["v_phase"])
            sw = np.sin(f["w_freq"] * t + f["w_phase"])
            fv = fv + on * ((f["v_a"] + f["v_b"] * sv) * v + f["v_c"] + 0.5 * (wr + wl))
            fw = fw + on * ((f["w_a"] + f["w_b"] * sw) * w + f["w_c"] + (wr - wl) / (2 * h))
        vr = v - fv
        return (
            vr * np.cos(th),
            vr * np.sin(th),
            w - fw,
            k1 * u1 + k2 * v + d_v,
            k3 * u2 + k4 * w + d_w,
        )

    xd, yd, thd, _, _ = reference(0.0)
    s = [xd + dx0, yd + dy0, thd + p.initial.dtheta + 0 * dx0, 0 * dx0 + p.initial.v,
         0 * dx0 + p.initial.w]  # fmt: skip
    i_v, i_w = np.zeros(n), np.zeros(n)
    names = ("x_e", "y_e", "theta_e", "pos")
    acc = {f"{k}_{q}": np.zeros(n) for k in names for q in ("iae", "ise", "max")}
    acc["effort"] = np.zeros(n)
    gk, gi = g.kinematic, g.inner
    dt = cfg.spec.dt
    for k in range(steps):
        t = k * dt
        xd, yd, thd, vd, wd = reference(t)
        x, y, th, v, w = s
        ex, ey = xd - x, yd - y
        c, sn = np.cos(th), np.sin(th)
        x_e, y_e = c * ex + sn * ey, -sn * ex + c * ey
        th_e = np.angle(np.exp(1j * (thd - th)))
        v_c = np.clip(vd * np.cos(th_e) + gk.k_x * x_e, -lim.v_max, lim.v_max)
        w_c = np.clip(wd + gk.k_y * vd * y_e + gk.k_theta * np.sin(th_e), -lim.w_max, lim.w_max)
        e_v, e_w = v_c - v, w_c - w
        u1 = gi.kp_v * e_v + gi.ki_v * i_v
        u2 = gi.kp_w * e_w + gi.ki_w * i_w
        i_v, i_w = i_v + e_v * dt, i_w + e_w * dt
        u_r = np.clip(0.5 * (u1 + u2), -mod.u_max, mod.u_max)
        u_l = np.clip(0.5 * (u1 - u2), -mod.u_max, mod.u_max)
        u1, u2 = u_r + u_l, u_r - u_l
        k_1 = deriv(t, *s, u1, u2, t)
        k_2 = deriv(t + dt / 2, *[a + dt / 2 * b for a, b in zip(s, k_1, strict=True)], u1, u2, t)
        k_3 = deriv(t + dt / 2, *[a + dt / 2 * b for a, b in zip(s, k_2, strict=True)], u1, u2, t)
        k_4 = deriv(t + dt, *[a + dt * b for a, b in zip(s, k_3, strict=True)], u1, u2, t)
        s = [
            a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s, k_1, k_2, k_3, k_4, strict=True)
        ]
        errs = {"x_e": x_e, "y_e": y_e, "theta_e": th_e, "pos": np.hypot(ex, ey)}
        for name, e in errs.items():
            a = np.abs(e)
            acc[f"{name}_iae"] += dt * a
            acc[f"{name}_ise"] += dt * a * a
            if t >= p.metrics.t_settle:
                np.maximum(acc[f"{name}_max"], a, out=acc[f"{name}_max"])
        acc["effort"] += dt * (u1 * u1 + u2 * u2)
    return acc


def measure_numpy(n: int, steps: int) -> dict:
    cfg = config.from_table(bench_table("kanayama_pi", steps), "<bench>")
    vals = draws(n, np.float64)
    t0 = time.perf_counter()
    numpy_kanayama_pi(cfg, vals, steps)
    t1 = time.perf_counter()
    return {
        "scheme": "kanayama_pi",
        "impl": "numpy",
        "batch": n,
        "devices": 1,
        "dtype": "float64",
        "steps": steps,
        "compile_s": 0.0,
        "run_s": round(t1 - t0, 4),
        "robot_steps_per_s": n * steps / (t1 - t0),
        "xla_bytes": None,
    }


# --- the command ---------------------------------------------------------------------------


def run(sizes, steps: int, schemes, quick: bool, progress=print) -> tuple[list[dict], dict]:
    """Every measurement: kanayama_pi over sizes x {1, all devices} x {float32, float64}, every
    scheme at the largest size <= 8192 (float32, all devices), the noisy variants of `NOISY`
    at that size, and the NumPy peer."""
    all_dev = jax.local_devices()
    sets = [all_dev] if quick or len(all_dev) == 1 else [all_dev[:1], all_dev]
    dtypes = [False] if quick else [False, True]
    main_n = max([s for s in sizes if s <= 8192] or [min(sizes)])
    rows = []
    width = max(len(s) + len(NOISY_SUFFIX) * (s in NOISY) for s in ["kanayama_pi", *schemes])
    x64_before = jax.config.jax_enable_x64
    try:
        for x64 in dtypes:
            jax.config.update("jax_enable_x64", x64)
            for devs in sets:
                for n in sizes:
                    if n % len(devs):
                        continue
                    rows.append(measure("kanayama_pi", n, steps, devs))
                    progress(_line(rows[-1], width))
        jax.config.update("jax_enable_x64", False)
        for s in schemes:
            if s == "kanayama_pi" and main_n in sizes:
                continue
            if main_n % len(all_dev) == 0:
                rows.append(measure(s, main_n, steps, all_dev))
                progress(_line(rows[-1], width))
        for s in schemes:
            if s in NOISY and main_n % len(all_dev) == 0:
                rows.append(measure(s, main_n, steps, all_dev, noisy=True))
                progress(_line(rows[-1], width))
        rows.append(measure_numpy(main_n, steps))
        progress(_line(rows[-1], width))
    finally:
        jax.config.update("jax_enable_x64", x64_before)
    info = machine()
    info["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return rows, info


def _line(r: dict, width: int = 0) -> str:
    """One progress line; `width` is that of the longest scheme name measured."""
    return (
        f"{r['impl']:>5} {r['scheme']:<{width}} batch {r['batch']:>6} dev {r['devices']} "
        f"{r['dtype']:<7} {r['robot_steps_per_s']:10.3g} robot-steps/s  "
        f"compile {r['compile_s']:.2f} s"
    )


def markdown(rows: list[dict], info: dict) -> str:
    """The results as a Markdown table whose columns fit their longest cell."""
    header = ["scheme", "impl", "batch", "devices", "dtype", "robot-steps/s", "compile s", "XLA MB"]
    cells = [
        [
            r["scheme"], r["impl"], str(r["batch"]), str(r["devices"]), r["dtype"],
            f"{r['robot_steps_per_s']:.3g}", f"{r['compile_s']:.2f}",
            f"{r['xla_bytes'] / 2**20:.1f}" if r["xla_bytes"] else "",
        ]
        for r in rows
    ]  # fmt: skip
    lines = [
        f"Measured on {info['cpu']} ({info['usable_cores']} cores, {info['platform']}, "
        f"jax {info['jax']}), {rows[0]['steps']} steps of {DT * 1e3:g} ms, peak RSS "
        f"{info['peak_rss_mb']:.0f} MB.",
        "",
        markdown_table(header, cells, "llrrlrrr"),
    ]
    np_rows = [r for r in rows if r["impl"] == "numpy"]
    best = [
        r for r in rows if r["impl"] == "jax" and r["scheme"] == "kanayama_pi"
        and r["dtype"] == "float32" and np_rows and r["batch"] == np_rows[0]["batch"]
    ]  # fmt: skip
    for r in rows:  # each noisy variant against its scheme's noise-free figure, same run
        base = r["scheme"].removesuffix(NOISY_SUFFIX)
        free = [
            q for q in rows if q["scheme"] == base and q["impl"] == "jax"
            and (q["batch"], q["devices"], q["dtype"]) == (r["batch"], r["devices"], r["dtype"])
        ]  # fmt: skip
        if r["scheme"].endswith(NOISY_SUFFIX) and free:
            ratio = r["robot_steps_per_s"] / free[0]["robot_steps_per_s"]
            lines += [
                "",
                f"{r['scheme']}: {ratio:.2f}x the noise-free throughput of {base} "
                f"(batch {r['batch']}, {r['dtype']}, {r['devices']} device(s); target >= 0.6).",
            ]
    if np_rows and best:
        top = max(best, key=lambda r: r["robot_steps_per_s"])
        ratio = top["robot_steps_per_s"] / np_rows[0]["robot_steps_per_s"]
        lines += [
            "",
            f"kanayama_pi, batch {top['batch']}, float32, {top['devices']} device(s): "
            f"{ratio:.1f}x the vectorized NumPy peer.",
        ]
    return "\n".join(lines)


def check_sizes(sizes, steps: int, schemes, quick: bool) -> None:
    """Refuse, before compiling, a batch size whose memory cannot fit (`budget`)."""
    main_n = max([s for s in sizes if s <= 8192] or [min(sizes)])
    itemsize = 4 if quick else 8
    limit = budget.device_bytes()
    for scheme in ["kanayama_pi", *(s for s in schemes if s != "kanayama_pi")]:
        cfg = config.from_table(bench_table(scheme, steps), "<bench>", quiet=True)
        per = budget.batch_bytes_per_draw(cfg, itemsize)
        n = max(sizes) if scheme == "kanayama_pi" else main_n
        budget.check(n * per, f"--sizes {n} ({scheme})", "use smaller --sizes", limit)


def main(args) -> int:
    if getattr(args, "tune", False):  # gradient costs and the tuners' race (tuning/bench.py)
        # deferred: the tuning package (pandas), only for --tune
        from .tuning.bench import main as tune_main

        return tune_main(args)

    sizes = tuple(args.sizes or DEFAULT_SIZES)
    if any(s < 1 for s in sizes) or not 1 <= args.n_steps <= MAX_STEPS:
        raise ConfigError(f"--sizes must be >= 1 and --n-steps in [1, {MAX_STEPS}]")
    schemes = args.schemes or list(SCHEMES)
    for s in schemes:
        if s not in SCHEMES:
            raise ConfigError(f"--schemes {s}: unknown scheme; allowed: {', '.join(SCHEMES)}")
    out = None
    if args.out:
        out = prepare(args.out)
    check_sizes(sizes, args.n_steps, schemes, args.quick)
    rows, info = run(sizes, args.n_steps, schemes, args.quick)
    table = markdown(rows, info)
    print("\n" + table)
    if out is not None:
        # deferred: pandas, only to write --out
        import pandas as pd

        from .results import atomic_write, write_csv, write_json

        with Lock(out, "nwmr bench"):
            claim(out, "bench")  # an earlier study's files never sit beside the bench's
            write_csv(pd.DataFrame(rows), out / "bench.csv")
            write_json({"machine": info, "rows": rows}, out / "bench.json")
            atomic_write(out / "bench.md", lambda tmp: Path(tmp).write_text(table + "\n"))
        print(f"wrote {out}/bench.csv, bench.json, bench.md")
    return 0
