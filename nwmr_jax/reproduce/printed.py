"""What the dissertation's printed tables imply, and what the summary leaves open per target.

`implications(printed)`: per row of Tables 3.5-3.6 / 4.3 (`data/dissertation_tables.csv`),
from the printed numbers alone (docs/equations.md §14):

- `rmse2_over_mse` = RMSE^2 / MSE (1 when the row is consistent; rounding to 4 digits
  moves it by about 1e-3);
- `T_from_iae` = IAE / MAE and `T_from_ise` = ISE / MSE, the horizon the row was integrated
  over (MAE = IAE / T, MSE = ISE / T);
- `peak_lower_bound` = ISE / IAE: since ISE = int e^2 <= max|e| int |e| = max|e| IAE, the
  largest error of the run was at least this;
- `e0_if_exponential` = 2 ISE / IAE and `tau_if_exponential` = IAE^2 / (2 ISE): the
  initial error and time constant of the one error curve e0 exp(-t / tau) with that IAE and
  ISE (IAE = e0 tau, ISE = e0^2 tau / 2), a rough reading of the initial offset.

`open_choices(target)`: the scenario choices the summary does not give, per target, with
the values the committed configs use (read from them, defaults filled in).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from ..results import write_csv

# target -> (choice, config key or "" for a fixed resolution, why it is open / where from)
_COMMON = (
    ("sampling period", "sim.dt", "not given; docs/equations.md: dt <= 1 ms"),
    ("reference trajectory", "reference", "shape named, size and speed not given"),
    ("initial pose offset", "initial", "not given"),
    (
        "gains",
        "gains",
        "not given; the schemes' defaults (`nwmr keys`) unless the config sets them",
    ),
)
OPEN: dict[str, tuple[tuple[str, str, str], ...]] = {
    "ch2": (
        *_COMMON,
        ("horizon", "sim.horizon", "not given"),
        ("plant parameters", "model", "docs/equations.md §2(b): the DC-servo reading of (2.26)"),
        ("model error", "uncertainty", "not given"),
        ("fault windows", "faults", "chapter 3.1's fault forms; onset and size not given"),
    ),
    "ch3_1": (
        *_COMMON,
        ("horizon", "sim.horizon", "not given"),
        ("fault windows", "faults", "forms given; onsets not given"),
        ("disturbances", "disturbances", "not given"),
    ),
    "ch3_2": (
        *_COMMON,
        (
            "horizon",
            "sim.horizon",
            "not given; the printed rows imply T = 45 s (docs/equations.md §14)",
        ),
        ("CoM offset d of the torque plant (3.15)", "model.d", "not given"),
        ("eta of m + 7 eta, I + 0.5 eta", "uncertainty.eta", "0 < eta < 1; the middle taken"),
        ("fault windows", "faults", "forms and windows as listed in section 3.2.3"),
        ("disturbance", "disturbances", "Dis = [3 sin t, 2 cos t]; window not given"),
    ),
    "ch3_3": (
        *_COMMON,
        ("horizon", "sim.horizon", "not given"),
        (
            "reading of Tables 3.7-3.9",
            "",
            "rows de, columns e, as printed; k = k0 (1 + 0.5 u), inputs sat(e/0.5), "
            "sat(de/1) (docs/equations.md §9)",
        ),
        ("disturbances", "disturbances", "forms given ((3.78)); windows not given"),
        ("fault windows", "faults", "case 2: forms given; onsets not given"),
    ),
    "ch4": (
        *_COMMON,
        ("CoM offset d", "model.d", "not given; docs/equations.md §2(c)"),
        ("model error", "uncertainty", "10 % of M and N: mass_rel = inertia_rel = 0.1"),
        ("slip amplitude beta", "disturbances.0.slip_beta", "0 < beta < 0.2"),
        ("fault size epsilon", "faults.0.v_a", "0.25 < epsilon < 0.35"),
        (
            "Stage III end",
            "faults.0.t_off",
            "printed 25-35 s; the metrics imply 45 s (docs/equations.md §13)",
        ),
        (
            "fault alarm (4.22)",
            "",
            "threshold 0.18, armed after 2 s (reproduce.ch4.IDO_ALARM); not given",
        ),
        (
            "scored point",
            "",
            "not said; pos_* score the axle centre, com_* the centre of mass",
        ),
    ),
}


def implications(printed: pd.DataFrame) -> pd.DataFrame:
    """The printed rows with what they imply (module docstring), one row per printed row."""
    out = printed[["table", "scheme", "signal", "MSE", "MAE", "RMSE", "IAE", "ISE"]].copy()
    out["rmse2_over_mse"] = out.RMSE**2 / out.MSE
    out["T_from_iae"] = out.IAE / out.MAE
    out["T_from_ise"] = out.ISE / out.MSE
    out["peak_lower_bound"] = out.ISE / out.IAE
    out["e0_if_exponential"] = 2.0 * out.ISE / out.IAE
    out["tau_if_exponential"] = out.IAE**2 / (2.0 * out.ISE)
    return out.reset_index(drop=True)


def _lookup(table: dict, scenario, key: str):
    """The config's value at dotted `key` (a TOML table or array of tables prints as itself),
    else the loaded scenario's (a default), marked as such."""
    node = table
    for part in key.split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            break
    else:
        return _fmt(node) + ("; the rest default" if key == "gains" else "")
    if key == "gains":
        return f"defaults of {table.get('scheme')!r}"
    obj = scenario
    for part in key.split("."):
        obj = obj[int(part)] if part.isdigit() else getattr(obj, part)
    return f"{_fmt(obj)} (default)"


