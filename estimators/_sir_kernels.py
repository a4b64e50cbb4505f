"""Compiled (numba) loops for the SIR's hot path, with exactly the formulas of models.py.

Each kernel is the loop form of a :mod:`slacbench.core.models` function (or of a numpy expression in
:mod:`slacbench.estimators.sir`) and draws its random numbers from the same ``numpy.random.Generator``
in the same order, so the compiled filter and the numpy filter give the same particles up to
floating-point rounding; ``tests/unit/test_sir.py`` checks every kernel against its reference to
1e-12. Rows are particles: ``(N, D)`` joint states ``[robot(3), camera_1(3) ..., ...]``.
Nothing is modified in place; every kernel returns new arrays.

Passes over the particle array can run on numba's threads (``prange``; ``threads``: 1 the
calling thread only, 0 all of numba's threads, k up to k), split into ``CHUNKS`` fixed row
ranges whatever the thread count: a row's numbers never depend on which thread computed it,
and every sum is taken chunk by chunk and the chunks' sums added in chunk order, so the same
inputs give the same bits on 1 thread or 16. Random numbers are drawn on the calling thread,
in the order of the reference, before the threaded pass that uses them. Arrays smaller than
``PARALLEL_MIN_ENTRIES`` run on the calling thread alone (the same chunks, so the same
numbers): waking threads costs more than such a pass.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import LOG_2PI, MIN_DEPTH

# Numba's OpenMP threads spin between passes by default; on a shared or oversubscribed machine
# the spinning threads take the cores the working ones wait for (a 200k-particle cycle measured
# 2.3x slower than on one thread). Waiting threads sleep instead unless the user chose a policy;
# read when numba starts its threads, at the first threaded pass.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_TWO_PI = 2.0 * math.pi

#: Fixed row ranges of every threaded pass (more chunks than threads, for load balance).
CHUNKS = 64
#: Particle-array entries (N x D) from which a pass uses more than the calling thread.
PARALLEL_MIN_ENTRIES = 1 << 18

#: Columns of a camera table (:func:`camera_table`), one row per camera that saw the robot.
(_F, _SKEW, _CX, _CY, _WIDTH, _HEIGHT, _Y_CAM, _INFO_UU, _INFO_UV, _INFO_VV, _LOG_NORM,
 _DET_U, _DET_V) = range(13)


@numba.njit(cache=True, inline="never")
def _wrap_far(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


@numba.njit(cache=True, inline="always")
def _wrap(a: float) -> float:
    # models.wrap_angle: (a + pi) mod 2 pi - pi. Angles in range or one turn out (every sum or
    # difference of two wrapped angles) take a branch; only the rest call the float modulo,
    # out of line: inlined, it keeps the compiler from optimizing the whole loop around it
    # (3x slower moments). Results differ from the modulo form by at most one rounding of pi.
    if -math.pi <= a < math.pi:
        return a
    if math.pi <= a < 3.0 * math.pi:
        return a - _TWO_PI
    if -3.0 * math.pi <= a < -math.pi:
        return a + _TWO_PI
    return _wrap_far(a)


# Taylor coefficients of sin and cos to degree 15 / 16: for |d| <= _POLY_RANGE the truncation
# error is below 1e-16, and a polynomial costs a few multiply-adds against ~20 ns for a libm
# sin or cos. Particle clouds are concentrated, so nearly every angle is within that range of
# a reference angle.
_S3, _S5, _S7, _S9, _S11, _S13, _S15 = (-1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800,
                                        1 / 6227020800, -1 / 1307674368000)
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = (-1 / 2, 1 / 24, -1 / 720, 1 / 40320,
                                              -1 / 3628800, 1 / 479001600, -1 / 87178291200,
                                              1 / 20922789888000)
_POLY_RANGE = 0.75


@numba.njit(cache=True, inline="always")
def _sincos_poly(d: float) -> tuple[float, float]:
    """(sin d, cos d) by the polynomials, for |d| <= _POLY_RANGE."""
    d2 = d * d
    s = d * (1.0 + d2 * (_S3 + d2 * (_S5 + d2 * (_S7 + d2 * (_S9 + d2 * (_S11 + d2 * (
        _S13 + d2 * _S15)))))))
    c = 1.0 + d2 * (_C2 + d2 * (_C4 + d2 * (_C6 + d2 * (_C8 + d2 * (_C10 + d2 * (
        _C12 + d2 * (_C14 + d2 * _C16)))))))
    return s, c


@numba.njit(cache=True, inline="always")
def _sincos_offset(d: float) -> tuple[float, float]:
    """(sin d, cos d) for any d; a polynomial where |d| <= _POLY_RANGE."""
    if -_POLY_RANGE <= d <= _POLY_RANGE:
        return _sincos_poly(d)
    return math.sin(d), math.cos(d)


@numba.njit(cache=True, inline="always")
def _sincos_near(a: float, ref: float, sin_ref: float, cos_ref: float) -> tuple[float, float]:
    """(sin a, cos a) through the angle-sum identities about ``ref`` (sin/cos given)."""
    s, c = _sincos_offset(a - ref)
    return sin_ref * c + cos_ref * s, cos_ref * c - sin_ref * s


#: Rows per sub-block inside a chunk: the loops over a block's rows run column by column
#: (vectorized) on data that stays in the L1 cache.
_BLOCK = 256
# Fast-math flags of the sum loops only: reassociation lets the compiler vectorize a sum, which
# changes its rounding (not its determinism: the same code on the same rows gives the same
# bits). No flag that assumes away NaN or infinity.
_SUMS = {"reassoc", "contract", "nsz", "arcp"}


@numba.njit(cache=True, inline="always")
def _chunk_rows(n: int, chunk: int) -> tuple[int, int]:
    """Rows ``[start, stop)`` of chunk ``chunk`` of ``CHUNKS`` over n rows."""
    return chunk * n // CHUNKS, (chunk + 1) * n // CHUNKS


@contextmanager
def _threads_for(entries: int, threads: int) -> Iterator[None]:
    """Run the enclosed kernels on up to ``threads`` of numba's current thread count (0: all
    of them), and on the calling thread alone when the array is small."""
    previous = numba.get_num_threads()
    wanted = 1 if entries < PARALLEL_MIN_ENTRIES else min(threads or previous, previous)
    if wanted == previous:
        yield
        return
    numba.set_num_threads(wanted)
    try:
        yield
    finally:
        numba.set_num_threads(previous)


def _sized(entries: int, threads: int, kernel: Callable[..., Any], *args: Any) -> Any:
    with _threads_for(entries, threads):
        return kernel(*args)


# ----------------------------------------------------------------------------------------------
# Prediction and the camera likelihood (eq. 12-16), one pass over the rows
# ----------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _standard_normals(rng: np.random.Generator, n: int, d: int, walk: bool) -> FloatArray:
    """``(n, d)``: the motion's standard normals in columns 0-2 (drawn first, row by row), then,
    if ``walk``, the walk's in columns 3.. (row by row); without the walk those columns are
    left unset (the prediction overwrites them)."""
    out = np.empty((n, d))
    for i in range(n):
        for j in range(3):
            out[i, j] = rng.standard_normal()
    if walk:
        for i in range(n):
            for j in range(3, d):
                out[i, j] = rng.standard_normal()
    return out


@numba.njit(cache=True, inline="always")
def _move_row(particles: FloatArray, out: FloatArray, i: int, increment: FloatArray,
              increment_std: FloatArray, walk_std: FloatArray, walk: bool,
              walk_angles: IntArray, ref: float, sin_ref: float, cos_ref: float) -> None:
    """Row i of the prediction: ``out[i]`` holds the row's standard normals on entry and the
    moved state on return (the robot by the noisy increment, static columns walked or copied;
    walk_angles: the static angle columns, wrapped after the walk)."""
    d = particles.shape[1]
    ux = increment[0] + out[i, 0] * increment_std[0]
    uy = increment[1] + out[i, 1] * increment_std[1]
    ut = increment[2] + out[i, 2] * increment_std[2]
    x, y, t = particles[i, 0], particles[i, 1], particles[i, 2]
    s, c = _sincos_near(t, ref, sin_ref, cos_ref)
    out[i, 0] = x + c * ux - s * uy
    out[i, 1] = y + s * ux + c * uy
    out[i, 2] = _wrap(t + ut)
    if walk:
        # the walk over the contiguous row (vectorized), then the wrap at its angles
        for j in range(3, d):
            out[i, j] = particles[i, j] + out[i, j] * walk_std[j - 3]
        for j in walk_angles:
            out[i, j] = _wrap(out[i, j])
    else:
        for j in range(3, d):
            out[i, j] = particles[i, j]


@numba.njit(cache=True, inline="always")
def _camera_term(dx: float, dy: float, sp: float, cp: float, cam: tuple[float, ...]) -> float:
    """Eq. 16 of one camera (``cam``: its table row as a tuple) for a robot at (dx, dy) from
    it, its yaw's sine sp and cosine cp: models.project, then the pixel log-likelihood."""
    f, skew, cx, cy, width, height, y_cam, i_uu, i_uv, i_vv, log_norm, det_u, det_v = cam
    x_cam = sp * dx - cp * dy
    z_cam = cp * dx + sp * dy
    inv = 1.0 / (1e-9 if abs(z_cam) < 1e-9 else z_cam)
    u = (f * x_cam + skew * y_cam) * inv + cx
    v = f * y_cam * inv + cy
    if z_cam <= MIN_DEPTH:
        r0, r1 = width, height
    else:
        r0, r1 = u - det_u, v - det_v
    maha = r0 * r0 * i_uu + 2.0 * r0 * r1 * i_uv + r1 * r1 * i_vv
    return -0.5 * maha + log_norm


