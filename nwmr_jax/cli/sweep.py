"""`nwmr sweep SPEC`: a Monte-Carlo sweep of a spec (or a tuned comparison) into a folder."""

from __future__ import annotations

from pathlib import Path

from ..specs import ConfigError
from . import common

NAME = "sweep"
HELP = "Monte-Carlo sweep of a spec over all devices"


def add_arguments(p) -> None:
    p.add_argument("spec", help="sweep spec TOML file (see sweeps/)")
    common.add_out(p, "results/<spec name>")
    p.add_argument(
        "--n-draws", type=int, metavar="N", help="random draws (overrides the spec's n_draws)"
    )
    common.add_seed(p, "the draws (overrides the spec's seed)")
    common.add_schemes(p, "schemes to compare (overrides the spec's schemes)")
    common.add_set(p, "sweep spec")
    p.add_argument(
        "--chunk", type=int, metavar="N", help="draws per batch (overrides the spec's chunk)"
    )
    p.add_argument("--resume", action="store_true", help="skip chunks already in DIR/chunks")
    common.add_devices(p)
    common.add_x64(p)
    common.add_no_compile_cache(p)
    common.add_no_plot(p)
    common.add_no_report(p)
    common.add_no_progress(p)
    common.add_plugin(p)


def overrides(args) -> dict:
    """The spec keys the command line sets: --set, --n-draws, --seed, --schemes."""
    return common.settings(
        args, {"n_draws": args.n_draws, "seed": args.seed, "schemes": args.schemes}
    )


def execute(args) -> int:
    # deferred (here and below): these import jax, which must start after --devices is set
    import jax

    from .. import compare
    from .. import sweep as sw
    from ..summary import study_summary

    sw.init_distributed()
    spec = compare.load(args.spec, overrides=overrides(args) or None)
    if args.chunk is not None and not 1 <= args.chunk <= 2**22:
        raise ConfigError(f"--chunk {args.chunk}: out of range; allowed: [1, {2**22}]")
    if spec.sobol is not None:  # [sensitivity] method = "sobol": a Sobol study instead
        return _sobol_study(spec, args)
    sw.check_runnable(spec)
    print(sw.plan(spec, args.chunk), flush=True)
    sw.check_sizes(spec, args.chunk)
    out = common.out_dir(args.out, args.spec)
    if args.resume:
        sw.check_resume(spec, out, args.chunk)
    first = jax.process_index() == 0
    with common.lock(out, f"nwmr sweep {args.spec}", held=first):
        if spec.tune is not None:  # a tuned comparison (compare.py)
            return _tuned_comparison(spec, out, args)
        again = " ".join(["nwmr sweep", str(args.spec), *_flags(args), "--out", str(out)])
        common.on_interrupt(
            f"finished chunks are kept in {out}/chunks; resume with: {again} --resume"
        )
        man = sw.sweep_folder(spec, out, args.chunk, args.resume, not args.no_progress)
        if man is None:
            print(f"process {jax.process_index()}: chunks written to {out}/chunks")
            return 0
        common.on_interrupt(
            f"the results are in {out} (verified by manifest.json); draw the figures with: "
            f"nwmr plot {out}"
        )
        if not args.no_plot:
            write_figures(out, spec.plot_metrics, spec.bins)
        report = None if args.no_report else common.write_report(out, show=False)
    print(study_summary(out, spec.plot_metrics))  # the headline first
    print(
        f"\n{man['n_total']} draws x {len(man['schemes'])} schemes in {man['wall_s']:.1f} s "
        f"({man['robot_steps_per_s']:.3g} robot-steps/s; "
        f"{common.compile_line(sum(man['compile_s'].values()), man['wall_s'])}); wrote {out}/"
    )
    if report is not None:
        print(f"report: {report}")
    return 0


def _flags(args) -> list[str]:
    """The flags of this command line that a resumed run needs again (same draws, schemes,
    chunks)."""
    out = []
    if args.n_draws is not None:
        out += ["--n-draws", str(args.n_draws)]
    if args.seed is not None:
        out += ["--seed", str(args.seed)]
    if args.schemes:
        out += ["--schemes", ",".join(args.schemes)]
    for s in args.settings or ():
        out += ["--set", f"'{s}'"]
    if args.chunk:
        out += ["--chunk", str(args.chunk)]
    if args.x64:
        out.append("--x64")
    return out


