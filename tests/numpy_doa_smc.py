"""An independent NumPy implementation of chapter 3.2's closed loops (DOA-SMC, HiGO-SMC,
B-SMC) on the torque plant, written from the summary's (3.15), (3.16), (3.25), (2.35) and the
implementation docs/equations.md §2(c), 3, 5 and 7 (not from the package's code). The kinematic
law's time derivative is written out by hand here (the package gets it from jax.jvp).

Used by tests/test_doa_smc.py as the reference the JAX closed loop must match step by step.
"""

from __future__ import annotations

import math

import numpy as np
from numpy_reference import disturbance, fault_terms, input_fault, rk4, wrap


def figure8(prm, t):
    """Pose, v_d, omega_d and their derivatives of the figure-eight at t."""
    A, om = prm["amplitude"], prm["omega"]
    x, y = A * math.sin(om * t), 0.5 * A * math.sin(2 * om * t)
    dx, dy = A * om * math.cos(om * t), A * om * math.cos(2 * om * t)
    ddx, ddy = -A * om**2 * math.sin(om * t), -2 * A * om**2 * math.sin(2 * om * t)
    dddx, dddy = -A * om**3 * math.cos(om * t), -4 * A * om**3 * math.cos(2 * om * t)
    v = math.hypot(dx, dy)
    cross, dot = dx * ddy - dy * ddx, dx * ddx + dy * ddy
    w = cross / v**2
    dv = dot / v
    dw = (dx * dddy - dy * dddx) / v**2 - 2 * cross * dot / v**4
    return x, y, math.atan2(dy, dx), v, w, dv, dw


def clip(a, lim):
    return min(max(a, -lim), lim)


def torque_rhs(s, t, tau, mdl, faults, dists, ts):
    """Axle-centre kinematics with realised velocities, and the Fierro-Lewis reduced dynamics
    M_bar theta' + V_bar theta = B_bar tau_f + M_bar D (docs/equations.md §2(c))."""
    x, y, th, v, w = s
    dv, dw = fault_terms(faults, t, v, w, mdl["h"], ts)
    tr, tl = input_fault(faults, tau[0], tau[1], ts)
    d_v, d_w = disturbance(dists, t, ts)
    m, inertia, r, h, d = (mdl[k] for k in ("m", "I", "r", "h", "d"))
    j = inertia + m * d**2
    return np.array(
        [
            (v - dv) * math.cos(th),
            (v - dv) * math.sin(th),
            w - dw,
            ((tr + tl) / r + m * d * w * w) / m + d_v,
            (h * (tr - tl) / r - m * d * v * w) / j + d_w,
        ]
    )


def b_tau(mdl, tr, tl):
    """B tau of (3.15) for model `mdl`."""
    m, j = mdl["m"], mdl["I"] + mdl["m"] * mdl["d"] ** 2
    return (tr + tl) / (m * mdl["r"]), mdl["h"] * (tr - tl) / (j * mdl["r"])


def b_inverse(mdl, a_v, a_w):
    m, j = mdl["m"], mdl["I"] + mdl["m"] * mdl["d"] ** 2
    total, diff = m * mdl["r"] * a_v, j * mdl["r"] * a_w / mdl["h"]
    return 0.5 * (total + diff), 0.5 * (total - diff)


KIN = dict(kx=2.0, ky=10.0, kth=4.0)
HIGO = dict(a1=3.0, a2=3.0, a3=1.0, eps=0.01, v_max=2.5, w_max=3.0, d_max=20.0)
FO = dict(l1=20.0, l2=20.0)
ASMC = dict(
    lam=5.0, gamma=5.0, xi=0.05, e_lam=1.0, sigma=0.1, lam_min=0.1, lam_max=30.0, phi=0.05, dz=0.005
)
BSMC = dict(lam=5.0, k_v=5.0, k_w=5.0, phi=0.05)
NAMES = (
    "x y theta v omega u1 u2 v_c omega_c x_e y_e theta_e v_hat w_hat Dv_hat Dw_hat "
    "dv_hat dw_hat dv_true dw_true Dv_true Dw_true"
).split()


