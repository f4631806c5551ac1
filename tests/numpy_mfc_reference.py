"""An independent NumPy loop of chapter 3.1's MFC-iPID scheme, written from the summary and
docs/equations.md (not from the package's code):

- the offset point (3.1) of robot and reference, the law (3.5), and its time derivative by
  hand (the package takes it by jax.jvp);
- the IFO (2.37)-(2.39) in the corrected form of docs/equations.md §3;
- the ultra-local estimator as a least-squares slope: for a held input, y_k - alpha dt
  sum_{j<k} u_j = y_0 + F k dt when F is constant, so F_hat is the slope of that sequence
  over each window of T/dt + 1 samples (np.polyfit); the package codes the same estimator
  as running weighted sums;
- the iPID (3.10) with the input saturated per motor before the estimator records it.

The plant, RK4 and the fault / disturbance terms come from tests/numpy_reference.py.
"""

from __future__ import annotations

import math

import numpy as np
from numpy_reference import dc_servo_k, rk4, velocity_plant_rhs, wrap


def figure8(A, om, t):
    """x, y and their first two derivatives, theta_d, v_d, omega_d, omega_d'."""
    x, y = A * math.sin(om * t), 0.5 * A * math.sin(2 * om * t)
    dx, dy = A * om * math.cos(om * t), A * om * math.cos(2 * om * t)
    ddx, ddy = -A * om**2 * math.sin(om * t), -2 * A * om**2 * math.sin(2 * om * t)
    dddx, dddy = -A * om**3 * math.cos(om * t), -4 * A * om**3 * math.cos(2 * om * t)
    v = math.hypot(dx, dy)
    w = (dx * ddy - dy * ddx) / v**2
    # omega_d' by differentiating (x' y'' - y' x'') / (x'^2 + y'^2)
    num, den = dx * ddy - dy * ddx, dx**2 + dy**2
    dnum, dden = dx * dddy - dy * dddx, 2 * (dx * ddx + dy * ddy)
    dw = (dnum * den - num * dden) / den**2
    return dict(x=x, y=y, dx=dx, dy=dy, ddx=ddx, ddy=ddy, th=math.atan2(dy, dx), v=v, w=w, dw=dw)


def clip_with_rate(a, da, lim):
    """clip(a) and its time derivative (zero while clipped)."""
    if a > lim:
        return lim, 0.0
    if a < -lim:
        return -lim, 0.0
    return a, da


