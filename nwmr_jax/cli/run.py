"""`nwmr run CONFIG`: one closed-loop run of a scenario file, recorded."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..outdir import claim
from . import common

NAME = "run"
HELP = "simulate one scenario and record its trajectory"
# the files of a run, removed before the next run into the folder writes its own
FILES = ("trajectory.parquet", "metrics.json", "run.png")


def add_arguments(p) -> None:
    p.add_argument("config", help="scenario TOML file (see configs/)")
    common.add_out(p, "results/<config name>")
    common.add_set(p, "scenario file")
    common.add_seed(p, "the sensor-noise streams (sensors.seed)")
    common.add_x64(p)
    common.add_no_compile_cache(p)
    common.add_no_plot(p)
    common.add_plugin(p)


def execute(args) -> int:
    # deferred (here and below): these import jax, which must start after --devices is set
    from .. import config as cfgmod
    from ..budget import check, recorded_bytes

    extra = {"sensors.seed": args.seed}
    cfg = cfgmod.load(args.config, common.settings(args, extra) or None)
    check(
        recorded_bytes(cfg),
        f"{args.config}: the recorded trajectory of {cfg.spec.n_steps} steps",
        "record fewer steps (sim.record_every) or a shorter sim.horizon",
    )
    out = common.out_dir(args.out, args.config)
    with common.lock(out, "nwmr run"):
        return _run(args, cfg, out)


def _run(args, cfg, out: Path) -> int:
    # deferred: jax, numpy and pandas load after --devices sets XLA_FLAGS
    import jax
    import numpy as np

    from .. import summary
    from ..diverged import masked
    from ..dtype import float_dtype
    from ..results import signals_frame, write_json, write_parquet
    from ..sim import make_rollout

    claim(out, "run")  # an earlier study's files never sit beside this run's
    again = " ".join(["nwmr run", str(args.config), *_flags(args), "--out", str(out)])
    common.on_interrupt(f"{out} holds no run (an earlier one was removed); run again: {again}")

    rollout = jax.jit(make_rollout(cfg.spec, record=True))
    t0 = time.perf_counter()
    compiled = rollout.lower(cfg.scenario).compile()
    t1 = time.perf_counter()
    m, sig = compiled(cfg.scenario)
    jax.block_until_ready(m)
    t2 = time.perf_counter()
    traj = signals_frame(sig)
    # a diverged run has no metric values: NaN, never its frozen partial sums (diverged.py)
    metrics = masked({k: np.asarray(v).item() for k, v in m.items()})
    info = {
        "config": str(args.config),
        "scheme": cfg.spec.scheme,
        "dt": cfg.spec.dt,
        "horizon": cfg.spec.horizon,
        "n_steps": cfg.spec.n_steps,
        "dtype": str(np.dtype(float_dtype())),
        "compile_s": round(t1 - t0, 3),
        "run_s": round(t2 - t1, 3),
        "settings": common.settings(args, {"sensors.seed": args.seed}),
    }
    write_parquet(traj, out / "trajectory.parquet")
    write_json({"metrics": metrics, "run": info}, out / "metrics.json")
    common.on_interrupt(f"the run is in {out} (trajectory.parquet, metrics.json); the figure not")
    if not args.no_plot:
        # deferred: matplotlib, only when the figure is drawn
        from ..plots import run_figure, run_info
        from ..results import save_figure

        title = f"{cfg.spec.scheme}: {args.config} ({cfg.spec.horizon:g} s)"
        save_figure(run_figure(traj, run_info(cfg, title)), out / "run.png")
    # deferred: these import jax (the CLI imports no jax at the top)
    from ..metrics import input_kind
    from ..schemes import get_scheme

    inputs = input_kind(get_scheme(cfg.spec.scheme).plant, cfg.scenario.model)
    print(summary.run_table(metrics, float(cfg.scenario.metrics.t_settle), inputs))
    if cfg.spec.detection is not None:
        for n in cfg.spec.detection.estimates:
            print(
                f"detection {n}: first alarm {metrics[f'det_{n}_t_alarm']:.4g} s, false alarm "
                f"{bool(metrics[f'det_{n}_false_alarm'])}, detected "
                f"{bool(metrics[f'det_{n}_detected'])}, delay {metrics[f'det_{n}_delay']:.4g} s"
            )
    print(
        f"\n{cfg.spec.scheme}: {cfg.spec.n_steps} steps of {cfg.spec.dt:g} s in "
        f"{info['run_s']:.2f} s ({common.compile_line(t1 - t0, t2 - t0)}), {info['dtype']}; "
        f"wrote {out}/"
    )
    if metrics["diverged"]:
        print(
            "warning: the run diverged (non-finite or out-of-bounds state); its metrics are NaN",
            file=sys.stderr,
        )
    return 0


def _flags(args) -> list[str]:
    """The flags of this command line that running it again needs."""
    out = [f for s in args.settings or () for f in ("--set", f"'{s}'")]
    if args.seed is not None:
        out += ["--seed", str(args.seed)]
    if args.x64:
        out.append("--x64")
    return out
