"""The targets of issue 19, measured (a benchmark, never a test: its numbers depend on the
machine and its load).

1. At equal simulation budget, the worst-case search finds a worse case than random sampling
   for at least 3 of the 4 schemes of sweeps/ch3_1_worst.toml.
2. A Sobol study of 4 drawn keys with base sample 1024 for 2 schemes
   (sweeps/ch3_1_sobol.toml) runs in under 2 minutes on the 2-core CPU, compilation included.

    python benchmarks/robust_targets.py [--only worst|sobol] [--out DIR]

Prints each number with the load average before and after (the machine is shared), and
writes DIR/robust_targets.json (default results/robust_targets).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min) on {os.cpu_count()} cores"


def worst(out: Path) -> dict:
    import nwmr_jax as nw

    before = load()
    t0 = time.perf_counter()
    res = nw.worst_case(ROOT / "sweeps/ch3_1_worst.toml", progress=False)
    wall = time.perf_counter() - t0
    after = load()
    res.write(out / "ch3_1_worst", figures=False)
    t = res.table
    wins = int(t.search_wins.sum())
    print(f"\nworst-case search, sweeps/ch3_1_worst.toml ({before} before, {after} after):")
    for r in t.itertuples():
        print(
            f"  {r.scheme:<13} worst margin {r.worst:+.5f} m (pos_max {r.value:.5f} m), random "
            f"{r.random_worst:+.5f} m, initial batch {r.initial_worst:+.5f} m; search worse by "
            f"{r.worse_than_random_by:.5f} m in {r.evaluations} runs ({r.found_by})"
        )
    verdict = "met" if wins >= 3 else "NOT met"
    print(
        f"  search worse than random for {wins} of {len(t)} schemes: target (>= 3 of 4) {verdict}"
        f"; {wall:.1f} s"
    )
    return {"wins": wins, "schemes": len(t), "wall_s": wall, "load_before": before,
            "load_after": after, "table": t.to_dict("records")}  # fmt: skip


def sobol(out: Path) -> dict:
    import nwmr_jax as nw

    before = load()
    t0 = time.perf_counter()
    res = nw.sobol(ROOT / "sweeps/ch3_1_sobol.toml", progress=False)
    wall = time.perf_counter() - t0
    after = load()
    res.write(out / "ch3_1_sobol")
    man = res.manifest
    print(f"\nSobol study, sweeps/ch3_1_sobol.toml ({before} before, {after} after):")
    print(
        f"  {man['sobol']['runs_per_scheme']} runs x {len(man['schemes'])} schemes x "
        f"{man['n_steps']} steps in {wall:.1f} s (compile {sum(man['compile_s'].values()):.1f} "
        f"s, run {man['run_s']:.1f} s): target (< 120 s) {'met' if wall < 120 else 'NOT met'}"
    )
    d = res.indices
    for (s, m), g in d.groupby(["scheme", "metric"], sort=False):
        g = g.sort_values("ST", ascending=False)
        print(
            f"  {s} {m}: "
            + "; ".join(
                f"{r.key} ST {r.ST:.3f}+-{r.ST_conf:.3f} S1 {r.S1:.3f}+-{r.S1_conf:.3f}"
                for r in g.itertuples()
            )
        )
    return {
        "wall_s": wall,
        "compile_s": man["compile_s"],
        "run_s": man["run_s"],
        "load_before": before,
        "load_after": after,
        "indices": d.to_dict("records"),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", choices=("worst", "sobol"))
    p.add_argument("--out", default="results/robust_targets")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from nwmr_jax.cli.common import set_cpu_devices

    set_cpu_devices()  # one XLA device per core, as `nwmr` does
    import matplotlib

    matplotlib.use("Agg")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    found = {}
    if args.only in (None, "worst"):
        found["worst"] = worst(out)
    if args.only in (None, "sobol"):
        found["sobol"] = sobol(out)
    (out / "robust_targets.json").write_text(json.dumps(found, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
