"""Exact segment-disc geometry: the line-of-sight reference (docs/algorithms.md, "Line of sight").

Rational arithmetic on the float inputs, so ties (a tangent segment, an endpoint on the circle) are decided
exactly; the code under test uses floats and must agree away from ties."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]


def segment_disc_distance2_exact(p: F, q: F, c: F) -> Fraction:
    """Squared distance from centre c to the segment [p, q], in exact rational arithmetic on the float inputs.

    The closest point is p + t (q - p), t = ((c - p).(q - p)) / |q - p|^2 clamped to [0, 1]; t = 0 for a point."""
    px, py, qx, qy, cx, cy = (Fraction(float(v)) for v in (p[0], p[1], q[0], q[1], c[0], c[1]))
    dx, dy = qx - px, qy - py
    len2 = dx * dx + dy * dy
    t = Fraction(0) if len2 == 0 else min(Fraction(1), max(Fraction(0), ((cx - px) * dx + (cy - py) * dy) / len2))
    ex, ey = px + t * dx - cx, py + t * dy - cy
    return ex * ex + ey * ey


def blocked_exact(p: F, q: F, centres: F, radius: float) -> bool:
    """Some disc's centre is strictly closer than ``radius`` to [p, q] (tangent: not blocked), exactly."""
    r2 = Fraction(float(radius)) ** 2
    return any(segment_disc_distance2_exact(p, q, c) < r2 for c in centres)