def closed_loop(
    scheme,
    ref_prm,
    n_steps,
    dt,
    offset,
    nominal,
    true,
    faults=(),
    dists=(),
    v_max=2.0,
    w_max=2.5,
):
    """`scheme` in ("doa_smc", "higo_smc", "b_smc") with default gains; per-step records."""
    observers = scheme != "b_smc"
    with_fo = scheme == "doa_smc"
    xr, yr, thr, *_ = figure8(ref_prm, 0.0)
    s = np.array([xr + offset[0], yr + offset[1], thr + offset[2], 0.0, 0.0])
    xh, yh, thh, vh, wh, Dvh, Dwh = s[0], s[1], s[2], 0.0, 0.0, 0.0, 0.0
    lam_hat = [ASMC["lam_min"], ASMC["lam_min"]]
    k1, k2, k3 = (HIGO[k] / HIGO["eps"] ** p for k, p in (("a1", 1), ("a2", 2), ("a3", 3)))
    rec = {k: [] for k in NAMES}
    zeta = None
    for n in range(n_steps):
        t = n * dt
        xd, yd, thd, vd, wd, dvd, dwd = figure8(ref_prm, t)
        x, y, th, v, w = s
        c, sn = math.cos(th), math.sin(th)
        xe, ye = c * (xd - x) + sn * (yd - y), -sn * (xd - x) + c * (yd - y)
        the = wrap(thd - th)
        if zeta is None:  # zeta(0) = -p(z(0)): F_hat(0) = 0
            zeta = [-FO["l1"] * xe, -FO["l2"] * the]
        if observers:
            v_e, w_e = clip(vh, HIGO["v_max"]), clip(wh, HIGO["w_max"])
            Dv, Dw = clip(Dvh, HIGO["d_max"]), clip(Dwh, HIGO["d_max"])
        else:
            v_e, w_e, Dv, Dw = v, w, 0.0, 0.0
        fv = zeta[0] + FO["l1"] * xe if with_fo else 0.0
        fw = zeta[1] + FO["l2"] * the if with_fo else 0.0
        v0 = vd * math.cos(the) + KIN["kx"] * xe + fv
        w0 = wd + KIN["ky"] * vd * ye + KIN["kth"] * math.sin(the) + fw
        vc, wc = clip(v0, v_max), clip(w0, w_max)
        # (2.8) with the velocity estimates, then d/dt of (3.25) by the chain rule
        dxe = w_e * ye - v_e + vd * math.cos(the)
        dye = -w_e * xe + vd * math.sin(the)
        dthe = wd - w_e
        dvc = dvd * math.cos(the) - vd * math.sin(the) * dthe + KIN["kx"] * dxe
        dwc = dwd + KIN["ky"] * (dvd * ye + vd * dye) + KIN["kth"] * math.cos(the) * dthe
        dvc = dvc if abs(v0) < v_max else 0.0
        dwc = dwc if abs(w0) < w_max else 0.0
        dlt = (v_e - vc, w_e - wc)
        if observers:
            g = ASMC
            a = [
                d_c - d_h - g["lam"] * e - lh * math.tanh(e / g["phi"])
                for d_c, d_h, e, lh in zip((dvc, dwc), (Dv, Dw), dlt, lam_hat, strict=True)
            ]
            for i, e in enumerate(dlt):
                grow = (
                    g["gamma"]
                    * abs(e)
                    * (1 + 2 / (math.pi * g["e_lam"]) * math.atan(abs(e) / g["xi"]))
                )
                rate = (grow if abs(e) >= g["dz"] else 0.0) - g["sigma"] * (
                    lam_hat[i] - g["lam_min"]
                )
                lam_hat[i] = min(max(lam_hat[i] + dt * rate, g["lam_min"]), g["lam_max"])
        else:
            g = BSMC
            a = [
                d_c - g["lam"] * e - k * math.tanh(e / g["phi"])
                for d_c, e, k in zip((dvc, dwc), dlt, (g["k_v"], g["k_w"]), strict=True)
            ]
        tr, tl = (clip(q, nominal["tau_max"]) for q in b_inverse(nominal, *a))
        tr, tl = clip(tr, true["tau_max"]), clip(tl, true["tau_max"])
        # truths: faults (2.7) and D = v' - B_hat tau of the nominal model
        dv_t, dw_t = fault_terms(faults, t, v, w, true["h"], t)
        rhs = torque_rhs(s, t, (tr, tl), true, faults, dists, t)
        bv, bw = b_tau(nominal, tr, tl)
        vals = (x, y, th, v, w, tr, tl, vc, wc, xe, ye, the, v_e, w_e, Dv, Dw, fv, fw, dv_t, dw_t)
        for key, val in zip(NAMES, (*vals, rhs[3] - bv, rhs[4] - bw), strict=True):
            rec[key].append(val)
        if observers:  # extended HGO (docs/equations.md §5), Euler, with the applied torques
            ex, ey, eth = x - xh, y - yh, wrap(th - thh)
            el = c * ex + sn * ey
            xh, yh, thh, vh, wh, Dvh, Dwh = (
                xh + dt * (c * vh + k1 * ex),
                yh + dt * (sn * vh + k1 * ey),
                thh + dt * (wh + k1 * eth),
                vh + dt * (bv + Dvh + k2 * el),
                wh + dt * (bw + Dwh + k2 * eth),
                Dvh + dt * k3 * el,
                Dwh + dt * k3 * eth,
            )
        if with_fo:  # Chen's observer (2.35) with the commanded velocities
            fxe = (wc - fw) * ye - (vc - fv) + vd * math.cos(the)
            fthe = wd - (wc - fw)
            zeta = [zeta[0] - dt * FO["l1"] * fxe, zeta[1] - dt * FO["l2"] * fthe]
        s = rk4(
            lambda st, tt, tau=(tr, tl), t=t: torque_rhs(st, tt, tau, true, faults, dists, t),
            t,
            s,
            dt,
        )
    return {k: np.array(v) for k, v in rec.items()}
