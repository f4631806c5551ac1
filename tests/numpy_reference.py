"""An independent NumPy implementation of the foundation's equations, written from the
dissertation summary and docs/equations.md (not from the package's code).

Used by the tests as the reference the JAX closed loop must match step by step.
"""

from __future__ import annotations

import math

import numpy as np


def wrap(a):
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if w <= -math.pi else w


def reference(kind, prm, t):
    """(x, y, theta, v, w) of the reference at t, from the path's derivatives."""
    if kind == "circle":
        R, om, x0, y0 = prm["radius"], prm["omega"], prm["x0"], prm["y0"]
        x, y = x0 + R * math.sin(om * t), y0 - R * math.cos(om * t)
        dx, dy = R * om * math.cos(om * t), R * om * math.sin(om * t)
        ddx, ddy = -R * om**2 * math.sin(om * t), R * om**2 * math.cos(om * t)
    elif kind == "figure8":
        A, om, x0, y0 = prm["amplitude"], prm["omega"], prm["x0"], prm["y0"]
        x, y = x0 + A * math.sin(om * t), y0 + 0.5 * A * math.sin(2 * om * t)
        dx, dy = A * om * math.cos(om * t), A * om * math.cos(2 * om * t)
        ddx, ddy = -A * om**2 * math.sin(om * t), -2 * A * om**2 * math.sin(2 * om * t)
    else:
        raise ValueError(kind)
    v = math.hypot(dx, dy)
    return x, y, math.atan2(dy, dx), v, (dx * ddy - dy * ddx) / v**2


def dc_servo_k(m, I, r=0.10, h=0.30, N=20.0, ka=0.05, kb=0.05, Ra=0.5):
    """Notes 2b: k1..k4 of (2.26) from the DC-servo model."""
    return (
        N * ka / (Ra * r * m),
        -2 * N**2 * ka * kb / (Ra * r**2 * m),
        h * N * ka / (Ra * r * I),
        -2 * h**2 * N**2 * ka * kb / (Ra * r**2 * I),
    )


def on(window, ts):
    """Windows switch at control instants: on for the period starting at ts."""
    return window.get("t_on", 0.0) <= ts < window.get("t_off", math.inf)


def fault_terms(faults, t, v, w, h, ts):
    """Summed velocity deviations (2.7)+(4.1) at t, switches sampled at ts."""
    dv = dw = 0.0
    for f in faults:
        if on(f, ts):
            g = lambda k, d=0.0, f=f: f.get(k, d)  # noqa: E731
            wr, wl = g("mu_R") * (v + h * w), g("mu_L") * (v - h * w)
            dv += (g("v_a") + g("v_b") * math.sin(g("v_freq") * t + g("v_phase"))) * v
            dv += g("v_c") + 0.5 * (wr + wl)
            dw += (g("w_a") + g("w_b") * math.sin(g("w_freq") * t + g("w_phase"))) * w
            dw += g("w_c") + (wr - wl) / (2 * h)
    return dv, dw


def input_fault(faults, u1, u2, ts):
    """The composed input map (2.27)."""
    for f in faults:
        if on(f, ts):
            u1 = f.get("alpha_1", 1.0) * u1 + f.get("du_1", 0.0)
            u2 = f.get("alpha_2", 1.0) * u2 + f.get("du_2", 0.0)
    return u1, u2


def disturbance(dists, t, ts):
    d_v = d_w = 0.0
    for d in dists:
        if on(d, ts):
            d_v += d.get("v_amp", 0.0) * math.sin(d.get("v_freq", 0.0) * t + d.get("v_phase", 0.0))
            d_v += d.get("v_bias", 0.0)
            d_w += d.get("w_amp", 0.0) * math.sin(d.get("w_freq", 0.0) * t + d.get("w_phase", 0.0))
            d_w += d.get("w_bias", 0.0)
    return d_v, d_w


