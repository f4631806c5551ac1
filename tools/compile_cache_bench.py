"""Measure what the persistent compilation cache saves (not run by CI).

    python tools/compile_cache_bench.py [--tune-steps 2] [--no-tune] [--no-quickstart]

Runs the README's quick start (`nwmr sweep sweeps/quickstart.toml`) twice and a tune
(`nwmr tune tunes/kanayama_pi.toml --steps N`) twice, each pair against a fresh, empty cache
folder (NWMR_COMPILE_CACHE=<temporary folder>: the user's own cache is neither read nor
written), without figures or report, and prints the compile time (as the manifest records it)
and the wall time of the first (cold) and second (warm) run, their ratio, and the machine's
load average before and after. Exits 1 if a warm run's compile time is not at least 1.5x
faster than its cold run's. Run from the repository root.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET = 1.5


def run(argv: list[str], cache: Path, out: Path) -> dict:
    env = {**os.environ, "NWMR_COMPILE_CACHE": str(cache)}
    t0 = time.perf_counter()
    done = subprocess.run(
        ["nwmr", *argv, "--out", str(out), "--no-plot", "--no-report", "--no-progress"],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    if done.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed:\n{done.stderr[-3000:]}")
    man = json.loads((out / "manifest.json").read_text())
    c = man["compile_s"]
    return {
        "compile_s": float(sum(c.values()) if isinstance(c, dict) else c),
        "wall_s": float(man["wall_s"]),
        "process_s": time.perf_counter() - t0,
        "cache": man.get("compile_cache", "(tune manifests do not record it)"),
    }


def pair(name: str, argv: list[str], tmp: Path) -> float:
    cache = tmp / f"cache-{name}"
    cold = run(argv, cache, tmp / f"{name}-1")
    warm = run(argv, cache, tmp / f"{name}-2")
    ratio = cold["compile_s"] / max(warm["compile_s"], 1e-9)
    print(f"{name}: nwmr {' '.join(argv)}")
    for what, r in (("cold", cold), ("warm", warm)):
        print(f"  {what}: compile {r['compile_s']:6.2f} s, wall {r['wall_s']:6.2f} s, process "
              f"{r['process_s']:6.2f} s")  # fmt: skip
    size = sum(f.stat().st_size for f in cache.rglob("*") if f.is_file())
    print(f"  compile time cold / warm = {ratio:.2f}x (target >= {TARGET}x)")
    print(f"  cache folder after both runs: {size / 1e6:.1f} MB")
    return ratio


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tune-steps", type=int, default=2)
    p.add_argument("--no-tune", action="store_true")
    p.add_argument("--no-quickstart", action="store_true")
    args = p.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()} before")
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.no_quickstart:
            ratios.append(pair("quickstart", ["sweep", "sweeps/quickstart.toml"], tmp))
        if not args.no_tune:
            tune = ["tune", "tunes/kanayama_pi.toml", "--steps", str(args.tune_steps)]
            ratios.append(pair("tune", tune, tmp))
    print(f"load average {os.getloadavg()} after")
    return 0 if all(r >= TARGET for r in ratios) else 1


if __name__ == "__main__":
    sys.exit(main())
