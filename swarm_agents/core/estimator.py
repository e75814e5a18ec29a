"""Per-robot localization estimators: the raw measurement or a Kalman filter over the robot's own position.

Model (one robot, 2-D single integrator, step ``dt``)::

    x_{k+1} = x_k + dt (u_k + w_k),   w_k ~ N(0, Q_act)   (actuation noise on the executed velocity, m/s)
    y_k     = x_k + v_k,              v_k ~ N(0, R_k)     (position measurement every step, m)

The robot knows the command ``u_k`` it applied. Two estimators of ``x_k`` with a Gaussian covariance:

- ``raw`` (:class:`RawEstimator`): ``x_hat = y_k``, ``cov = R_k``. This is what the paper assumes: fresh
  i.i.d. noise of covariance R on every position used by the constraint rows.
- ``kalman`` (:class:`KalmanEstimator`): initialised from the first measurement with ``P = R_0``; then each
  step predicts ``x^- = x^+ + dt u``, ``P^- = P^+ + dt^2 Q_act`` and updates with ``y``:
  ``K = P^- (P^- + R)^-1``, ``x^+ = x^- + K (y - x^-)``, ``P^+ = (I - K) P^- (I - K)^T + K R K^T``
  (Joseph form, then symmetrised, so P stays symmetric positive definite).

  With ``Q_act = 0`` and a constant R the filter is exactly the running mean of the command-compensated
  measurements, ``x^+_k = mean_{j<=k}(y_j + dt sum_{j<=i<k} u_i)``, with ``P^+_k = R / k`` after k
  measurements: the covariance goes to zero, so the filter trusts its own dead reckoning completely.
  With ``Q_act > 0`` the covariance converges to the steady state of :func:`steady_state_cov`.

The filter is the exact conditional mean and covariance of the linear-Gaussian model above (flat prior,
first measurement included once), so its last-step estimate equals the last state of the batch weighted
least-squares solution over the whole track, and the normalized estimation error squared :func:`nees`
is chi-square with 2 degrees of freedom when the model holds.

All 2-by-2 algebra is written out elementwise (no BLAS), so results do not depend on the BLAS build.
Kept out: where measurements come from, which covariance the constraint rows use, scheduling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are

F = NDArray[np.float64]

EstimatorKind = Literal["raw", "kalman"]

# Relative tolerances of the covariance checks (relative to the largest entry / eigenvalue).
_SYM_RTOL = 1e-10
_PSD_RTOL = 1e-12


# --------------------------------------------------------------------------------------------- validation

def _vec2(v: object, name: str) -> F:
    """A finite float64 copy of a (2,) vector, or ValueError naming ``name``."""
    a = np.array(v, dtype=np.float64)
    if a.shape != (2,):
        raise ValueError(f"{name}: expected shape (2,), got {a.shape}")
    if not (math.isfinite(float(a[0])) and math.isfinite(float(a[1]))):
        raise ValueError(f"{name}: must be finite, got {a.tolist()}")
    return a


def _eig2(a: float, b: float, c: float) -> tuple[float, float]:
    """Eigenvalues (min, max) of the symmetric 2x2 matrix [[a, b], [b, c]]."""
    mean = 0.5 * (a + c)
    rad = math.hypot(0.5 * (a - c), b)
    hi = mean + rad
    # det / hi is the accurate small eigenvalue when hi > 0 (no cancellation in mean - rad).
    lo = (a * c - b * b) / hi if hi > 0.0 else mean - rad
    return lo, hi


def _cov2(m: object, name: str, *, definite: bool) -> F:
    """A validated, exactly symmetrised float64 copy of a (2, 2) covariance, or ValueError naming ``name``.

    Requires finite entries, symmetry up to a relative 1e-10 and positive semi-definiteness (``definite``:
    positive definiteness, smallest eigenvalue above 1e-12 times the largest).
    """
    s = np.array(m, dtype=np.float64)
    if s.shape != (2, 2):
        raise ValueError(f"{name}: expected shape (2, 2), got {s.shape}")
    a, b01, b10, c = float(s[0, 0]), float(s[0, 1]), float(s[1, 0]), float(s[1, 1])
    if not all(math.isfinite(t) for t in (a, b01, b10, c)):
        raise ValueError(f"{name}: must be finite, got {s.tolist()}")
    scale = max(abs(a), abs(b01), abs(b10), abs(c))
    if abs(b01 - b10) > _SYM_RTOL * scale:
        raise ValueError(f"{name}: must be symmetric, got {s.tolist()}")
    b = 0.5 * (b01 + b10)
    lo, hi = _eig2(a, b, c)
    if definite:
        if not (hi > 0.0 and lo > _PSD_RTOL * hi):
            raise ValueError(f"{name}: must be positive definite, eigenvalues {lo:.3g}, {hi:.3g}")
    elif lo < -_PSD_RTOL * max(hi, 0.0) or hi < 0.0:
        raise ValueError(f"{name}: must be positive semi-definite, eigenvalues {lo:.3g}, {hi:.3g}")
    return np.array([[a, b], [b, c]], dtype=np.float64)


def _dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt_s: must be a finite positive number, got {dt_s!r}")
    return dt


def _readonly(a: F) -> F:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


# ------------------------------------------------------------------------------------------ 2x2 algebra

def _inv_sym(s: F) -> F:
    """Inverse of a symmetric positive definite (2, 2) matrix by the adjugate; shape (2, 2)."""
    a, b, c = float(s[0, 0]), float(s[0, 1]), float(s[1, 1])
    det = a * c - b * b
    if not det > 0.0:
        raise ValueError(f"matrix is not positive definite (determinant {det:.3g})")
    return np.array([[c / det, -b / det], [-b / det, a / det]], dtype=np.float64)


def _mul(x: F, y: F) -> F:
    """The (2, 2) product x y, elementwise."""
    return np.array([[x[0, 0] * y[0, 0] + x[0, 1] * y[1, 0], x[0, 0] * y[0, 1] + x[0, 1] * y[1, 1]],
                     [x[1, 0] * y[0, 0] + x[1, 1] * y[1, 0], x[1, 0] * y[0, 1] + x[1, 1] * y[1, 1]]],
                    dtype=np.float64)


def _mulv(x: F, v: F) -> F:
    """The (2,) product x v, elementwise."""
    return np.array([x[0, 0] * v[0] + x[0, 1] * v[1], x[1, 0] * v[0] + x[1, 1] * v[1]], dtype=np.float64)


def _sym(x: F) -> F:
    """(x + x^T) / 2, shape (2, 2)."""
    return 0.5 * (x + x.T)


# ------------------------------------------------------------------------------------------------- API

@dataclass(frozen=True, eq=False)
class Estimate:
    """A position estimate: ``x_hat`` (2,) in m and its covariance ``cov`` (2, 2) in m^2 (read-only copies)."""

    x_hat: F
    cov: F

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_hat", _readonly(self.x_hat))
        object.__setattr__(self, "cov", _readonly(self.cov))


class Estimator(Protocol):
    """One robot's localization estimator, fed once per control step."""

    def update(self, measured: F, sensor_cov: F, applied_u: F | None) -> Estimate:
        """Fold in this step's measurement.

        ``measured`` (2,) is the position measurement y_k, ``sensor_cov`` (2, 2) its covariance R_k and
        ``applied_u`` (2,) the velocity command applied over the previous step (None on the first step).
        """
        ...


