"""The examples in examples/ run as a user runs them (a fresh process, float32), from a folder
that is not the repository's (they find the committed configs by `nw.shipped_dir`), on small
sizes, and write their figures; each checks its own numbers (04 asserts the tune did not make
the objective worse). .ci/run runs them from the root at full size."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))
FIGURES = {"01": "01_scenario.png", "02": "02_user_scheme.png", "03": "03_batch.png"}


def test_there_are_four_examples():
    assert [p.name[:2] for p in EXAMPLES] == ["01", "02", "03", "04"]


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_runs(path, tmp_path):
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),  # this checkout, even where another one is installed
        "NWMR_EXAMPLES_OUT": str(tmp_path),
        "NWMR_EXAMPLES_DRAWS": "32",
        "NWMR_EXAMPLES_STEPS": "3",
        "MPLBACKEND": "Agg",
        "JAX_ENABLE_X64": "0",
    }
    elsewhere = tmp_path / "elsewhere"  # not the repository: relative paths would fail here
    elsewhere.mkdir()
    out = subprocess.run(
        [sys.executable, str(path)], cwd=elsewhere, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-3000:]
    figure = FIGURES.get(path.name[:2])
    if figure:
        assert (tmp_path / figure).stat().st_size > 10_000
