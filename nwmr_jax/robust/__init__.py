"""Robustness analysis beyond the sweep's statistics: worst-case search and Sobol indices.

This package's `__init__` stays a docstring (no imports), so that each study lives in a
module of its own: `settings` (the [worst] and [sensitivity] tables of a sweep spec), `box`
(the drawn box and its evaluation through the sweep's batches), `worst` (the search),
`sobol` (the indices) and `output` (their figures and report sections).
"""
