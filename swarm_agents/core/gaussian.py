"""Quantiles: the standard normal inverse CDF z(p) and the trapezoid inverse CDF of bounded PrSBC.

docs/algorithms.md, "Quantiles". Pure functions of floats.
"""

from __future__ import annotations

import math

from scipy.special import ndtri


def z(p: float) -> float:
    """One-sided standard normal quantile z(p) = Phi^-1(p) = sqrt(2) erfinv(2p - 1)."""
    if not (0.0 < p < 1.0):
        raise ValueError(f"z(p) needs 0 < p < 1, got {p}")
    return float(ndtri(p))


def trapezoid_inv(p: float, a: float, c: float) -> float:
    """Inverse CDF of the difference of U[-a, a] and U[-c, c] noise (docs/algorithms.md, "Quantiles")."""
    big, small = max(a, c), min(a, c)
    if big == 0.0:
        return 0.0
    if small == 0.0:
        return 2.0 * big * p - big
    knee = small / (2.0 * big)
    if p <= knee:
        return -(big + small) + math.sqrt(8.0 * big * small * p)
    if p >= 1.0 - knee:
        return (big + small) - math.sqrt(8.0 * big * small * (1.0 - p))
    return 2.0 * big * p - big