@numba.njit(cache=True, inline="always")
def _camera_row(table: FloatArray, k: int) -> tuple[float, ...]:
    return (table[k, _F], table[k, _SKEW], table[k, _CX], table[k, _CY], table[k, _WIDTH],
            table[k, _HEIGHT], table[k, _Y_CAM], table[k, _INFO_UU], table[k, _INFO_UV],
            table[k, _INFO_VV], table[k, _LOG_NORM], table[k, _DET_U], table[k, _DET_V])


@numba.njit(cache=True, fastmath=_SUMS)
def _within(angles: FloatArray, m: int, ref: float) -> bool:
    """Whether ``angles[:m]`` are all within _POLY_RANGE of ref (a maximum: exact)."""
    widest = 0.0
    for r in range(m):
        widest = max(widest, abs(angles[r] - ref))
    return widest <= _POLY_RANGE


@numba.njit(cache=True)
def _block_log_likelihood(particles: FloatArray, start: int, stop: int, offsets: IntArray,
                          table: FloatArray, ref: FloatArray, sin_ref: FloatArray,
                          cos_ref: FloatArray, out: FloatArray, scratch: FloatArray) -> None:
    """``out[start:stop]``: the log-likelihood of those rows, the cameras summed in order.

    The block's columns are copied into contiguous rows of ``scratch`` ``(6, _BLOCK)`` so that
    the loops over the rows vectorize; a camera whose yaws in the block are all near the
    reference takes the polynomial sine and cosine with no branch, which is what the
    per-angle choice of :func:`_sincos_offset` gives each of them."""
    m = stop - start
    rx, ry, cam_x, cam_y, yaw, total = (scratch[0], scratch[1], scratch[2], scratch[3],
                                        scratch[4], scratch[5])
    for r in range(m):
        rx[r] = particles[start + r, 0]
        ry[r] = particles[start + r, 1]
        total[r] = 0.0
    for k in range(offsets.shape[0]):
        o = offsets[k]
        for r in range(m):
            cam_x[r] = particles[start + r, o]
            cam_y[r] = particles[start + r, o + 1]
            yaw[r] = particles[start + r, o + 2]
        cam = _camera_row(table, k)  # scalars, so the loops keep them in registers
        a_ref, s_ref, c_ref = ref[k], sin_ref[k], cos_ref[k]
        if _within(yaw, m, a_ref):
            for r in range(m):
                s, c = _sincos_poly(yaw[r] - a_ref)
                sp, cp = s_ref * c + c_ref * s, c_ref * c - s_ref * s
                total[r] += _camera_term(rx[r] - cam_x[r], ry[r] - cam_y[r], sp, cp, cam)
        else:
            for r in range(m):
                sp, cp = _sincos_near(yaw[r], a_ref, s_ref, c_ref)
                total[r] += _camera_term(rx[r] - cam_x[r], ry[r] - cam_y[r], sp, cp, cam)
    for r in range(m):
        out[start + r] = total[r]