def _fmt(v) -> str:
    if dataclasses.is_dataclass(v):
        v = {f.name: getattr(v, f.name) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return "; ".join(f"{k} = {x}" for k, x in _flat(v, ""))
    if isinstance(v, list | tuple):
        return " / ".join(_fmt(x) for x in v) if v else "none"
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return str(v)


def _flat(d: dict, prefix: str):
    for k, x in d.items():
        if isinstance(x, dict):
            yield from _flat(x, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", _fmt(x)


def open_choices(target: str, stems: tuple[str, ...], config_dir: Path) -> pd.DataFrame:
    """Per config of `target` and open choice: the config key and the value used."""
    # deferred: jax (printed imports no jax at the top)
    from .. import config as cfgmod

    rows = []
    for stem in stems:
        path = config_dir / f"{stem}.toml"
        table = cfgmod.read_toml(path)
        scenario = cfgmod.load(path).scenario
        for choice, key, note in OPEN[target]:
            value = _lookup(table, scenario, key) if key else note.split(";")[0]
            rows.append(
                {
                    "target": target,
                    "config": f"configs/{stem}.toml",
                    "choice": choice,
                    "key": key,
                    "value": value,
                    "note": note,
                }
            )
    return pd.DataFrame(rows)


PRINTED_TABLES = {"ch3_2": "3.5-3.6", "ch4": "4.3"}  # target -> its table in the CSV


def explain(target: str, stems: tuple[str, ...], config_dir: Path, out: Path) -> list[Path]:
    """Write and print, beside the target's own outputs, `printed_implications.csv` (targets
    with a printed table) and `open_choices.csv`; returns the paths written."""
    # deferred: matplotlib (ch3_2's figures); printed imports none at the top
    from .ch3_2 import printed_tables

    written = []
    table = PRINTED_TABLES.get(target)
    if table is not None:
        printed = printed_tables()
        imp = implications(printed[printed.table == table])
        written.append(write_csv(imp, out / "printed_implications.csv"))
        print(_text(imp, f"Table {table} as printed, and what its numbers imply:"))
    choices = open_choices(target, stems, config_dir)
    written.append(write_csv(choices, out / "open_choices.csv"))
    print(
        _text(choices[["config", "choice", "value"]], f"{target}: choices the summary leaves open")
    )
    return written


def _text(df: pd.DataFrame, title: str) -> str:
    with pd.option_context("display.width", 200, "display.max_colwidth", 90):
        body = df.to_string(index=False, float_format=lambda x: f"{x:.4g}")
    return f"\n{title}\n{body}\n"