def velocity_plant_rhs(s, t, u1, u2, k, faults, dists, h, ts):
    """(2.3) with realised velocities v - dv, w - dw, and (2.30) with faulty inputs; the
    fault and disturbance windows switch at the control instant ts."""
    x, y, th, v, w = s
    dv, dw = fault_terms(faults, t, v, w, h, ts)
    u1f, u2f = input_fault(faults, u1, u2, ts)
    d_v, d_w = disturbance(dists, t, ts)
    return np.array(
        [
            (v - dv) * math.cos(th),
            (v - dv) * math.sin(th),
            w - dw,
            k[0] * u1f + k[1] * v + d_v,
            k[2] * u2f + k[3] * w + d_w,
        ]
    )


def rk4(f, t, s, dt):
    k1 = f(s, t)
    k2 = f(s + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = f(s + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = f(s + dt * k3, t + dt)
    return s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def kanayama_pi_loop(
    kind,
    ref_prm,
    n_steps,
    dt,
    x0_offset,
    gains,
    m_true,
    I_true,
    faults=(),
    dists=(),
    v_max=2.0,
    w_max=2.5,
    u_max=24.0,
    h=0.30,
):
    """Kanayama (2.6) + PI inner loop on the DC-servo plant; returns per-step records."""
    kx, ky, kth, kpv, kiv, kpw, kiw = gains
    k_true = dc_servo_k(m_true, I_true)
    xr, yr, thr, _, _ = reference(kind, ref_prm, 0.0)
    s = np.array([xr + x0_offset[0], yr + x0_offset[1], thr + x0_offset[2], 0.0, 0.0])
    iv = iw = 0.0
    rec = {
        k: []
        for k in (
            "x",
            "y",
            "theta",
            "v",
            "omega",
            "u1",
            "u2",
            "x_e",
            "y_e",
            "theta_e",
            "v_c",
            "omega_c",
        )
    }
    for n in range(n_steps):
        t = n * dt
        xd, yd, thd, vd, wd = reference(kind, ref_prm, t)
        x, y, th, v, w = s
        c, sn = math.cos(th), math.sin(th)
        xe, ye = c * (xd - x) + sn * (yd - y), -sn * (xd - x) + c * (yd - y)
        the = wrap(thd - th)
        vc = min(max(vd * math.cos(the) + kx * xe, -v_max), v_max)
        wc = min(max(wd + ky * vd * ye + kth * math.sin(the), -w_max), w_max)
        ev, ew = vc - v, wc - w
        u1, u2 = kpv * ev + kiv * iv, kpw * ew + kiw * iw
        iv, iw = iv + ev * dt, iw + ew * dt
        ur = min(max(0.5 * (u1 + u2), -u_max), u_max)
        ul = min(max(0.5 * (u1 - u2), -u_max), u_max)
        u1, u2 = ur + ul, ur - ul
        for key, val in zip(rec, (x, y, th, v, w, u1, u2, xe, ye, the, vc, wc), strict=True):
            rec[key].append(val)
        s = rk4(
            lambda st, tt, u1=u1, u2=u2, t=t: velocity_plant_rhs(
                st, tt, u1, u2, k_true, faults, dists, h, t
            ),
            t,
            s,
            dt,
        )
    return {k: np.array(v) for k, v in rec.items()}


def error_metrics(e, dt: float, horizon: float, settled) -> dict[str, float]:
    """Notes 14's metrics of one error signal sampled at t_k = k dt (left Riemann sums):
    iae, ise, mae, mse, rmse, and max |e| over the samples where `settled`."""
    e = np.abs(np.asarray(e, dtype=float))
    ise, iae = float(np.sum(e**2) * dt), float(np.sum(e) * dt)
    return {
        "ise": ise,
        "iae": iae,
        "mse": ise / horizon,
        "mae": iae / horizon,
        "rmse": math.sqrt(ise / horizon),
        "max": float(np.max(e[np.asarray(settled)])),
    }
