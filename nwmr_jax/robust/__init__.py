"""Robustness analysis of a sweep: degradation curves, tolerance margins and headline sentences.

- `curves`: statistics of each metric per bin of a severity (a drawn quantity or a grid axis),
  and the paired differences per bin (`curves.csv`, `curves_paired.csv`);
- `margins`: per scheme, requirement and severity, the pass rate and the largest severity up
  to which the requirement still holds with its probability (`margins.csv`, `pass_rates.csv`);
- `headline`: the sentences a printed summary and a report open with, saying only what the
  intervals support;
- `plots`: the figures `curve_<metric>.png` and `margins.png`;
- `report`: what `report.html` shows of them (sentences, rows, figures with captions).
"""
