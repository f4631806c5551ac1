"""Robustness analysis of a sweep, beyond its summary statistics.

This package's `__init__` stays a docstring (no imports): each analysis lives in a module of
its own.

- `curves`: statistics of each metric per bin of a severity (a drawn quantity or a grid axis),
  and the paired differences per bin (`curves.csv`, `curves_paired.csv`);
- `margins`: per scheme, requirement and severity, the pass rate and the largest severity up
  to which the requirement still holds with its probability (`margins.csv`, `pass_rates.csv`);
- `headline`: the sentences a printed summary and a report open with, saying only what the
  intervals support;
- `plots`: the figures `curve_<metric>.png` and `margins.png`; `report`: what `report.html`
  shows of them (sentences, rows, figures with captions);
- `settings`: the [worst] and [sensitivity] tables of a sweep spec; `box`: the drawn box and
  its evaluation through the sweep's batches; `worst`: the worst-case search (`nwmr worst`);
  `sobol`: Sobol indices; `output`: their figures and report sections.
"""
