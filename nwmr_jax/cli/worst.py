"""`nwmr worst SPEC`: the worst point of a sweep spec's drawn box for each scheme, against
random sampling at the same budget.

The objective and the budget come from the spec's [worst] table (`robust.settings`), which
--metric, --requirement and --budget override. Writes worst.csv, worst_history.csv,
worst_<scheme>.toml (a scenario that `nwmr run` replays), worst_<scheme>.png (that run),
worst_progress.png, manifest.json and report.html into DIR, all at the end.
"""

from __future__ import annotations

from . import common

NAME = "worst"
HELP = "search the drawn box for each scheme's worst case"


def add_arguments(p) -> None:
    p.add_argument("spec", help="sweep spec TOML file (see sweeps/); its [worst] table, if any")
    common.add_out(p, "results/<spec name>")
    p.add_argument(
        "--metric", metavar="M", help="maximise this metric (overrides the spec's [worst])"
    )
    p.add_argument(
        "--requirement",
        metavar="LABEL",
        help="minimise the margin of this [[requirement]] (its label or name)",
    )
    p.add_argument(
        "--budget", type=int, metavar="N", help="simulations per scheme (overrides worst.budget)"
    )
    common.add_seed(p, "the random points and CMA-ES")
    common.add_schemes(p, "schemes to search (overrides the spec's schemes)")
    common.add_set(p, "sweep spec")
    common.add_devices(p)
    common.add_x64(p)
    common.add_no_plot(p)
    common.add_no_report(p)
    common.add_no_progress(p)
    common.add_plugin(p)


def execute(args) -> int:
    # deferred: these import jax, which must start after --devices is set
    from .. import compare
    from ..robust import worst
    from ..specs import ConfigError
    from ..summary import worst_lines

    if args.metric is not None and args.requirement is not None:
        raise ConfigError("--metric and --requirement: give one of them")
    spec = compare.load(
        args.spec, overrides=common.settings(args, {"seed": args.seed, "schemes": args.schemes})
    )
    spec = worst.with_settings(
        spec, metric=args.metric, requirement=args.requirement, budget=args.budget
    )
    worst.check_runnable(spec)
    print(worst.plan(spec), flush=True)
    out = common.out_dir(args.out, args.spec)
    with common.lock(out, f"nwmr worst {args.spec}"):
        common.on_interrupt(
            f"nothing was written to {out} (the search writes its files at the end); run it again"
        )
        res = worst.worst_case(spec, progress=not args.no_progress)
        if not args.no_plot:
            res.replay()  # the recorded run of each worst scenario, for its figure
        res.write(out, figures=not args.no_plot)
        common.on_interrupt(f"the results are in {out}; write the report with: nwmr report {out}")
        if not args.no_report:
            common.write_report(out)
    print(worst_lines(out))
    man = res.manifest
    print(
        f"\nworst-case search of {len(man['schemes'])} scheme(s) in {man['wall_s']:.1f} s "
        f"(compile {sum(man['compile_s'].values()):.1f} s); wrote {out}/"
    )
    return 0