def write_figures(out: Path, metrics=None, bins: int | None = None) -> list:
    """The figures of the sweep in `out`, from its files (checked against the manifest)."""
    from ..figures import write_sweep_figures  # deferred: matplotlib, jax
    from ..sweep import SweepResult

    return write_sweep_figures(SweepResult.read(out), out, metrics, bins)


def _tuned_comparison(spec, out, args) -> int:
    # deferred: jax, after --devices sets XLA_FLAGS
    import jax

    from .. import compare
    from ..summary import sweep_table

    if args.resume or jax.process_count() > 1:
        raise ConfigError(
            f"{spec.source}: tune: a tuned comparison runs in one process without --resume"
        )
    again = " ".join(["nwmr sweep", str(args.spec), *_flags(args), "--out", str(out)])
    common.on_interrupt(
        f"{out} holds no finished tuned comparison (one does not resume); run it again: {again}"
    )

    def figures(folder, s):
        if not args.no_plot:
            write_figures(folder, s.plot_metrics, s.bins)

    man = compare.run(spec, out, args.chunk, not args.no_progress, figures)
    common.on_interrupt(f"the tuned comparison is in {out} (manifest.json); the reports not")
    for name, t in man["tunes"].items():
        print(
            f"tuned {name}: objective {t['objective_start']:.6g} -> {t['objective_tuned']:.6g} "
            f"({t['evaluations']} evaluations, {t['stop_reason']})"
        )
    for kind in ("default", "tuned"):
        print(f"\n{kind} gains:")
        print(sweep_table(out / kind, spec.plot_metrics))
    print(f"\ntuned comparison in {man['wall_s']:.1f} s; wrote {out}/ (comparison.csv)")
    if not args.no_report:
        for kind in ("default", "tuned"):
            common.write_report(out / kind)
        common.write_report(out)
    return 0


def _sobol_study(spec, args) -> int:
    """A spec with [sensitivity] method = "sobol": the Saltelli sample through every scheme,
    the Sobol indices (robust/sobol.py); one process, no --resume, no --n-draws."""
    # deferred: jax, after --devices sets XLA_FLAGS
    import jax

    from ..robust.sobol import check_sizes, require_salib, sobol
    from ..summary import sobol_lines

    for flag, bad in (("--resume", args.resume), ("--n-draws", args.n_draws is not None)):
        if bad:
            raise ConfigError(
                f"{spec.source}: [sensitivity] method = 'sobol': {flag} does not apply (the "
                "sample size is sensitivity.n_base: --set sensitivity.n_base=N)"
            )
    if jax.process_count() > 1:
        raise ConfigError(f"{spec.source}: a Sobol study runs in one process")
    require_salib(spec.source)
    check_sizes(spec, args.chunk)
    s = spec.sobol
    rows = s.n_base * (len(spec.draws) + 2)
    steps = spec.configs[spec.schemes[0]].spec.n_steps
    print(
        f"{spec.source}: Sobol study of {len(spec.draws)} drawn key(s): base sample {s.n_base}, "
        f"{rows} runs x {len(spec.schemes)} scheme(s) x {steps} steps = "
        f"{rows * len(spec.schemes) * steps:.3g} robot-steps",
        flush=True,
    )
    out = common.out_dir(args.out, args.spec)
    with common.lock(out, f"nwmr sweep {args.spec}"):
        common.on_interrupt(f"nothing was written to {out} (a Sobol study writes at the end)")
        res = sobol(spec, chunk=args.chunk, progress=not args.no_progress)
        res.write(out, figures=not args.no_plot)
        common.on_interrupt(f"the results are in {out}; write the report with: nwmr report {out}")
        if not args.no_report:
            common.write_report(out)
    print(sobol_lines(out))
    man = res.manifest
    print(
        f"\n{rows} runs x {len(man['schemes'])} schemes in {man['wall_s']:.1f} s (compile "
        f"{sum(man['compile_s'].values()):.1f} s); wrote {out}/"
    )
    return 0
