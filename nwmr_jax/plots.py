"""Matplotlib figures; imported only by the CLI, never by the jitted core."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from .results import atomic_write  # noqa: E402


def run_figure(traj: pd.DataFrame, path: str | Path, title: str = "") -> Path:
    """Path vs reference, tracking errors and inputs of one run."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    a = ax[0, 0]
    a.plot(traj.x_ref, traj.y_ref, "k--", lw=1, label="reference")
    a.plot(traj.x, traj.y, "C3", lw=1.2, label="robot")
    a.plot(traj.x.iloc[0], traj.y.iloc[0], "C3o", ms=4)
    a.set(xlabel="x [m]", ylabel="y [m]", title="path")
    a.axis("equal")
    a.legend(loc="best")
    a = ax[0, 1]
    a.plot(traj.t, traj.x_e, label="$x_e$ [m]")
    a.plot(traj.t, traj.y_e, label="$y_e$ [m]")
    a.plot(traj.t, traj.theta_e, label=r"$\theta_e$ [rad]")
    a.set(xlabel="t [s]", title="tracking errors (2.4)")
    a.legend(loc="best")
    a.grid(alpha=0.3)
    a = ax[1, 0]
    a.plot(traj.t, traj.v_c, "C0--", lw=1, label="$v_c$")
    a.plot(traj.t, traj.v, "C0", label="$v$ [m/s]")
    a.plot(traj.t, traj.omega_c, "C1--", lw=1, label=r"$\omega_c$")
    a.plot(traj.t, traj.omega, "C1", label=r"$\omega$ [rad/s]")
    a.set(xlabel="t [s]", title="velocities")
    a.legend(loc="best")
    a.grid(alpha=0.3)
    a = ax[1, 1]
    a.plot(traj.t, traj.u1, label="$u_1$")
    a.plot(traj.t, traj.u2, label="$u_2$")
    a.set(xlabel="t [s]", title="inputs (after saturation)")
    a.legend(loc="best")
    a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return out
