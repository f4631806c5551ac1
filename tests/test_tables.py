"""`nwmr` output tables fit their longest names: list, run's metrics, tune's gains, bench."""

import doctest

import pytest

from nwmr_jax import bench, metrics, summary, tables
from nwmr_jax.cli import listing

LONG = "fuzzy_ifo_smc_eso"
LONGER = "my_user_scheme_with_a_much_longer_name"


def test_tables_doctests():
    assert doctest.testmod(tables).failed == 0


def test_text_table_left_and_right_columns_line_up():
    rows = [["a", "1", "x"], [LONGER, "-1.23457e-05", "y"], [LONG, "12", "zz"]]
    out = tables.text_table(["name", "value", "u"], rows, "lrl", indent="  ").splitlines()
    assert len(out) == 2 + len(rows)
    body = [out[0], *out[2:]]
    # the left column starts at the indent, the right one ends where its header ends, the
    # last starts two spaces after the widest value
    values = ["value", "1", "-1.23457e-05", "12"]
    ends = {line.index(v) + len(v) for line, v in zip(body, values, strict=True)}
    assert len(ends) == 1
    assert {line.rstrip().rfind(" ") + 1 for line in body} == {ends.pop() + 2}
    assert all(line.startswith("  ") and line[2] != " " for line in body)
    assert out[1] == "  " + "-" * (len(LONGER) + 2 + len("-1.23457e-05") + 2 + 2)


def test_tables_refuse_ragged_rows_and_bad_align():
    with pytest.raises(ValueError, match="every row needs 2 cells"):
        tables.text_table(["a", "b"], [["1"]], "ll")
    with pytest.raises(ValueError, match="one 'l' or 'r' per column"):
        tables.markdown_table(["a", "b"], [["1", "2"]], "l")


def test_list_columns_fit_the_longest_scheme(monkeypatch):
    from nwmr_jax.schemes import SCHEMES

    monkeypatch.setitem(SCHEMES, LONGER, SCHEMES["kanayama"])
    text = listing.list_text()
    section = text.split("schemes:\n", 1)[1].split("\nreferences", 1)[0].splitlines()
    assert len(section) == len(SCHEMES)
    assert {line.index("[") for line in section} == {2 + len(LONGER) + 1}
    fuzzy = next(line for line in section if line.split()[0] == LONG)
    assert fuzzy.split()[1:3] == ["[velocity", "plant]"]
    # the description column starts in one place too, after the widest plant label
    desc = 2 + len(LONGER) + 1 + max(len(f"[{s.plant} plant]") for s in SCHEMES.values()) + 1
    for line in section:
        assert line[desc:] == SCHEMES[line.split()[0]].doc and line[desc - 1] == " "


@pytest.mark.parametrize("com", [False, True])
def test_metrics_table_columns_line_up(com):
    vals = [1.5e-05, -2.25e-3, 123456.7, 0.0, 9.87654e4, 3.0]
    m = {f"{s}_{k}": vals[(i + j) % 6] for i, s in enumerate(metrics.signals(com))
         for j, k in enumerate(metrics.STATS)}  # fmt: skip
    m.update(effort=12.5, diverged=False)
    lines = summary.run_table(m, t_settle=5.0, inputs="dc_servo").splitlines()
    head, rule, rows = lines[0], lines[1], lines[2 : 2 + len(metrics.signals(com))]
    assert set(rule) == {"-"} and len(rule) == len(head)
    assert head.split()[:2] == ["signal", "u"]
    for k, u in zip(metrics.STATS, ("u^2", "u", "u", "u s", "u^2 s", "u"), strict=True):
        start = head.index(f"{k} [{u}]")  # the unit of each statistic in the signal's unit u
        end = start + len(f"{k} [{u}]") + (k == "max")  # max is marked: over t >= t_settle
        for s, row in zip(metrics.signals(com), rows, strict=True):
            cell = f"{m[f'{s}_{k}']:.5g}"
            assert row[end - len(cell) : end] == cell, (s, k, row)
            assert row[end : end + 1] in ("", " ")
            assert row.split()[:2] == [s, {"theta_e": "rad"}.get(s, "m")]
    assert "max [u]*" in head
    assert lines[-2] == "* max over t >= t_settle = 5 s (metrics.t_settle)"
    assert lines[-1] == "effort = 12.5 V^2 s   diverged = False"


def test_tune_gain_table_fits_the_longest_key():
    gains = [
        {"key": "gains.kinematic.k_x", "initial": 2.0, "final": 2.5, "unit": "1/s"},
        {"key": "gains.inner.some_much_longer_gain", "initial": 1e-05, "final": -123456.0,
         "unit": ""},
        {"key": "gains.c", "initial": 500.0, "final": 437.123456789, "unit": "V s/m"},
    ]  # fmt: skip
    lines = summary.gain_table(gains).splitlines()
    head, body = lines[0], lines[2:]
    assert len(body) == 3
    for col, field in (("start", "initial"), ("tuned", "final")):
        end = head.index(col) + len(col)
        for g, line in zip(gains, body, strict=True):
            cell = f"{g[field]:.6g}"
            assert line[end - len(cell) : end] == cell
    unit_at = head.index("unit")
    assert [line[unit_at:] for line in body] == ["1/s", "", "V s/m"]
    assert all(line[2 : 2 + len(g["key"])] == g["key"] for g, line in zip(gains, body, strict=True))


def _row(scheme, impl="jax", batch=8192, rate=1.02e7, xla=2**20):
    return {"scheme": scheme, "impl": impl, "batch": batch, "devices": 2, "dtype": "float32",
            "steps": 2000, "compile_s": 5.13, "run_s": 1.0, "robot_steps_per_s": rate,
            "xla_bytes": xla}  # fmt: skip


def test_bench_table_pipes_line_up_with_long_scheme_names():
    rows = [_row("kanayama_pi", rate=3.22e7), _row(LONG), _row(LONGER),
            _row("kanayama_pi", impl="numpy", rate=2.69e6, xla=None)]  # fmt: skip
    info = {"cpu": "test cpu", "usable_cores": 2, "platform": "cpu", "jax": "0", "peak_rss_mb": 1}
    md = bench.markdown(rows, info).splitlines()
    table = [line for line in md if line.startswith("|")]
    assert len(table) == 2 + len(rows)
    pipes = {tuple(i for i, c in enumerate(line) if c == "|") for line in table}
    assert len(pipes) == 1 and len(pipes.pop()) == 9
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in table[2:]]
    assert [c[0] for c in cells] == ["kanayama_pi", LONG, LONGER, "kanayama_pi"]
    assert cells[1][5] == "1.02e+07" and cells[3][7] == "" and cells[1][7] == "1.0"
    assert table[1].split("|")[3].strip().endswith(":")  # batch is right-aligned
    assert (
        md[-1] == "kanayama_pi, batch 8192, float32, 2 device(s): 12.0x the vectorized NumPy peer."
    )

    width = len(LONGER)
    starts = {bench._line(r, width).index(" batch ") for r in rows}
    assert starts == {5 + 1 + width}