@numba.njit(cache=True)
def _yaw_references(particles: FloatArray, offsets: IntArray
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each camera's yaw in row 0 with its sine and cosine: the likelihood's sincos references."""
    c = offsets.shape[0]
    ref = np.empty(c)
    sin_ref = np.empty(c)
    cos_ref = np.empty(c)
    for k in range(c):
        ref[k] = particles[0, offsets[k] + 2]
        sin_ref[k], cos_ref[k] = math.sin(ref[k]), math.cos(ref[k])
    return ref, sin_ref, cos_ref


@numba.njit(cache=True, parallel=True)
def _predict_weigh(particles: FloatArray, normals: FloatArray, increment: FloatArray,
                   increment_std: FloatArray, walk_std: FloatArray, walk: bool,
                   walk_angles: IntArray, offsets: IntArray, table: FloatArray
                   ) -> tuple[FloatArray, FloatArray]:
    # One pass: each row is moved and, while it is in cache, weighed. ``normals`` (from
    # _standard_normals, owned by the caller's kernel) becomes the moved array.
    n = particles.shape[0]
    out = normals
    ll = np.zeros(n)
    if n == 0:
        return out, ll
    ref = particles[0, 2]
    sin_ref, cos_ref = math.sin(ref), math.cos(ref)
    # Row 0 first: its moved camera yaws are the likelihood's references.
    _move_row(particles, out, 0, increment, increment_std, walk_std, walk, walk_angles, ref,
              sin_ref, cos_ref)
    cam_ref, cam_sin, cam_cos = _yaw_references(out, offsets)
    for chunk in numba.prange(CHUNKS):
        start, stop = _chunk_rows(n, chunk)
        scratch = np.empty((6, _BLOCK))
        for block in range(start, stop, _BLOCK):
            end = min(block + _BLOCK, stop)
            for i in range(max(block, 1), end):
                _move_row(particles, out, i, increment, increment_std, walk_std, walk,
                          walk_angles, ref, sin_ref, cos_ref)
            # weighed while the block's rows are in cache
            _block_log_likelihood(out, block, end, offsets, table, cam_ref, cam_sin, cam_cos,
                                  ll, scratch)
    return out, ll


@numba.njit(cache=True, parallel=True)
def _log_likelihood(particles: FloatArray, offsets: IntArray, table: FloatArray) -> FloatArray:
    n = particles.shape[0]
    ll = np.zeros(n)
    if n == 0:
        return ll
    ref, sin_ref, cos_ref = _yaw_references(particles, offsets)
    for chunk in numba.prange(CHUNKS):
        start, stop = _chunk_rows(n, chunk)
        scratch = np.empty((6, _BLOCK))
        for block in range(start, stop, _BLOCK):
            _block_log_likelihood(particles, block, min(block + _BLOCK, stop), offsets, table,
                                  ref, sin_ref, cos_ref, ll, scratch)
    return ll


def predict(particles: FloatArray, increment: FloatArray, increment_std: FloatArray,
            walk_std: FloatArray, walk: bool, angle_mask: NDArray[np.bool_],
            rng: np.random.Generator, threads: int = 1) -> FloatArray:
    """Sampling step (eq. 12-13) for ``increment``-kind odometry noise: ``(N, D)`` -> ``(N, D)``.

    The robot part moves by ``increment + std * e`` (e standard normal, ``(N, 3)`` drawn first,
    row by row), as :func:`models.sample_motion`; if ``walk``, the static columns then get
    ``walk_std * e`` (``(N, D - 3)``, row by row) and angle columns are wrapped. increment (m, m,
    rad) and increment_std ``(3,)``; walk_std ``(D - 3,)``; angle_mask ``(D,)`` flags the angle
    columns (the robot's yaw and every camera's), wrapped after the walk.
    """
    moved, _ = predict_log_likelihood(particles, increment, increment_std, walk_std, walk,
                                      angle_mask, rng, np.zeros(0, dtype=np.int64),
                                      np.zeros((0, 13)), threads)
    return moved


def predict_log_likelihood(particles: FloatArray, increment: FloatArray,
                           increment_std: FloatArray, walk_std: FloatArray, walk: bool,
                           angle_mask: NDArray[np.bool_], rng: np.random.Generator,
                           offsets: IntArray, table: FloatArray, threads: int = 1
                           ) -> tuple[FloatArray, FloatArray]:
    """:func:`predict`, then :func:`cameras_log_likelihood` of the moved rows, in one pass:
    the moved particles ``(N, D)`` and their log-likelihood ``(N,)`` (0 with no cameras)."""
    n, d = particles.shape
    normals = _standard_normals(rng, n, d, walk)
    walk_angles = np.flatnonzero(angle_mask[3:]).astype(np.int64) + 3
    return _sized(n * d, threads, _predict_weigh, np.ascontiguousarray(particles), normals,
                  np.asarray(increment, dtype=np.float64), increment_std, walk_std, walk,
                  walk_angles, offsets, table)


def cameras_log_likelihood(particles: FloatArray, offsets: IntArray, table: FloatArray,
                           threads: int = 1) -> FloatArray:
    """Eq. 15-16 for the cameras that saw the robot: log-likelihood ``(N,)``.

    offsets ``(c,)``: the state column of each seen camera's x; table ``(c, 13)``: its
    intrinsics, height, inverse pixel covariance, log normalizer and detection
    (:func:`camera_table`). Same formulas as :func:`models.project` and
    :func:`models.pixel_log_likelihood` (a point behind the camera scores an image-sized
    residual).
    """
    p = np.ascontiguousarray(particles)
    return _sized(p.size, threads, _log_likelihood, p, offsets, table)


def camera_table(detections: FloatArray, f: FloatArray, skew: FloatArray, cx: FloatArray,
                 cy: FloatArray, width: FloatArray, height: FloatArray, heights: FloatArray,
                 covariances: FloatArray) -> FloatArray:
    """The ``(c, 13)`` table of :func:`cameras_log_likelihood` for c seen cameras: detections
    ``(c, 2)`` px; intrinsics f, skew, cx, cy, image width and height ``(c,)`` px; heights
    ``(c,)`` m; pixel covariances ``(c, 2, 2)`` px^2."""
    info = np.linalg.inv(covariances)
    return np.column_stack([f, skew, cx, cy, width, height, heights, info[:, 0, 0],
                            info[:, 0, 1], info[:, 1, 1], log_norms(covariances),
                            detections[:, 0], detections[:, 1]]).astype(np.float64)


def log_norms(covariances: FloatArray) -> FloatArray:
    """``-0.5 logdet(cov) - log(2 pi)`` per 2x2 pixel covariance ``(c, 2, 2)`` -> ``(c,)``."""
    _, logdet = np.linalg.slogdet(covariances)
    return -0.5 * logdet - LOG_2PI


# ----------------------------------------------------------------------------------------------
# Resampling's gather and the weighted moments (eq. 17)
# ----------------------------------------------------------------------------------------------


@numba.njit(cache=True, parallel=True)
def _gather(particles: FloatArray, indices: IntArray) -> FloatArray:
    m = indices.shape[0]
    d = particles.shape[1]
    out = np.empty((m, d))
    for chunk in numba.prange(CHUNKS):
        start, stop = _chunk_rows(m, chunk)
        for i in range(start, stop):
            src = indices[i]
            for j in range(d):
                out[i, j] = particles[src, j]
    return out


def gather(particles: FloatArray, indices: IntArray, threads: int = 1) -> FloatArray:
    """``particles[indices]``: rows ``(M, D)`` of particles ``(N, D)`` at indices ``(M,)``."""
    p = np.ascontiguousarray(particles)
    idx = np.asarray(indices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= p.shape[0]):
        raise IndexError("particle index out of range")
    return _sized(idx.shape[0] * p.shape[1], threads, _gather, p, idx)


@numba.njit(cache=True, fastmath=_SUMS)
def _deviation_block(particles: FloatArray, start: int, stop: int, centre: FloatArray,
                     angle_mask: NDArray[np.bool_], e: FloatArray) -> None:
    """``e[j, r]``: row start + r minus the centre, wrapped at angle columns (as _wrap)."""
    for j in range(particles.shape[1]):
        cj = centre[j]
        for r in range(stop - start):
            e[j, r] = particles[start + r, j] - cj
        if angle_mask[j]:
            far = False
            for r in range(stop - start):
                v = e[j, r]
                far |= (v >= 3.0 * math.pi) | (v < -3.0 * math.pi)
                e[j, r] = v - _TWO_PI if v >= math.pi else (v + _TWO_PI if v < -math.pi else v)
            if far:  # more than a turn away somewhere: the modulo, row by row
                for r in range(stop - start):
                    e[j, r] = _wrap(particles[start + r, j] - cj)


@numba.njit(cache=True, fastmath=_SUMS)
def _first_sums(e: FloatArray, w: FloatArray, start: int, m: int, j: int, angle: bool,
                mu: FloatArray, sin_sum: FloatArray, cos_sum: FloatArray) -> float:
    """Adds column j's sum w e (and, at an angle, sum w sin e, sum w cos e) over a block's m
    rows (weights from ``w[start]``); returns the block's largest |e| at an angle, else 0."""
    total = 0.0
    for r in range(m):
        total += w[start + r] * e[j, r]
    mu[j] += total
    if not angle:
        return 0.0
    widest = 0.0
    for r in range(m):
        widest = max(widest, abs(e[j, r]))
    sin_total = 0.0
    cos_total = 0.0
    if widest <= _POLY_RANGE:
        for r in range(m):
            sn, cs = _sincos_poly(e[j, r])
            sin_total += w[start + r] * sn
            cos_total += w[start + r] * cs
    else:
        for r in range(m):
            sn, cs = _sincos_offset(e[j, r])
            sin_total += w[start + r] * sn
            cos_total += w[start + r] * cs
    sin_sum[j] += sin_total
    cos_sum[j] += cos_total
    return widest


@numba.njit(cache=True, fastmath=_SUMS)
def _second_sums(e: FloatArray, w: FloatArray, start: int, m: int, block_end: IntArray,
                 second: FloatArray) -> None:
    """Adds sum w e_a e_b over a block's m rows for every in-block pair a <= b."""
    for a in range(e.shape[0]):
        for b in range(a, block_end[a]):
            total = 0.0
            for r in range(m):
                total += w[start + r] * e[a, r] * e[b, r]
            second[a, b] += total


@numba.njit(cache=True, parallel=True)
def _moments_about_reference(particles: FloatArray, weights: FloatArray,
                             angle_mask: NDArray[np.bool_], block_end: IntArray, ref: FloatArray
                             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, float]:
    # Per chunk: sum w e, sum w sin e, sum w cos e (angles), sum w e e^T (in-block), max |e|.
    n, d = particles.shape
    mu = np.zeros((CHUNKS, d))
    sin_sum = np.zeros((CHUNKS, d))
    cos_sum = np.zeros((CHUNKS, d))
    second = np.zeros((CHUNKS, d, d))
    widest = np.zeros(CHUNKS)
    for chunk in numba.prange(CHUNKS):
        start, stop = _chunk_rows(n, chunk)
        e = np.empty((d, _BLOCK))
        c_mu = np.zeros(d)
        c_sin = np.zeros(d)
        c_cos = np.zeros(d)
        c_second = np.zeros((d, d))
        c_widest = 0.0
        for block in range(start, stop, _BLOCK):
            end = min(block + _BLOCK, stop)
            _deviation_block(particles, block, end, ref, angle_mask, e)
            for j in range(d):
                c_widest = max(c_widest, _first_sums(e, weights, block, end - block, j,
                                                     angle_mask[j], c_mu, c_sin, c_cos))
            _second_sums(e, weights, block, end - block, block_end, c_second)
        mu[chunk] = c_mu
        sin_sum[chunk] = c_sin
        cos_sum[chunk] = c_cos
        second[chunk] = c_second
        widest[chunk] = c_widest
    # Chunk sums added in chunk order: the same bits whatever the thread count.
    total_mu = np.zeros(d)
    total_sin = np.zeros(d)
    total_cos = np.zeros(d)
    total_second = np.zeros((d, d))
    for chunk in range(CHUNKS):
        total_mu += mu[chunk]
        total_sin += sin_sum[chunk]
        total_cos += cos_sum[chunk]
        total_second += second[chunk]
    return total_mu, total_sin, total_cos, total_second, widest.max()


@numba.njit(cache=True, parallel=True)
def _second_moment_about(particles: FloatArray, weights: FloatArray,
                         angle_mask: NDArray[np.bool_], block_end: IntArray, centre: FloatArray
                         ) -> FloatArray:
    n, d = particles.shape
    second = np.zeros((CHUNKS, d, d))
    for chunk in numba.prange(CHUNKS):
        start, stop = _chunk_rows(n, chunk)
        e = np.empty((d, _BLOCK))
        c_second = np.zeros((d, d))
        for block in range(start, stop, _BLOCK):
            end = min(block + _BLOCK, stop)
            _deviation_block(particles, block, end, centre, angle_mask, e)
            _second_sums(e, weights, block, end - block, block_end, c_second)
        second[chunk] = c_second
    total = np.zeros((d, d))
    for chunk in range(CHUNKS):
        total += second[chunk]
    return total


def weighted_moments(particles: FloatArray, weights: FloatArray, angle_mask: NDArray[np.bool_],
                     block_end: IntArray, threads: int = 1) -> tuple[FloatArray, FloatArray]:
    """Eq. 17 and the spread: weighted mean ``(D,)`` (circular at angle columns) and the
    weighted covariance ``(D, D)`` of the deviations (wrapped at angle columns).
    weights ``(N,)`` normalized. Only entries (a, b) with ``a <= b < block_end[a]`` (and their
    mirror) are accumulated: block_end ``(D,)`` is the end column of a's block (robot, each
    camera, ...); pass ``D`` everywhere for the full covariance. Other entries are 0.

    One pass over the particles, about a reference state r (the first particle): with
    e = x - r (wrapped at angles), mu = sum w e, M = sum w e e^T and delta the mean's offset
    from r (mu for linear columns; atan2(sum w sin e, sum w cos e) at angles, the circular
    mean), the covariance about the mean is ``M - delta mu^T - mu delta^T + delta delta^T``.
    That holds when no deviation wraps differently about the mean than about r, which
    |e| + |delta| < pi guarantees; a wider cloud takes a second pass about the mean.
    """
    p = np.ascontiguousarray(particles)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    ends = np.asarray(block_end, dtype=np.int64)
    ref = p[0].copy()
    mu, sin_sum, cos_sum, second, widest = _sized(p.size, threads, _moments_about_reference, p,
                                                  w, angle_mask, ends, ref)
    delta = mu.copy()
    angles = np.flatnonzero(angle_mask)
    delta[angles] = np.arctan2(sin_sum[angles], cos_sum[angles])
    offset = float(np.max(np.abs(delta[angles]))) if angles.size else 0.0
    mean = ref + delta
    mean[angles] = _wrap_array(mean[angles])
    in_block = np.arange(p.shape[1])[None, :] < ends[:, None]
    in_block &= np.arange(p.shape[1])[None, :] >= np.arange(p.shape[1])[:, None]
    if widest + offset < math.pi:
        upper = second - np.outer(delta, mu) - np.outer(mu, delta) + np.outer(delta, delta)
    else:
        upper = _sized(p.size, threads, _second_moment_about, p, w, angle_mask, ends, mean)
    upper = np.where(in_block, upper, 0.0)
    cov = upper + np.triu(upper, 1).T
    return mean, cov


@numba.njit(cache=True)
def _wrap_array(a: FloatArray) -> FloatArray:
    out = np.empty_like(a)
    for j in range(a.shape[0]):
        out[j] = _wrap(a[j])
    return out