class RawEstimator:
    """The paper's estimator: the latest measurement with the sensor covariance, no memory."""

    def update(self, measured: F, sensor_cov: F, applied_u: F | None) -> Estimate:
        """Return ``measured`` (2,) and ``sensor_cov`` (2, 2) unchanged (validated; PSD covariance allowed)."""
        x = _vec2(measured, "measured")
        r = _cov2(sensor_cov, "sensor_cov", definite=False)
        if applied_u is not None:
            _vec2(applied_u, "applied_u")
        return Estimate(x, r)


class KalmanEstimator:
    """Kalman filter over the robot's own 2-D position with the known applied command as input.

    ``dt_s`` is the step in s, ``actuation_cov`` (2, 2) the covariance Q_act of the executed-velocity noise
    in (m/s)^2 (positive semi-definite; zero gives the running mean, see the module docstring). The first
    :meth:`update` initialises ``x = y``, ``P = R`` and ignores ``applied_u``; later calls with
    ``applied_u=None`` predict with a zero command (the actuation noise still acts on the executed velocity).
    Every sensor covariance must be positive definite.
    """

    def __init__(self, dt_s: float, actuation_cov: F) -> None:
        self.dt_s = _dt(dt_s)
        self.actuation_cov = _readonly(_cov2(actuation_cov, "actuation_cov", definite=False))
        self._process_cov = self.dt_s * self.dt_s * self.actuation_cov
        self._x: F | None = None
        self._p: F | None = None
        self.steps = 0

    @property
    def estimate(self) -> Estimate | None:
        """The current posterior, or None before the first measurement."""
        if self._x is None or self._p is None:
            return None
        return Estimate(self._x, self._p)

    def reset(self) -> None:
        """Forget everything; the next :meth:`update` initialises from its measurement again."""
        self._x = None
        self._p = None
        self.steps = 0

    def update(self, measured: F, sensor_cov: F, applied_u: F | None) -> Estimate:
        """Predict with ``applied_u`` (2,) over one step, then correct with ``measured`` (2,) of covariance
        ``sensor_cov`` (2, 2); returns the posterior mean (2,) and covariance (2, 2)."""
        y = _vec2(measured, "measured")
        r = _cov2(sensor_cov, "sensor_cov", definite=True)
        u = None if applied_u is None else _vec2(applied_u, "applied_u")
        if self._x is None or self._p is None:
            self._x, self._p = y, r
            self.steps = 1
            return Estimate(y, r)
        x_prior = self._x if u is None else self._x + self.dt_s * u
        p_prior = self._p + self._process_cov
        gain = _mul(p_prior, _inv_sym(p_prior + r))
        x_post = x_prior + _mulv(gain, y - x_prior)
        i_k = np.eye(2) - gain
        p_post = _sym(_mul(_mul(i_k, p_prior), i_k.T) + _mul(_mul(gain, r), gain.T))
        _cov2(p_post, "posterior covariance", definite=True)
        self._x, self._p = x_post, p_post
        self.steps += 1
        return Estimate(x_post, p_post)


