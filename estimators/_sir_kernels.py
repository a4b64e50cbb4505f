"""Compiled (numba) loops for the SIR's hot path, with exactly the formulas of models.py.

Each kernel is the loop form of a :mod:`estimators.models` function (or of a numpy expression in
:mod:`estimators.sir`) and draws its random numbers from the same ``numpy.random.Generator``
in the same order, so the compiled filter and the numpy filter give the same particles up to
floating-point rounding; ``tests/unit/test_sir.py`` checks every kernel against its reference to
1e-12. Rows are particles: ``(N, D)`` joint states ``[robot(3), camera_1(3) ..., ...]``.
Nothing is modified in place; every kernel returns new arrays.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from estimators.models import LOG_2PI, MIN_DEPTH

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi


@numba.njit(cache=True, inline="always")
def _wrap(a: float) -> float:
    # models.wrap_angle: (a + pi) mod 2 pi - pi. Angles already in range (nearly all of them
    # after a small increment) skip the float modulo, which is the slowest step of the loop;
    # the result differs from the modulo form by at most one rounding of pi.
    if -math.pi <= a < math.pi:
        return a
    return (a + math.pi) % _TWO_PI - math.pi


@numba.njit(cache=True)
def predict(particles: FloatArray, increment: FloatArray, increment_std: FloatArray,
            walk_std: FloatArray, walk: bool, angle_mask: NDArray[np.bool_],
            rng: np.random.Generator) -> FloatArray:
    """Sampling step (eq. 12-13) for ``increment``-kind odometry noise: ``(N, D)`` -> ``(N, D)``.

    The robot part moves by ``increment + std * e`` (e standard normal, ``(N, 3)`` drawn first,
    row by row), as :func:`models.sample_motion`; if ``walk``, the static columns then get
    ``walk_std * e`` (``(N, D - 3)``, row by row) and angle columns are wrapped. increment (m, m,
    rad) and increment_std ``(3,)``; walk_std ``(D - 3,)``; angle_mask ``(D,)`` flags the angle
    columns (the robot's yaw and every camera's), wrapped after the walk.
    """
    n, d = particles.shape
    out = particles.copy()
    for i in range(n):
        ux = increment[0] + rng.standard_normal() * increment_std[0]
        uy = increment[1] + rng.standard_normal() * increment_std[1]
        ut = increment[2] + rng.standard_normal() * increment_std[2]
        x, y, t = particles[i, 0], particles[i, 1], particles[i, 2]
        c, s = math.cos(t), math.sin(t)
        out[i, 0] = x + c * ux - s * uy
        out[i, 1] = y + s * ux + c * uy
        out[i, 2] = _wrap(t + ut)
    if walk:
        for i in range(n):
            for j in range(3, d):
                v = particles[i, j] + rng.standard_normal() * walk_std[j - 3]
                out[i, j] = _wrap(v) if angle_mask[j] else v
    return out


@numba.njit(cache=True)
def cameras_log_likelihood(particles: FloatArray, camera_offsets: NDArray[np.int64],
                           detections: FloatArray, f: FloatArray, skew: FloatArray,
                           cx: FloatArray, cy: FloatArray, width: FloatArray, height: FloatArray,
                           heights: FloatArray, info: FloatArray, log_norm: FloatArray
                           ) -> FloatArray:
    """Eq. 15-16 for the cameras that saw the robot: log-likelihood ``(N,)``.

    For the c seen cameras: camera_offsets ``(c,)`` column of each camera's x in the state;
    detections ``(c, 2)`` px; intrinsics f, skew, cx, cy, image width/height ``(c,)`` px;
    heights ``(c,)`` m; info ``(c, 2, 2)`` inverse pixel covariances; log_norm ``(c,)`` =
    ``-0.5 logdet(cov) - log(2 pi)``. Same formulas as :func:`models.project` and
    :func:`models.pixel_log_likelihood` (a point behind the camera scores an image-sized
    residual).
    """
    n = particles.shape[0]
    out = np.zeros(n)
    for i in range(n):
        rx, ry = particles[i, 0], particles[i, 1]
        total = 0.0
        for k in range(camera_offsets.shape[0]):
            o = camera_offsets[k]
            dx = rx - particles[i, o]
            dy = ry - particles[i, o + 1]
            cp, sp = math.cos(particles[i, o + 2]), math.sin(particles[i, o + 2])
            x_cam = sp * dx - cp * dy
            z_cam = cp * dx + sp * dy
            y_cam = heights[k]
            safe = 1e-9 if abs(z_cam) < 1e-9 else z_cam
            u = (f[k] * x_cam + skew[k] * y_cam) / safe + cx[k]
            v = f[k] * y_cam / safe + cy[k]
            if z_cam <= MIN_DEPTH:
                r0, r1 = width[k], height[k]
            else:
                r0, r1 = u - detections[k, 0], v - detections[k, 1]
            maha = (r0 * r0 * info[k, 0, 0] + 2.0 * r0 * r1 * info[k, 0, 1]
                    + r1 * r1 * info[k, 1, 1])
            total += -0.5 * maha + log_norm[k]
        out[i] = total
    return out


@numba.njit(cache=True)
def weighted_moments(particles: FloatArray, weights: FloatArray, angle_mask: NDArray[np.bool_],
                     block_end: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
    """Eq. 17 and the spread: weighted mean ``(D,)`` (circular at angle columns) and the
    weighted covariance ``(D, D)`` of the deviations (wrapped at angle columns), in two passes.
    weights ``(N,)`` normalized. Only entries (a, b) with ``a <= b < block_end[a]`` (and their
    mirror) are accumulated: block_end ``(D,)`` is the end column of a's block (robot, each
    camera, ...); pass ``D`` everywhere for the full covariance. Other entries are 0."""
    n, d = particles.shape
    mean = np.zeros(d)
    sin_sum = np.zeros(d)
    cos_sum = np.zeros(d)
    for i in range(n):
        w = weights[i]
        for j in range(d):
            if angle_mask[j]:
                sin_sum[j] += w * math.sin(particles[i, j])
                cos_sum[j] += w * math.cos(particles[i, j])
            else:
                mean[j] += w * particles[i, j]
    for j in range(d):
        if angle_mask[j]:
            mean[j] = math.atan2(sin_sum[j], cos_sum[j])
    cov = np.zeros((d, d))
    dev = np.empty(d)
    for i in range(n):
        w = weights[i]
        for j in range(d):
            e = particles[i, j] - mean[j]
            dev[j] = _wrap(e) if angle_mask[j] else e
        for a in range(d):
            wa = w * dev[a]
            for b in range(a, block_end[a]):
                cov[a, b] += wa * dev[b]
    for a in range(d):
        for b in range(a):
            cov[a, b] = cov[b, a]
    return mean, cov


def log_norms(covariances: FloatArray) -> FloatArray:
    """``-0.5 logdet(cov) - log(2 pi)`` per 2x2 pixel covariance ``(c, 2, 2)`` -> ``(c,)``."""
    _, logdet = np.linalg.slogdet(covariances)
    return -0.5 * logdet - LOG_2PI
