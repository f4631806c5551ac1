"""What the reproduction targets share: a recorded run of a committed config (compiled once
per static spec) and the figures of estimates, tracking errors and paths."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from ..results import save_figure
from . import config_dir

_COMPILED: dict = {}


def run_config(
    stem: str, horizon: float | None, scheme: str | None = None, gains: dict | None = None
):
    """Run `configs/<stem>.toml` recorded, optionally as another `scheme`: the config's
    `[gains]` belong to its own scheme, so another scheme runs at its default gains, or at
    `gains` (a `[gains]` table) when given. Returns (config, spec, metrics, signals frame)."""
    import jax

    from .. import config as cfgmod
    from ..results import signals_frame
    from ..sim import make_rollout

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
    return save_figure(fig, path)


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
