"""An independent NumPy implementation of chapter 4's GISMC closed loop (and its baselines),
written from the summary and the implementation docs/equations.md §10-13 (not from the package's
code): torque plant with CoM offset, slip and velocity faults; IDO (4.14) with the signs of
docs/equations.md §10, forward Euler; prescribed performance (4.28)-(4.31) with Phi from the
hand-derived r'; the global integral sliding mode (4.33)-(4.36) on the centre of mass."""

from __future__ import annotations

import math

import numpy as np


def figure8(A, om, t):
    """Pose, velocities and their rates of the Gerono figure-eight, with omega_d'."""
    s1, c1, s2, c2 = math.sin(om * t), math.cos(om * t), math.sin(2 * om * t), math.cos(2 * om * t)
    x, y = A * s1, 0.5 * A * s2
    dx, dy = A * om * c1, A * om * c2
    ddx, ddy = -A * om**2 * s1, -2 * A * om**2 * s2
    dddx, dddy = -A * om**3 * c1, -4 * A * om**3 * c2
    v2 = dx * dx + dy * dy
    num = dx * ddy - dy * ddx
    w = num / v2
    dw = ((dx * dddy - dy * dddx) * v2 - num * 2 * (dx * ddx + dy * ddy)) / v2**2
    return dict(x=x, y=y, th=math.atan2(dy, dx), w=w, dw=dw, dx=dx, dy=dy, ddx=ddx, ddy=ddy)


def plant_rhs(state, t, tau, P, on_f, on_d):
    """Axle-centre pose and (v, omega); Fierro-Lewis reduced dynamics of the true model."""
    x, y, th, v, w = state
    m, J, r, h, d = P["m"], P["I"] + P["m"] * P["d"] ** 2, P["r"], P["h"], P["d"]
    dv = (tau[0] + tau[1]) / (m * r) + d * w * w
    dw = (h * (tau[0] - tau[1]) / r - m * d * v * w) / J
    if on_d:
        D = P["dist"]
        dv += D["v_bias"] + D["v_amp"] * math.sin(D["v_freq"] * t)
        dw += D["w_bias"] + D["w_amp"] * math.sin(D["w_freq"] * t)
    vr, wr = v, w
    if on_f:
        vr -= P["eps_v"] * v
        wr -= P["eps_w"] * w
    if on_d:
        b, f = P["dist"]["slip_beta"], P["dist"]["slip_freq"]
        sr, sl = b * math.sin(f * t), b * math.cos(f * t)
        vr -= r / 2 * (sr + sl)
        wr -= r / (2 * h) * (sr - sl)
    return np.array([vr * math.cos(th), vr * math.sin(th), wr, dv, dw])


def rho_terms(pp, t):
    a = (pp["rho0"] - pp["rho_inf"]) * math.exp(-pp["c"] * t)
    return a + pp["rho_inf"], -pp["c"] * a, pp["c"] ** 2 * a


def ppc_terms(pp, t, e, de):
    """z*, z*', r, Phi with r' = dr/dlam * lam' + 0 (r depends on t only through rho)."""
    rho, drho, ddrho = rho_terms(pp, t)
    su, sd = pp["s_u"], pp["s_d"]
    lam = min(max(e / rho, -sd + pp["clamp"]), su - pp["clamp"])
    z = 0.5 * math.log((lam + sd) / (su - lam))
    g = 1 / (lam + sd) + 1 / (su - lam)
    r = g / (2 * rho)
    inside = -sd + pp["clamp"] < e / rho < su - pp["clamp"]
    dlam = (de * rho - e * drho) / rho**2 if inside else 0.0
    dg = -1 / (lam + sd) ** 2 + 1 / (su - lam) ** 2
    dr = -drho / (2 * rho**2) * g + dg * dlam / (2 * rho)
    u = de - drho * e / rho
    phi = dr * u - r * (drho / rho) * de - r * ((ddrho * rho - drho**2) / rho**2) * e
    return z, r * u, r, phi


