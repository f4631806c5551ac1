"""FO (2.35) and IFO (2.37)-(2.39) in closed loops: issue 3's checks on chapter 3.1's fault.

The figure-eight runs are configs/ch2_fo.toml, ch2_fo_naive.toml and ch2_ifo.toml (Kanayama +
PI on the velocity dynamics, 10 % plant error, Delta_v = 0.25 v sin t, Delta_omega = 0.3
omega from t = 8 s, 12 s horizon). The decay-rate check runs the kinematic-plant schemes on a
straight line with a constant bias fault, where F' = 0 and the error must decay at the
designed rate l; it is measured as the slope of log |error|.
"""

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from nwmr_jax import config as cfgmod
from nwmr_jax.faults import FaultWindow
from nwmr_jax.references import Line
from nwmr_jax.sim import SimSpec, make_rollout

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
ONSET = 8.0


_COMPILED = {}


def _run(stem):
    cfg = cfgmod.load(CONFIGS / f"{stem}.toml")
    if cfg.spec not in _COMPILED:  # FO and naive FO share one compilation
        _COMPILED[cfg.spec] = jax.jit(make_rollout(cfg.spec, record=True))
    m, sig = _COMPILED[cfg.spec](cfg.scenario)
    return {k: float(v) for k, v in m.items()}, {k: np.asarray(v) for k, v in sig.items()}


@pytest.fixture(scope="module")
def runs():
    return {s: _run(s) for s in ("ch2_fo", "ch2_fo_naive", "ch2_ifo")}


@pytest.mark.parametrize("stem", ["ch2_fo", "ch2_ifo"])
@pytest.mark.parametrize("name", ["dv", "dw"])
def test_error_within_5_percent_half_a_second_after_onset(runs, stem, name):
    _, sig = runs[stem]
    t, hat, true = sig["t"], sig[f"{name}_hat"], sig[f"{name}_true"]
    after = t >= ONSET
    amp = np.abs(true[after]).max()
    assert amp > 0.1  # the fault is there: ~0.13 m/s and ~0.34 rad/s
    err = np.abs(hat - true)[t >= ONSET + 0.5]
    assert err.max() <= 0.05 * amp, (err.max(), 0.05 * amp)


@pytest.mark.parametrize("stem", ["ch2_fo", "ch2_ifo"])
@pytest.mark.parametrize("name", ["dv", "dw"])
def test_detection_delay_at_most_20_ms(runs, stem, name):
    m, sig = runs[stem]
    t, hat = sig["t"], sig[f"{name}_hat"]
    thr = 0.01
    before = (t < ONSET) & (t >= 1.0)
    assert np.abs(hat[before]).max() < thr  # no alarm before the fault, after the start-up
    first = t[(t >= ONSET) & (np.abs(hat) > thr)][0] - ONSET
    assert 0.0 < first <= 0.020
    assert m[f"{name}_delay"] == pytest.approx(first, abs=1e-9)  # the metric agrees


@pytest.mark.parametrize("name", ["dv", "dw"])
def test_ifo_initial_peak_ten_times_below_naive_fo(runs, name):
    naive = runs["ch2_fo_naive"][0][f"{name}_est_peak"]
    ifo = runs["ch2_ifo"][0][f"{name}_est_peak"]
    _, sig = runs["ch2_ifo"]
    t = sig["t"]
    peak = np.abs(sig[f"{name}_hat"] - sig[f"{name}_true"])[t < 1.0].max()
    assert ifo == pytest.approx(peak, rel=1e-12)
    assert naive >= 10.0 * ifo, (naive, ifo)


LINE_CASES = {
    "kanayama_fo": ({"l1": 20.0, "l2": 20.0}, 20.0),
    # tau_f -> 0 isolates the observer's own rate from the smoothing LPF
    "kanayama_ifo": ({"l1": 40.0, "l2": 40.0, "tau_f": 1e-4}, 40.0),
}


@pytest.fixture(scope="module")
def line_runs():
    return {s: _line_run(s, c) for s, (c, _) in LINE_CASES.items()}


def _line_run(scheme, observer_changes):
    table = {"scheme": scheme, "sim": {"horizon": 3.6}, "metrics": {"t_settle": 1.0}}
    cfg = cfgmod.from_table(table)
    gains = cfg.scenario.gains
    gains = dataclasses.replace(
        gains, observer=dataclasses.replace(gains.observer, **observer_changes)
    )
    fault = FaultWindow(t_on=3.0, v_c=0.1, w_c=0.05)
    p = dataclasses.replace(cfg.scenario, gains=gains, reference=Line(speed=0.5), faults=(fault,))
    spec = SimSpec(scheme, 0.001, 3600)
    _, sig = jax.jit(make_rollout(spec, record=True))(p)
    return {k: np.asarray(v) for k, v in sig.items()}


@pytest.mark.parametrize("scheme", list(LINE_CASES))
@pytest.mark.parametrize("name", ["dv", "dw"])
def test_constant_fault_error_decays_at_designed_rate(line_runs, scheme, name):
    sig, l = line_runs[scheme], LINE_CASES[scheme][1]
    t = sig["t"]
    err = np.abs(sig[f"{name}_hat"] - sig[f"{name}_true"])
    win = (t >= 3.0 + 0.02) & (t <= 3.0 + 4.0 / l)  # two decades: 0.1 -> ~2e-3
    slope = np.polyfit(t[win] - 3.0, np.log(err[win]), 1)[0]
    print(f"{scheme} {name}: decay rate {-slope:.3f} vs l = {l}")
    assert -slope == pytest.approx(l, rel=0.10), slope
    # and, tighter, the rate of the forward-Euler error recursion e+ = (1 - l dt) e
    assert -slope == pytest.approx(-np.log(1.0 - l * 0.001) / 0.001, rel=0.01)
