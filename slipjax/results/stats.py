"""Small statistics over results (NumPy, host side): rank correlation of two maps.

Kept here, in one place, for the sweeps and notebooks that compare robustness measures
(``sweeps/robustness.py``) rather than copied into each.
"""

from __future__ import annotations

import numpy as np


def rankdata(x) -> np.ndarray:
    """Ranks 1..n of the values of ``x`` (1-D), ties given their average rank (as
    ``scipy.stats.rankdata``'s default)."""
    x = np.asarray(x, float).ravel()
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(x.size)
    ranks[order] = np.arange(1, x.size + 1)
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=ranks)
    return sums[inv] / counts[inv]


def spearman(a, b) -> float:
    """Spearman's rank correlation of two equal-length samples (the Pearson correlation of
    their ranks, ties averaged); NaN when either is constant or has fewer than 3 values."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"spearman: samples of different lengths {a.size} and {b.size}")
    if a.size < 3:
        return float("nan")
    ra, rb = rankdata(a) - (a.size + 1) / 2, rankdata(b) - (b.size + 1) / 2
    den = np.sqrt(np.sum(ra * ra) * np.sum(rb * rb))
    return float(np.sum(ra * rb) / den) if den > 0 else float("nan")