def mfc_ipid_loop(
    n_steps,
    dt,
    offset,
    m_true,
    I_true,
    faults=(),
    dists=(),
    A=2.0,
    om=0.25,
    dl=0.15,
    k31=1.5,
    k32=1.5,
    l0=(40.0, 40.0),
    tau_L=0.3,
    T_init=0.5,
    tau_f=0.02,
    comp=1.0,
    alpha=(0.289, 1.269),
    T=0.02,
    kp=(20.0, 20.0),
    ki=(100.0, 100.0),
    kd=(0.0, 0.0),
    v_max=2.0,
    w_max=2.5,
    u_max=24.0,
    h=0.30,
):
    """The closed loop on the DC-servo plant; returns per-step records."""
    k_true = dc_servo_k(m_true, I_true)
    k_nom = dc_servo_k(69.263, 4.729)
    r0 = figure8(A, om, 0.0)
    s = np.array([r0["x"] + offset[0], r0["y"] + offset[1], r0["th"] + offset[2], 0.0, 0.0])
    zeta = np.zeros(2)  # IFO state
    filt = np.zeros(2)  # IFO smoothing LPF
    integ, e_prev, primed = np.zeros(2), np.zeros(2), 0.0
    n = round(T / dt)
    ys, us = [], []  # measured (v, omega) and applied (u1, u2) per step
    F = np.zeros(2)
    names = "x y theta v omega u1 u2 x_e y_e theta_e v_c omega_c dv_hat dw_hat Fv_hat Fw_hat"
    rec = {k: [] for k in (*names.split(), "Dv_hat", "Dw_hat")}
    for m in range(n_steps):
        t = m * dt
        r = figure8(A, om, t)
        x, y, th, v, w = s
        c, sn = math.cos(th), math.sin(th)
        # tracking error (2.4)
        xe = c * (r["x"] - x) + sn * (r["y"] - y)
        ye = -sn * (r["x"] - x) + c * (r["y"] - y)
        the = wrap(r["th"] - th)
        z = np.array([xe, the])
        # IFO: gains on the observer clock t, raw estimate, smoothing, output gate
        L = (1 - math.exp(-t / tau_L)) * np.array(l0)
        L_next = (1 - math.exp(-(t + dt) / tau_L)) * np.array(l0)
        F_raw = zeta + L * z
        filt_new = filt + (1 - math.exp(-dt / tau_f)) * (F_raw - filt)
        d_hat = (1 - math.exp(-((t / T_init) ** 2))) * filt_new
        # offset points (3.1) and the law (3.5), with its derivative
        cd, sd = r["dx"] / r["v"], r["dy"] / r["v"]
        p1d = np.array([r["x"] + dl * cd, r["y"] + dl * sd])
        dp1d = np.array([r["dx"] - dl * sd * r["w"], r["dy"] + dl * cd * r["w"]])
        ddp1d = np.array(
            [
                r["ddx"] - dl * (cd * r["w"] ** 2 + sd * r["dw"]),
                r["ddy"] + dl * (cd * r["dw"] - sd * r["w"] ** 2),
            ]
        )
        p1 = np.array([x + dl * c, y + dl * sn])
        K = np.array([k31, k32])
        a, b = dp1d + K * (p1d - p1)
        v_law, w_law = c * a + sn * b, (-sn * a + c * b) / dl
        # rates: the pose moves at the drive velocities minus the estimated fault
        v_r, w_r = v - d_hat[0], w - d_hat[1]
        dp1 = np.array([v_r * c - dl * sn * w_r, v_r * sn + dl * c * w_r])
        da, db = ddp1d + K * (dp1d - dp1)
        dv_law = c * da + sn * db + w_r * (-sn * a + c * b)
        dw_law = (-sn * da + c * db - w_r * (c * a + sn * b)) / dl
        vc, dvc = clip_with_rate(v_law + comp * d_hat[0], dv_law, v_max)
        wc, dwc = clip_with_rate(w_law + comp * d_hat[1], dw_law, w_max)
        # ultra-local F: the window that ended at the previous sample
        if m - 1 >= n and (m - 1) % n == 0:
            Y, U = np.array(ys[m - 1 - n : m]), np.array(us[m - 1 - n : m - 1])
            for i in range(2):
                cum = np.concatenate([[0.0], np.cumsum(U[:, i])])
                seq = Y[:, i] - alpha[i] * dt * cum
                F[i] = np.polyfit(np.arange(n + 1) * dt, seq, 1)[0]
        # iPID (3.10)
        e = np.array([vc - v, wc - w])
        de = primed * (e - e_prev) / dt
        dd = np.array([dvc, dwc])
        u = (dd - F + np.array(kp) * e + np.array(ki) * integ + np.array(kd) * de) / np.array(alpha)
        ur = min(max(0.5 * (u[0] + u[1]), -u_max), u_max)
        ul = min(max(0.5 * (u[0] - u[1]), -u_max), u_max)
        u1, u2 = ur + ul, ur - ul
        integ, e_prev, primed = integ + e * dt, e, 1.0
        ys.append((v, w))
        us.append((u1, u2))
        # IFO update with the commanded velocities in (2.8)
        vrr, wrr = vc - F_raw[0], wc - F_raw[1]
        dxe = wrr * ye - vrr + r["v"] * math.cos(the)
        dthe = r["w"] - wrr
        zeta = zeta - dt * L * np.array([dxe, dthe]) - (L_next - L) * z
        filt = filt_new
        D = (
            F[0] + (alpha[0] - k_nom[0]) * u1 - k_nom[1] * v,
            F[1] + (alpha[1] - k_nom[2]) * u2 - k_nom[3] * w,
        )
        vals = (x, y, th, v, w, u1, u2, xe, ye, the, vc, wc, *d_hat, *F, *D)
        for key, val in zip(rec, vals, strict=True):
            rec[key].append(float(val))
        s = rk4(
            lambda st, tt, u1=u1, u2=u2, t=t: velocity_plant_rhs(
                st, tt, u1, u2, k_true, faults, dists, h, t
            ),
            t,
            s,
            dt,
        )
    return {k: np.array(v) for k, v in rec.items()}
