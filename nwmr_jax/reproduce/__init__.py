"""`nwmr reproduce NAME`: the dissertation's figures and tables from committed configs.

One module per section of the dissertation (`ch2`, `ch3_1`, `ch3_2`, `ch3_3`, `ch4`), each with
a `run(out, horizon, plot)` that writes that section's tables (CSV, beside the printed values
where the summary prints any) and figures (PNG, unless `plot` is false); `common` holds the
recorded run of a committed config and the figure helpers they share. Every file is written
atomically; arguments are checked before anything runs.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from .. import __version__, outdir
from ..shipped import config_dir
from ..specs import ConfigError, read_toml

# name -> (module:function, the configs/ stems it runs, a line for `nwmr reproduce --help`);
# a function takes (out: Path, horizon: float | None, plot: bool) and returns the paths it
# wrote (figures only when plot is true)
TARGETS: dict[str, tuple[str, tuple[str, ...], str]] = {
    "ch2": (
        "nwmr_jax.reproduce.ch2:run",
        ("ch2_fo", "ch2_fo_naive", "ch2_ifo", "ch2_eso"),
        "section 2.3, observers",
    ),
    "ch3_1": (
        "nwmr_jax.reproduce.ch3_1:run",
        ("ch3_1_case1", "ch3_1_case2"),
        "section 3.1.3, MFC-iPID vs iPID vs PID",
    ),
    "ch3_2": (
        "nwmr_jax.reproduce.ch3_2:run",
        ("ch3_2", "ch3_2_far"),
        "section 3.2.3, DOA-SMC vs B-SMC and HiGO-SMC, Tables 3.5-3.6",
    ),
    "ch3_3": (
        "nwmr_jax.reproduce.ch3_3:run",
        ("ch3_3_case1", "ch3_3_case2"),
        "section 3.3.3, FB-IFO-SMC-ESO vs SMC-ESO vs PI",
    ),
    "ch4": (
        "nwmr_jax.reproduce.ch4:run",
        ("ch4",),
        "section 4.3.2, GISMC vs ASMC and SMC-IDO, Table 4.3",
    ),
}


def check(name: str, horizon: float | None) -> None:
    if name not in TARGETS:
        raise ConfigError(f"reproduce {name!r}: unknown target; allowed: {', '.join(TARGETS)}")
    if horizon is not None and not (0 < horizon < 1e7):  # also NaN and inf
        raise ConfigError(f"--horizon {horizon!r}: out of range; allowed: (0, 1e+07) s")
    for stem in TARGETS[name][1]:
        if not (config_dir() / f"{stem}.toml").is_file():
            raise ConfigError(f"{config_dir() / stem}.toml: missing; reproduce needs it")
    if horizon is not None:
        _check_horizon(name, horizon)


def _check_horizon(name: str, horizon: float) -> None:
    """`ConfigError` for a --horizon shorter than one recorded sample of a target's config
    (it would be rounded up to that one sample and run as if it were the horizon)."""
    # deferred: jax; the CLI imports this package before it sets XLA_FLAGS
    from ..config import SimSettings

    for stem in TARGETS[name][1]:
        sim = read_toml(config_dir() / f"{stem}.toml").get("sim", {})
        dt = float(sim.get("dt", SimSettings.dt))
        sample = dt * int(sim.get("record_every", SimSettings.record_every))
        if horizon < sample * (1 - 1e-9):
            raise ConfigError(
                f"--horizon {horizon:g}: shorter than one recorded sample of {stem}.toml "
                f"(sim.dt x sim.record_every = {sample:g} s); allowed: >= {sample:g} s"
            )


def run(name: str, out: Path, horizon: float | None = None, plot: bool = True) -> list[Path]:
    """Check `name`'s arguments and configs, then run it (its figures only when `plot`);
    returns the files written.

    The folder is the reproduction's from the start (`outdir.claim`: an earlier study's
    files are removed), and `manifest.json` (target, horizon, versions and every file's
    SHA-256) is written last: a folder with that manifest holds one finished reproduction,
    which `nwmr report` checks before it shows a table.
    """
    # deferred: jax and pandas; the CLI imports this package before it sets XLA_FLAGS
    from ..results import write_json
    from ..sweep import versions
    from .printed import explain

    check(name, horizon)
    out = outdir.prepare(out)
    with outdir.Lock(out, f"nwmr reproduce {name}"):  # the CLI's already (nested)
        outdir.claim(out, "reproduce")
        module, func = TARGETS[name][0].split(":")
        written = getattr(importlib.import_module(module), func)(out, horizon, plot)
        written = written + explain(name, TARGETS[name][1], config_dir(), out)
        names = [Path(p).name for p in written]
        manifest = {
            "kind": "reproduce",
            "target": name,
            "configs": [f"{stem}.toml" for stem in TARGETS[name][1]],
            "horizon": horizon,
            "versions": versions(__version__),
            "files": outdir.checksums(out, names),
        }
        write_json(manifest, out / "manifest.json")
    return written
