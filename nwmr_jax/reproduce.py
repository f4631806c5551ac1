"""`nwmr reproduce NAME`: the dissertation's figures and tables from committed configs.

`ch2`: section 2.3. Runs `configs/ch2_fo.toml` (FO, zeta(0) = -p(z(0))), `ch2_fo_naive.toml`
(FO, zeta(0) = 0), `ch2_ifo.toml` (IFO compensating (3.71)) on chapter 3.1's fault, and
`ch2_eso.toml` (ESO in the SMC inner loop under (3.78)), then writes

- `fig2_3_fo.png`, `fig2_4_ifo.png`: Delta_v, Delta_omega and their FO / IFO estimates;
- `fig2_5_eso_disturbance.png`, `fig2_6_eso_velocity.png`: D and v, omega with the ESO's;
- `ch2_observers.csv`: per observer and estimated signal, the peak error in the first second,
  the RMS error after `metrics.est_settle` and, for faults, the detection delay.

Every file is written atomically; arguments are checked before anything runs.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

CH2_RUNS = (  # label, config, the estimates of that observer
    ("FO", "ch2_fo", ("dv", "dw")),
    ("FO naive init", "ch2_fo_naive", ("dv", "dw")),
    ("IFO", "ch2_ifo", ("dv", "dw")),
    ("ESO", "ch2_eso", ("v", "w", "Dv", "Dw")),
)
# name -> (module:function, the configs/ stems it runs, a line for `nwmr reproduce --help`);
# a function takes (out: Path, horizon: float | None) and returns the paths it wrote
TARGETS: dict[str, tuple[str, tuple[str, ...], str]] = {
    "ch2": ("nwmr_jax.reproduce:ch2", tuple(s for _, s, _ in CH2_RUNS), "section 2.3, observers"),
    "ch3_1": (
        "nwmr_jax.reproduce_ch3_1:run",
        ("ch3_1_case1", "ch3_1_case2"),
        "section 3.1.3, MFC-iPID vs iPID vs PID",
    ),
    "ch3_2": (
        "nwmr_jax.reproduce_ch3_2:run",
        ("ch3_2", "ch3_2_far"),
        "section 3.2.3, DOA-SMC vs B-SMC and HiGO-SMC, Tables 3.5-3.6",
    ),
    "ch3_3": (
        "nwmr_jax.reproduce_ch3_3:run",
        ("ch3_3_case1", "ch3_3_case2"),
        "section 3.3.3, FB-IFO-SMC-ESO vs SMC-ESO vs PI",
    ),
    "ch4": (
        "nwmr_jax.reproduce_ch4:run",
        ("ch4",),
        "section 4.3.2, GISMC vs ASMC and SMC-IDO, Table 4.3",
    ),
}


def config_dir() -> Path:
    """The committed configs/: beside the package in a clone or an editable install, else
    where `pip install .` puts them (`<prefix>/share/nwmr_jax/configs`)."""
    beside = Path(__file__).resolve().parent.parent / "configs"
    if beside.is_dir():
        return beside
    return Path(sys.prefix) / "share" / "nwmr_jax" / "configs"


def check(name: str, horizon: float | None) -> None:
    from .config import ConfigError  # not at import: the CLI reads TARGETS before jax loads

    if name not in TARGETS:
        raise ConfigError(f"reproduce {name!r}: unknown target; allowed: {', '.join(TARGETS)}")
    if horizon is not None and not horizon > 0:
        raise ConfigError(f"--horizon {horizon!r}: must be > 0")
    for stem in TARGETS[name][1]:
        if not (config_dir() / f"{stem}.toml").is_file():
            raise ConfigError(f"{config_dir() / stem}.toml: missing; reproduce needs it")


def run(name: str, out: Path, horizon: float | None = None) -> list[Path]:
    """Check `name`'s arguments and configs, then run it; returns the files written."""
    import importlib

    from .reproduce_printed import explain

    check(name, horizon)
    module, func = TARGETS[name][0].split(":")
    written = getattr(importlib.import_module(module), func)(out, horizon)
    return written + explain(name, TARGETS[name][1], config_dir(), Path(out))


_COMPILED: dict = {}


def _run(stem: str, horizon: float | None, scheme: str | None = None, gains: dict | None = None):
    """Run `configs/<stem>.toml` recorded, optionally as another `scheme`: the config's
    `[gains]` belong to its own scheme, so another scheme runs at its default gains, or at
    `gains` (a `[gains]` table) when given. Returns (config, spec, metrics, signals frame)."""
    import jax

    from . import config as cfgmod
    from .results import signals_frame
    from .sim import make_rollout

    path = config_dir() / f"{stem}.toml"
    if scheme is None and gains is None:
        cfg = cfgmod.load(path)
    else:
        table = dict(cfgmod.read_toml(path))
        if scheme is not None and table.get("scheme") != scheme:
            table["scheme"] = scheme
            table.pop("gains", None)
        if gains is not None:
            table["gains"] = gains
        cfg = cfgmod.from_table(table, f"{path} (as {table.get('scheme')})")
    spec = cfg.spec
    if horizon is not None:
        n = max(1, round(horizon / spec.dt))
        n -= n % spec.record_every
        spec = dataclasses.replace(spec, n_steps=max(n, spec.record_every))
    if spec not in _COMPILED:  # runs that differ only in numbers share one compilation
        _COMPILED[spec] = jax.jit(make_rollout(spec, record=True))
    print(f"  {path.name} as {spec.scheme}: {spec.n_steps} steps ...", file=sys.stderr, flush=True)
    m, sig = _COMPILED[spec](cfg.scenario)
    metrics = {k: float(np.asarray(v)) for k, v in m.items()}
    return cfg, spec, metrics, signals_frame(sig)


