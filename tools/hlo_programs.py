"""The optimized HLO of every registered scheme's sweep program, one file per scheme.

For each scheme, the metrics-only batch exactly as `nwmr sweep` compiles it (`sweep._Runner`:
`batch.compile_batch` of the sweep spec's config, its drawn keys and the local mesh), on a
sweep whose base is `nwmr bench`'s scenario (`bench.bench_table`: figure-eight, a velocity
fault and a disturbance acting from t = 0) with draws of the fault magnitude
(`faults.0.w_a`) and the initial offset (`initial.dx`, `initial.dy`), float32, a small batch.
Writes `<out>/<scheme>.hlo`: `compiled.as_text()` with the run-specific noise removed
(`metadata={...}` attributes, the source-location tables, the module's name), and
`<out>/costs.json`: XLA's cost analysis (flops, bytes accessed, transcendentals) and the
count of every HLO opcode.

Run it in two checkouts and diff the folders, to show that a change leaves the compiled
programs as they were (or how they changed):

    PYTHONPATH=/path/to/old python tools/hlo_programs.py --out /tmp/hlo_old
    python tools/hlo_programs.py --out /tmp/hlo_new
    python tools/hlo_programs.py --compare /tmp/hlo_old /tmp/hlo_new

It imports `nwmr_jax` from the PYTHONPATH (the checkout to measure). `--plots` names the
metrics of the sweep's [plots] table (what decides which metric groups are compiled).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import tempfile
from pathlib import Path

DRAWS = (
    {"key": "faults.0.w_a", "dist": "uniform", "low": 0.0, "high": 0.5},
    {"key": "initial.dx", "dist": "uniform", "low": -0.3, "high": 0.3},
    {"key": "initial.dy", "dist": "uniform", "low": -0.2, "high": 0.2},
)

_METADATA = re.compile(r',?\s*metadata=\{(?:[^{}"]|"(?:[^"\\]|\\.)*")*\}')
_MODULE = re.compile(r"^HloModule [^,\s]+", re.M)


_TABLES = ("FileNames", "FunctionNames", "FileLocations", "StackFrames")


def clean(text: str) -> str:
    """The HLO text without metadata attributes, the source-location tables (file names,
    functions, lines, stack frames) and the module's name."""
    out, skipping = [], False
    for line in _METADATA.sub("", text).splitlines():
        if line.strip() in _TABLES:
            skipping = True
        elif skipping and line.startswith(("%", "ENTRY")):
            skipping = False
        if not skipping:
            out.append(line)
    return _MODULE.sub("HloModule m", "\n".join(out) + "\n")


def opcodes(text: str) -> dict[str, int]:
    """How many instructions of each opcode the text holds."""
    counts = collections.Counter()
    for line in text.splitlines():
        line = line.strip()
        if line.startswith(("%", "ROOT")) and "=" in line:
            m = re.search(r"\s([a-z][a-z0-9-]*)\(", line.split("=", 1)[1])
            if m:
                counts[m.group(1)] += 1
    return dict(sorted(counts.items()))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v) if v == v and abs(v) != float("inf") else ("inf" if v > 0 else "-inf")
    return str(v)


