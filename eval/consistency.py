"""Filter consistency: normalized estimation error squared (NEES).

For an estimate ``x`` with claimed covariance ``P`` of a true state ``x*``, NEES is
``(x - x*)^T P^-1 (x - x*)`` (angles wrapped). A consistent estimator has mean NEES equal to
the state dimension (3 for a planar pose, 6 for a 6-DOF camera ``[x, y, z, roll, pitch, yaw]``,
2 for a beacon); much larger means the estimator is overconfident. Where the covariance is
missing, singular or non-finite the NEES is NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from slacbench.core.errors import InputError
from slacbench.core.models import wrap_angle

FloatArray = NDArray[np.float64]


class ConsistencyInputError(InputError):
    """Estimates, covariances and truth of mismatched shapes."""


def nees(est: ArrayLike, cov: ArrayLike, truth: ArrayLike,
         angle_indices: tuple[int, ...] = ()) -> FloatArray:
    """NEES of each row: est ``(N, d)``, cov ``(N, d, d)``, truth ``(N, d)`` -> ``(N,)``.

    angle_indices: columns whose error is wrapped to [-pi, pi). Rows whose covariance is not
    finite and positive definite give NaN.
    """
    e = np.asarray(est, dtype=float)
    p = np.asarray(cov, dtype=float)
    t = np.asarray(truth, dtype=float)
    if e.ndim != 2 or e.shape != t.shape or p.shape != e.shape + (e.shape[1],):
        raise ConsistencyInputError(
            f"NEES needs est (N, d), cov (N, d, d), truth (N, d); got {e.shape}, {p.shape}, {t.shape}")
    err = e - t
    for col in angle_indices:
        err[:, col] = wrap_angle(err[:, col])
    out = np.full(e.shape[0], np.nan)
    finite = np.all(np.isfinite(p), axis=(1, 2)) & np.all(np.isfinite(err), axis=1)
    for i in np.flatnonzero(finite):
        try:
            chol = np.linalg.cholesky(0.5 * (p[i] + p[i].T))
        except np.linalg.LinAlgError:
            continue
        w = np.linalg.solve(chol, err[i])
        out[i] = float(w @ w)
    return out


def pose_nees(est: ArrayLike, cov: ArrayLike | None, truth: ArrayLike) -> FloatArray:
    """NEES ``(N,)`` of planar poses ``(N, 3)`` (yaw wrapped) with covariances ``(N, 3, 3)``;
    all NaN without covariances."""
    t = np.asarray(truth, dtype=float)
    if cov is None:
        return np.full(t.shape[0], np.nan)
    return nees(est, cov, t, angle_indices=(2,))


#: Per-frame robot pose NEES ``(T,)`` for poses ``(T, 3)`` and covariances ``(T, 3, 3)``.
robot_nees = pose_nees

#: Per-camera NEES ``(n,)`` of final camera poses ``(n, 3)`` with covariances ``(n, 3, 3)``.
camera_nees = pose_nees


def camera6_nees(est: ArrayLike, cov: ArrayLike | None, truth: ArrayLike) -> FloatArray:
    """Per-camera NEES ``(n,)`` of final 6-DOF camera poses ``(n, 6)`` ``[x, y, z, roll, pitch,
    yaw]`` (m, rad; the three angles wrapped) with covariances ``(n, 6, 6)`` over that parameter
    vector; dimension 6. All NaN without covariances."""
    t = np.asarray(truth, dtype=float)
    if cov is None:
        return np.full(t.shape[0], np.nan)
    return nees(est, cov, t, angle_indices=(3, 4, 5))


def beacon_nees(est: ArrayLike, cov: ArrayLike | None, truth: ArrayLike) -> FloatArray:
    """Per-beacon NEES ``(m,)`` of final positions ``(m, 2)`` with covariances ``(m, 2, 2)``."""
    t = np.asarray(truth, dtype=float)
    if cov is None:
        return np.full(t.shape[0], np.nan)
    return nees(est, cov, t)


def mean_nees(values: ArrayLike) -> float:
    """Mean of the finite NEES values; NaN if none is finite."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def nees_interval(dof: int, samples: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided interval of the mean of ``samples`` independent NEES values of a consistent
    estimator with ``dof`` degrees of freedom (chi-square with ``samples * dof`` dof / samples)."""
    if dof < 1 or samples < 1 or not 0 < confidence < 1:
        raise ConsistencyInputError("nees_interval needs dof >= 1, samples >= 1, 0 < confidence < 1")
    a = (1.0 - confidence) / 2.0
    n = samples * dof
    return float(chi2.ppf(a, n) / samples), float(chi2.ppf(1.0 - a, n) / samples)