def run(kind, P, ref_prm, x0, T, dt, pp, k, ido, adapt=None):
    """kind: 'gismc' (funnel, global term, IDO), 'smc_ido' (raw error, IDO), 'asmc' (raw
    error, measured velocities, adaptive switching gain). Returns per-step arrays."""
    nominal = P["nominal"]
    m, Jn, r, h, d = (
        nominal["m"], nominal["I"] + nominal["m"] * nominal["d"] ** 2, nominal["r"],
        nominal["h"], nominal["d"],
    )  # fmt: skip
    s = np.array(x0, float)
    n = round(T / dt)
    out = {key: np.zeros(n) for key in ("x", "y", "theta", "v", "w", "u1", "u2")}

    def output(s):
        x, y, th, v, w = s
        c, sn = math.cos(th), math.sin(th)
        return (
            c,
            sn,
            np.array([x + d * c, y + d * sn]),
            np.array([c * v - d * sn * w, sn * v + d * c * w]),
        )

    def ref_out(t):
        R = figure8(ref_prm["amplitude"], ref_prm["omega"], t)
        c, sn, w = math.cos(R["th"]), math.sin(R["th"]), R["w"]
        z = np.array([R["x"] + d * c, R["y"] + d * sn])
        dz = np.array([R["dx"] - d * sn * w, R["dy"] + d * c * w])
        ddz = np.array(
            [R["ddx"] - d * (c * w * w + sn * R["dw"]), R["ddy"] - d * (sn * w * w - c * R["dw"])]
        )
        return z, dz, ddz

    c, sn, z1, dz1 = output(s)
    z1d, dz1d, _ = ref_out(0.0)
    e0, de0 = z1 - z1d, dz1 - dz1d
    use_ido = kind in ("gismc", "smc_ido")
    if kind == "gismc":
        p0 = np.array(
            [
                ppc_terms(pp, 0.0, e0[i], de0[i])[1]
                + 2 * k["kappa0"] * ppc_terms(pp, 0.0, e0[i], de0[i])[0]
                for i in range(2)
            ]
        )
    else:
        p0 = np.zeros(2)
    integ = np.zeros(2)
    zh = [z1.copy(), dz1.copy(), np.zeros(2)]
    beta = 0.0
    lam_hat = np.full(2, adapt["lam_min"]) if adapt else None
    for kk in range(n):
        t = kk * dt
        on_f = t >= P["fault_on"]
        on_d = t >= P["dist_on"]
        c, sn, z1, dz1 = output(s)
        x, y, th, v, w = s
        z1d, dz1d, ddz1d = ref_out(t)
        e = z1 - z1d
        vel = zh[1] if use_ido else dz1
        de = vel - dz1d
        acc = np.zeros(2)
        deltas = np.zeros(2)
        for i in range(2):
            if kind == "gismc":
                z, dz, rr, phi = ppc_terms(pp, t, e[i], de[i])
            else:
                z, dz, rr, phi = e[i], de[i], 1.0, 0.0
            pt = p0[i] * math.exp(-k["lam_p"] * t)
            delta = dz + 2 * k["kappa0"] * z + k["kappa0"] ** 2 * integ[i] - pt
            k1 = lam_hat[i] if adapt else k["kappa1"]
            rhs = -phi - 2 * k["kappa0"] * dz - k["kappa0"] ** 2 * z - k["lam_p"] * pt
            rhs += -k["kappa2"] * delta - k1 * math.tanh(delta / k["phi"])
            acc[i] = rhs / rr
            deltas[i] = delta
            integ[i] += z * dt
        # Q = J' theta_v + J C(theta_v), nominal
        cv, cw = d * w * w, -m * d * v * w / Jn
        Jm = np.array([[c, -d * sn], [sn, d * c]])
        dJ = w * np.array([[-sn, -d * c], [c, -d * sn]])
        Q = dJ @ np.array([v, w]) + Jm @ np.array([cv, cw])
        z3h = zh[2] if use_ido else np.zeros(2)
        a = np.linalg.solve(Jm, ddz1d + acc - Q - z3h)  # B_hat tau
        ssum, sdif = m * r * a[0], Jn * r * a[1] / h
        tau = np.clip(
            [0.5 * (ssum + sdif), 0.5 * (ssum - sdif)], -nominal["tau_max"], nominal["tau_max"]
        )
        if use_ido:
            btau = np.array([(tau[0] + tau[1]) / (m * r), h * (tau[0] - tau[1]) / (Jn * r)])
            u = Jm @ btau + Q
            xi = ido["xi"]
            e1 = zh[0] - z1
            sig = e1 / ido["phi"]
            th_ = np.tanh(sig)
            new0 = zh[0] + dt * (zh[1] - 4 * xi * e1)
            new1 = zh[1] + dt * (u + zh[2] - 4 * xi**2 * e1)
            new2 = zh[2] + dt * (-(xi**3) * e1 - beta * th_)
            beta = min(
                max(beta + dt * ido["alpha1"] / xi * (np.sum(sig * th_) - ido["k_l"] * beta), 0.0),
                ido["beta_max"],
            )
            zh = [new0, new1, new2]
        if adapt:
            for i in range(2):
                aa = abs(deltas[i])
                grow = (
                    adapt["gamma"]
                    * aa
                    * (1 + 2 / (math.pi * adapt["e_lam"]) * math.atan(aa / adapt["xi"]))
                )
                rate = (grow if aa >= adapt["dead_zone"] else 0.0) - adapt["sigma"] * (
                    lam_hat[i] - adapt["lam_min"]
                )
                lam_hat[i] = min(
                    max(lam_hat[i] + dt * rate, adapt["lam_min"]),
                    max(adapt["lam_min"], adapt["lam_max"]),
                )
        for key, val in zip(("x", "y", "theta", "v", "w"), s, strict=True):
            out[key][kk] = val
        out["u1"][kk], out["u2"][kk] = tau

        def f(tt, ss, tau=tau, on_f=on_f, on_d=on_d):
            return plant_rhs(ss, tt, tau, P, on_f, on_d)

        k1_ = f(t, s)
        k2_ = f(t + dt / 2, s + dt / 2 * k1_)
        k3_ = f(t + dt / 2, s + dt / 2 * k2_)
        k4_ = f(t + dt, s + dt * k3_)
        s = s + dt / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_)
    return out