def toml_text(table: dict) -> str:
    """A TOML file of `table` (scalars, tables of scalars, arrays of tables of scalars)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, (dict, list))]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{a} = {_toml_value(b)}" for a, b in v.items()]
        elif isinstance(v, list):
            for w in v:
                lines += ["", f"[[{k}]]"] + [f"{a} = {_toml_value(b)}" for a, b in w.items()]
    return "\n".join(lines) + "\n"


def compiled_sweep(scheme: str, draws: int, steps: int, plots, sensors, tmp: Path):
    """The compiled sweep program of `scheme` (what `nwmr sweep` runs per chunk)."""
    from nwmr_jax import bench, sweep, sweep_spec

    base = tmp / f"{scheme}.toml"
    table = bench.bench_table(scheme, steps)
    if sensors:
        table["sensors"] = dict(sensors)
    base.write_text(toml_text(table))
    table = {
        "base": base.name,
        "schemes": [scheme],
        "n_draws": draws,
        "bootstrap": 0,
        "draw": [dict(d) for d in DRAWS],
    }
    if plots:
        table["plots"] = {"metrics": list(plots)}
    spec = sweep_spec.spec_from_table(table, f"<hlo {scheme}>", tmp)
    runner = sweep._Runner(spec, None)
    runner.frame(0)
    return runner.compiled[scheme]


def write(out: Path, schemes, draws: int, steps: int, plots, sensors) -> None:
    import jax

    from nwmr_jax.schemes import SCHEMES

    out.mkdir(parents=True, exist_ok=True)
    costs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in schemes or list(SCHEMES):
            c = compiled_sweep(name, draws, steps, plots, sensors, Path(tmp))
            text = clean(c.as_text())
            (out / f"{name}.hlo").write_text(text)
            ca = c.cost_analysis()
            ca = ca[0] if isinstance(ca, list) else ca
            costs[name] = {
                "flops": ca.get("flops"),
                "bytes accessed": ca.get("bytes accessed"),
                "transcendentals": ca.get("transcendentals"),
                "opcodes": opcodes(text),
            }
            flops, nbytes = ca.get("flops"), ca.get("bytes accessed")
            print(f"{name:<20} flops {flops:>10.0f}  bytes {nbytes:>10.0f}")
    info = {"jax": jax.__version__, "devices": jax.local_device_count(), "draws": draws,
            "steps": steps, "plots": list(plots or ()), "sensors": sensors}  # fmt: skip
    (out / "costs.json").write_text(json.dumps({"info": info, "costs": costs}, indent=1) + "\n")


def compare(old: Path, new: Path) -> int:
    """One line per scheme: identical, permuted (equal opcode counts and costs) or changed."""
    a = json.loads((old / "costs.json").read_text())["costs"]
    b = json.loads((new / "costs.json").read_text())["costs"]
    changed = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name:<20} only in {'new' if name in b else 'old'}")
            continue
        same = (old / f"{name}.hlo").read_text() == (new / f"{name}.hlo").read_text()
        ca, cb = a[name], b[name]
        keys = ("flops", "bytes accessed", "transcendentals")
        if same:
            verdict = "identical"
        elif ca["opcodes"] == cb["opcodes"] and all(ca[k] == cb[k] for k in keys):
            verdict = "permuted (text differs; equal opcode counts, flops, bytes)"
        else:
            verdict = "changed"
            changed += 1
        d = "  ".join(
            f"{k.split()[0]} {ca[k]:.0f} -> {cb[k]:.0f} ({100 * (cb[k] / ca[k] - 1):+.1f} %)"
            for k in keys
            if ca[k]
        )
        print(f"{name:<20} {verdict}" + ("" if same else f"\n{'':<20} {d}"))
    return 1 if changed else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="folder for <scheme>.hlo and costs.json")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("OLD", "NEW"))
    ap.add_argument("--schemes", nargs="*", help="default: every registered scheme")
    ap.add_argument("--draws", type=int, default=16, help="draws of the batch (default 16)")
    ap.add_argument("--steps", type=int, default=50, help="control steps (default 50)")
    ap.add_argument("--devices", type=int, default=2, help="host CPU devices (default 2)")
    ap.add_argument("--plots", nargs="*", help="the sweep's [plots] metrics (default: none)")
    ap.add_argument(
        "--sensors",
        nargs="*",
        metavar="KEY=VALUE",
        default=[],
        help="a [sensors] table for the base scenario (e.g. std_x=0.002 ticks=512 delay_max=2)",
    )
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if args.out is None:
        ap.error("--out or --compare")
    flag = f"--xla_force_host_platform_device_count={args.devices}"
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    sensors = {k: (int if k == "delay_max" else float)(v) for k, v in
               (kv.split("=", 1) for kv in args.sensors)}  # fmt: skip
    write(args.out, args.schemes, args.draws, args.steps, args.plots, sensors)
    return 0


if __name__ == "__main__":
    sys.exit(main())
