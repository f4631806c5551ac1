"""What the reproduction targets share: a recorded run of a committed config (compiled once
per static spec) and the figures of estimates, tracking errors and paths."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pandas as pd

from .. import style
from ..budget import check, recorded_bytes
from ..diverged import masked
from ..results import signals_frame
from ..specs import ConfigError
from . import config_dir

_COMPILED: dict = {}


def run_config(
    stem: str, horizon: float | None, scheme: str | None = None, gains: dict | None = None
):
    """Run `configs/<stem>.toml` recorded, optionally as another `scheme`: the config's
    `[gains]` belong to its own scheme, so another scheme runs at its default gains, or at
    `gains` (a `[gains]` table) when given. Returns (config, spec, metrics, signals frame)."""
    # deferred: jax (the reproduce targets import no jax at the top)
    import jax

    from .. import config as cfgmod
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
        # deferred: jax (the reproduce targets import no jax at the top)
        from ..config import MAX_STEPS

        if spec.n_steps > MAX_STEPS:
            raise ConfigError(
                f"--horizon {horizon:g}: {spec.n_steps} steps of {spec.dt:g} s is more than a "
                f"run can index ({MAX_STEPS})"
            )
        check(
            recorded_bytes(dataclasses.replace(cfg, spec=spec)),
            f"--horizon {horizon:g}: the recorded run of {path.name}",
            "use a shorter --horizon",
        )
    if spec not in _COMPILED:  # runs that differ only in numbers share one compilation
        _COMPILED[spec] = jax.jit(make_rollout(spec, record=True))
    print(f"  {path.name} as {spec.scheme}: {spec.n_steps} steps ...", file=sys.stderr, flush=True)
    m, sig = _COMPILED[spec](cfg.scenario)
    metrics = masked({k: float(np.asarray(v)) for k, v in m.items()})  # diverged: NaN
    return cfg, spec, metrics, signals_frame(sig)


LABELS = {
    "dv": r"$\Delta v$ [m/s]",
    "dw": r"$\Delta \omega$ [rad/s]",
    "Dv": r"$D_v$ [m/s$^2$]",
    "Dw": r"$D_\omega$ [rad/s$^2$]",
    "v": "$v$ [m/s]",
    "w": r"$\omega$ [rad/s]",
}


def estimate_figure(traj: pd.DataFrame, names, title: str):
    """One panel per signal: the truth and its estimate, and the estimation error below."""
    with style.context():
        fig, ax = style.figure(2, len(names), width=6 * len(names), height=6)
        for j, n in enumerate(names):
            a = ax[0, j]
            a.plot(traj.t, traj[f"{n}_true"], color=style.REFERENCE, lw=1.2, label="true")
            a.plot(traj.t, traj[f"{n}_hat"], "--", color=style.color(1), lw=1.1, label="estimate")
            a.set(xlabel="t [s]", ylabel=LABELS.get(n, n))
            a.legend(loc="best")
            a = ax[1, j]
            a.plot(traj.t, traj[f"{n}_hat"] - traj[f"{n}_true"], color=style.color(0), lw=1)
            a.set(xlabel="t [s]", ylabel=f"estimate - true [{LABELS.get(n, n).split('[')[-1]}")
        fig.suptitle(title)
    return fig


def errors_figure(runs: dict[str, pd.DataFrame], title: str, onset: float | None = None):
    """x_e, y_e, theta_e of each scheme (coloured by its position in `runs`), one panel each;
    a dotted line at the fault onset."""
    with style.context():
        fig, ax = style.figure(3, 1, width=8, height=7)
        for i, (col, label) in enumerate(
            (("x_e", "$x_e$ [m]"), ("y_e", "$y_e$ [m]"), ("theta_e", r"$\theta_e$ [rad]"))
        ):
            a = ax[i, 0]
            for j, (name, tr) in enumerate(runs.items()):
                a.plot(tr.t, tr[col], color=style.color(j), lw=1.5 if j == 0 else 1.0, label=name)
            if onset is not None:
                a.axvline(onset, color="k", ls=":", lw=1, label="fault onset")
            a.set(ylabel=label)
            if i:
                a.sharex(ax[0, 0])
        ax[0, 0].legend(loc="best")
        ax[-1, 0].set(xlabel="t [s]")
        fig.suptitle(title)
    return fig


def paths_figure(runs: dict[str, pd.DataFrame], title: str):
    """The paths of each scheme against the reference."""
    with style.context():
        fig, ax = style.figure(1, 1, width=7, height=5)
        a = ax[0, 0]
        first = next(iter(runs.values()))
        a.plot(first.x_ref, first.y_ref, "--", color=style.REFERENCE, lw=1.2, label="reference")
        for j, (name, tr) in enumerate(runs.items()):
            a.plot(tr.x, tr.y, color=style.color(j), lw=1.0, label=name)
        a.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title=title)
        a.legend(loc="best")
    return fig