def ch2(out: Path, horizon: float | None = None) -> list[Path]:
    """Run the four chapter-2 configs and write the figures and `ch2_observers.csv`."""
    from . import metrics as met
    from .results import write_csv

    check("ch2", horizon)
    rows, runs = [], {}
    for label, stem, names in CH2_RUNS:
        cfg, spec, metrics, traj = _run(stem, horizon)
        runs[label] = traj
        for n in names:
            row = {
                "observer": label,
                "config": f"configs/{stem}.toml",
                "scheme": spec.scheme,
                "signal": n,
                "peak_error_first_s": metrics[f"{n}_est_peak"],
                "rms_error_after_settle": metrics[f"{n}_est_rms"],
                "t_settle_s": cfg.scenario.metrics.est_settle,
            }
            if n in met.FAULT_ESTIMATES:
                row["detection_delay_s"] = metrics[f"{n}_delay"]
                row["detect_threshold"] = cfg.scenario.metrics.detect_threshold
            rows.append(row)
    written = [
        estimate_figure(
            runs["FO"], ("dv", "dw"), out / "fig2_3_fo.png", "Fig. 2.3: fault estimation, FO"
        ),
        estimate_figure(
            runs["IFO"], ("dv", "dw"), out / "fig2_4_ifo.png", "Fig. 2.4: fault estimation, IFO"
        ),
        estimate_figure(
            runs["ESO"],
            ("Dv", "Dw"),
            out / "fig2_5_eso_disturbance.png",
            "Fig. 2.5: disturbances from the ESO, (3.78)",
        ),
        estimate_figure(
            runs["ESO"], ("v", "w"), out / "fig2_6_eso_velocity.png", "Fig. 2.6: ESO velocities"
        ),
    ]
    written.append(write_csv(pd.DataFrame(rows), out / "ch2_observers.csv"))
    return written


LABELS = {
    "dv": r"$\Delta v$ [m/s]",
    "dw": r"$\Delta \omega$ [rad/s]",
    "Dv": r"$D_v$ [m/s$^2$]",
    "Dw": r"$D_\omega$ [rad/s$^2$]",
    "v": "$v$ [m/s]",
    "w": r"$\omega$ [rad/s]",
}


def estimate_figure(traj: pd.DataFrame, names, path: Path, title: str) -> Path:
    """One panel per signal: the truth and its estimate, and the estimation error below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .results import atomic_write

    fig, ax = plt.subplots(2, len(names), figsize=(6 * len(names), 6), constrained_layout=True)
    for j, n in enumerate(names):
        a = ax[0, j]
        a.plot(traj.t, traj[f"{n}_true"], "k", lw=1.2, label="true")
        a.plot(traj.t, traj[f"{n}_hat"], "C3--", lw=1.1, label="estimate")
        a.set(xlabel="t [s]", ylabel=LABELS.get(n, n))
        a.legend(loc="best")
        a.grid(alpha=0.3)
        a = ax[1, j]
        a.plot(traj.t, traj[f"{n}_hat"] - traj[f"{n}_true"], "C0", lw=1)
        a.set(xlabel="t [s]", ylabel="estimate - true")
        a.grid(alpha=0.3)
    fig.suptitle(title)
    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return out


def save_figure(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from .results import atomic_write

    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return out


def errors_figure(
    runs: dict[str, pd.DataFrame], path: Path, title: str, onset: float | None = None
) -> Path:
    """x_e, y_e, theta_e of each scheme, one panel each; a dotted line at the fault onset."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for i, (col, label) in enumerate(
        (("x_e", "$x_e$ [m]"), ("y_e", "$y_e$ [m]"), ("theta_e", r"$\theta_e$ [rad]"))
    ):
        for j, (name, tr) in enumerate(runs.items()):
            ax[i].plot(tr.t, tr[col], f"C{j}", lw=1.5 if j == 0 else 1.0, label=name)
        if onset is not None:
            ax[i].axvline(onset, color="k", ls=":", lw=1)
        ax[i].set(ylabel=label)
        ax[i].grid(alpha=0.3)
    ax[0].legend(loc="best")
    ax[-1].set(xlabel="t [s]")
    fig.suptitle(title)
    return save_figure(fig, path)


def paths_figure(runs: dict[str, pd.DataFrame], path: Path, title: str) -> Path:
    """The paths of each scheme against the reference."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    first = next(iter(runs.values()))
    ax.plot(first.x_ref, first.y_ref, "k--", lw=1.2, label="reference")
    for j, (name, tr) in enumerate(runs.items()):
        ax.plot(tr.x, tr.y, f"C{j}", lw=1.0, label=name)
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title=title)
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)
