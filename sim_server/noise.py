"""Seeded random streams of the simulation: sensor noise, actuation noise and radio link loss.

One ``numpy.random.SeedSequence(seed)`` is spawned into independent child streams, one per purpose, so
that enabling, disabling or resizing one source of randomness never changes another's draws (common
random numbers across configurations). Every sample draws standard normals whatever the covariance, so
two runs that differ only in ``cov_scale`` see exactly proportional noise.

Kept out: what the noise is applied to (``world``) and any randomness of the transport or fault layers,
which seed their own generators.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim_server.scenario import NoiseSpec

# Child index of each stream in SeedSequence(seed).spawn(...). Append new streams at the end only.
SENSOR, ACTUATION, RADIO = 0, 1, 2
N_STREAMS = 3


def psd_factor(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """A factor F with F F^T = cov for a symmetric PSD (2, 2) matrix, zero matrix included.

    Uses the eigendecomposition cov = V diag(w) V^T, F = V diag(sqrt(max(w, 0))) (a Cholesky factor
    would fail on singular matrices). Shape (2, 2).
    """
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (2, 2) or not np.all(np.isfinite(c)) or c[0, 1] != c[1, 0]:
        raise ValueError(f"covariance must be a finite symmetric 2x2 matrix, got {c.tolist()}")
    w, v = np.linalg.eigh(c)
    if w[0] < -1e-12 * max(1.0, abs(float(w[1]))):
        raise ValueError(f"covariance must be positive semi-definite, smallest eigenvalue {w[0]:.3g}")
    return np.asarray(v * np.sqrt(np.maximum(w, 0.0)), dtype=np.float64)


def _apply(f: NDArray[np.float64], z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows F z_i for z (n, 2), written elementwise so the result never depends on the BLAS build."""
    return np.asarray(z[:, :1] * f[:, 0] + z[:, 1:] * f[:, 1], dtype=np.float64)


class NoiseStreams:
    """Independent generators derived from one seed, and the samplers built on them.

    ``sensor`` feeds measurement noise, ``actuation`` the executed-velocity noise, ``radio`` link loss.
    """

    def __init__(self, seed: int, spec: NoiseSpec) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        children = np.random.SeedSequence(int(seed)).spawn(N_STREAMS)
        self.sensor = np.random.Generator(np.random.PCG64(children[SENSOR]))
        self.actuation = np.random.Generator(np.random.PCG64(children[ACTUATION]))
        self.radio = np.random.Generator(np.random.PCG64(children[RADIO]))
        self.sensor_cov = spec.sensor_matrix
        self.actuation_cov = spec.actuation_matrix
        self._sensor_f = psd_factor(self.sensor_cov)
        self._actuation_f = psd_factor(self.actuation_cov)

    def sample_sensor(self, n: int) -> NDArray[np.float64]:
        """n i.i.d. draws of eps ~ N(0, cov_scale * sensor_cov), shape (n, 2)."""
        return _apply(self._sensor_f, self.sensor.standard_normal((n, 2)))

    def sample_actuation(self, n: int) -> NDArray[np.float64]:
        """n i.i.d. draws of w ~ N(0, actuation_cov) in m/s, shape (n, 2)."""
        return _apply(self._actuation_f, self.actuation.standard_normal((n, 2)))