def make_estimator(kind: EstimatorKind, dt_s: float, actuation_cov: F) -> Estimator:
    """A fresh estimator of the given kind (``raw`` ignores ``dt_s`` and ``actuation_cov`` after checking)."""
    dt = _dt(dt_s)
    q = _cov2(actuation_cov, "actuation_cov", definite=False)
    if kind == "raw":
        return RawEstimator()
    if kind == "kalman":
        return KalmanEstimator(dt, q)
    raise ValueError(f"kind: must be raw or kalman, got {kind!r}")


def steady_state_cov(dt_s: float, actuation_cov: F, sensor_cov: F) -> tuple[F, F]:
    """Steady-state prior and posterior covariances (each (2, 2)) of :class:`KalmanEstimator` for constant R.

    The prior P^- is the stabilising solution of the discrete algebraic Riccati equation with A = I, H = I,
    process noise W = dt^2 Q_act and measurement noise R::

        P^- = P^- - P^- (P^- + R)^-1 P^- + W,

    (``scipy.linalg.solve_discrete_are``); the posterior is P^+ = P^- - P^- (P^- + R)^-1 P^-, and
    P^- = P^+ + W. Singular W (where the DARE has no stabilising solution) is handled in closed form:
    W = 0 gives the limit (0, 0) of P = R / k; rank-one W = q w w^T (unit w) gives P^- = p w w^T with the
    scalar Riccati root p = (q + sqrt(q^2 + 4 q r)) / 2, r = 1 / (w^T R^-1 w) (the null direction of W is
    eventually known exactly), and P^+ = p r / (p + r) w w^T.
    """
    dt = _dt(dt_s)
    q_act = _cov2(actuation_cov, "actuation_cov", definite=False)
    r = _cov2(sensor_cov, "sensor_cov", definite=True)
    w = dt * dt * q_act
    lo, hi = _eig2(float(w[0, 0]), float(w[0, 1]), float(w[1, 1]))
    if hi <= 0.0:
        zero = np.zeros((2, 2), dtype=np.float64)
        return zero, zero.copy()
    if lo > 0.0:
        try:
            p_prior = _sym(np.asarray(solve_discrete_are(np.eye(2), np.eye(2), w, r), dtype=np.float64))
        except (np.linalg.LinAlgError, ValueError):
            pass  # numerically rank one: use the closed form below
        else:
            p_post = _sym(p_prior - _mul(_mul(p_prior, _inv_sym(p_prior + r)), p_prior))
            _cov2(p_prior, "steady-state prior covariance", definite=True)
            _cov2(p_post, "steady-state posterior covariance", definite=True)
            return p_prior, p_post
    # Rank one: W = hi v v^T with v the unit eigenvector of the large eigenvalue.
    a, b, c = float(w[0, 0]), float(w[0, 1]), float(w[1, 1])
    if b != 0.0:
        v = np.array([b, hi - a], dtype=np.float64)
    else:
        v = np.array([1.0, 0.0] if a >= c else [0.0, 1.0], dtype=np.float64)
    v = v / math.hypot(float(v[0]), float(v[1]))
    vv = np.outer(v, v)
    r_inv_v = _mulv(_inv_sym(r), v)
    r_eff = 1.0 / float(v[0] * r_inv_v[0] + v[1] * r_inv_v[1])
    p = 0.5 * (hi + math.sqrt(hi * hi + 4.0 * hi * r_eff))
    return _sym(p * vv), _sym(p * r_eff / (p + r_eff) * vv)


def nees(error: F, cov: F) -> float:
    """Normalized estimation error squared e^T P^-1 e of an error (2,) under a positive definite cov (2, 2).

    Chi-square with 2 degrees of freedom (mean 2) for a consistent estimator.
    """
    e = _vec2(error, "error")
    p = _cov2(cov, "cov", definite=True)
    a, b, c = float(p[0, 0]), float(p[0, 1]), float(p[1, 1])
    e0, e1 = float(e[0]), float(e[1])
    return (c * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / (a * c - b * b)
