"""`nwmr tune SPEC`: tune a scheme's gains, prove them on held-out draws, write tuned.toml."""

from __future__ import annotations

import sys
from pathlib import Path

from ..outdir import claim
from ..specs import ConfigError
from . import common

NAME = "tune"
HELP = "tune a scheme's gains (CMA-ES and L-BFGS on autodiff gradients)"


def add_arguments(p) -> None:
    p.add_argument("spec", help="tune spec TOML file (see tunes/)")
    common.add_out(p, "results/<spec name>")
    p.add_argument(
        "--steps",
        type=int,
        metavar="N",
        help="steps of the whole tune, polish included (overrides optimizer.steps)",
    )
    common.add_seed(p, "the training draws (overrides the spec's seed)")
    common.add_set(p, "tune spec")
    common.add_devices(
        p,
        "1: a small batch's gradient is bound by the per-step cost, not the batch width",
    )
    common.add_x64(p)
    common.add_no_compile_cache(p)
    common.add_no_plot(p)
    common.add_no_report(p)
    common.add_no_progress(p)
    common.add_plugin(p)


def execute(args) -> int:
    # deferred (here and below): these import jax, which must start after --devices is set
    import jax
    import numpy as np

    from .. import tuning as tune
    from ..budget import check, device_bytes, grad_bytes
    from ..dtype import float_dtype

    spec = tune.load_spec(args.spec, common.settings(args, {"seed": args.seed}) or None)
    if args.steps is not None:
        if not 1 <= args.steps <= 100000:
            raise ConfigError(f"--steps {args.steps}: out of range; allowed: [1, 100000]")
        spec = spec.with_overrides(steps=args.steps)
    print(
        f"{spec.source}: {len(spec.keys)} gains of {spec.config.spec.scheme}, "
        f"{spec.n_total} draw(s) x {spec.config.spec.n_steps} steps, {spec.optimizer} "
        f"up to {spec.settings.steps} steps (tol {spec.settings.tol:g} over "
        f"{spec.settings.window}), {jax.local_device_count()} {jax.default_backend()} "
        f"device(s)",
        flush=True,
    )
    check(
        grad_bytes(spec.config, spec.n_total, np.dtype(float_dtype()).itemsize),
        f"{spec.source}: the gradient through {spec.n_total} draw(s) x "
        f"{spec.config.spec.n_steps} steps",
        "use fewer draws (n_draws) or a shorter horizon (override.sim.horizon)",
        device_bytes(),
    )
    out = common.out_dir(args.out, args.spec)
    with common.lock(out, f"nwmr tune {args.spec}"):
        return _tune(args, tune, spec, out)


def _tune(args, tune, spec, out: Path) -> int:
    # deferred: summary imports jax, which starts after --devices sets XLA_FLAGS
    from ..summary import gain_table

    claim(out, "tune")  # an earlier study's files never sit beside this tune's
    common.on_interrupt(f"no gains were written yet ({out} holds no tune); run it again")
    kept = {"step": None, "warned": False}

    def on_accept(step, best, history):
        try:
            tune.write_tuned(spec, best, history, out)
        except OSError as exc:  # keep tuning; the best gains go into the interrupt/error line
            gains = ", ".join(f"{k} = {best[k]:.6g}" for k in spec.keys)
            if not kept["warned"]:
                print(
                    f"warning: {exc.filename or out / 'tuned.toml'}: cannot write "
                    f"({exc.strerror or exc}); tuning goes on, the best gains are printed",
                    file=sys.stderr,
                )
                kept["warned"] = True
            where = (
                f"{out}/tuned.toml holds step {kept['step']}'s"
                if kept["step"] is not None
                else "none is on disk"
            )
            common.on_interrupt(
                f"the best gains so far (step {step}; {where}): {gains}; go on from them "
                "with these gains in the base config"
            )
            return
        kept["step"] = step
        common.on_interrupt(
            f"the best gains so far (step {step}) are in {out}/tuned.toml, the history in "
            f"{out}/history.csv; go on from them with tuned.toml as the base"
        )

    try:
        result = tune.tune(spec, progress=not args.no_progress, on_accept=on_accept)
    except (ConfigError, OSError, KeyboardInterrupt):
        raise  # one line from cli.main, with what was kept (the interrupt note)
    except Exception:
        if kept["step"] is not None:
            print(
                f"error: the tune failed; the best gains so far (step {kept['step']}) are in "
                f"{out}/tuned.toml",
                file=sys.stderr,
            )
        raise
    man = tune.write_outputs(spec, result, out, plot=not args.no_plot)
    common.on_interrupt(f"the tune is in {out} (verified by manifest.json); the report not")
    print(gain_table(man["gains"]))
    if man["rejected_steps"]:
        print(
            f"warning: {len(man['rejected_steps'])} step(s) rejected (non-finite objective or "
            f"gradient: a draw diverged), at {man['rejected_steps']}",
            file=sys.stderr,
        )
    print(
        f"\nobjective {man['initial_objective']:.6g} -> {man['final_objective']:.6g} "
        f"(best at step {man['best_step']}; stopped: {man['stop_reason']}) in "
        f"{man['wall_s']:.1f} s ({common.compile_line(man['compile_s'], man['wall_s'])}); "
        f"wrote {out}/"
    )
    print(tune.spent_line(man))
    held = man["heldout"]
    for r in held["rows"]:
        if r["quantity"] == "objective" or len(held["rows"]) <= 8:
            print(
                f"  held-out ({r['n_draws']} draws, seed {held['seed']}, {r['horizon_s']:g} s) "
                f"{r['quantity']}: {r['start_mean']:.6g} -> {r['tuned_mean']:.6g} "
                f"({100 * r['change']:+.1f} %; diff CI [{r['mean_diff_ci_low']:.3g}, "
                f"{r['mean_diff_ci_high']:.3g}]), tuned wins {100 * r['win_rate']:.0f} %"
            )
    if not args.no_report:
        common.write_report(out)
    return 0
