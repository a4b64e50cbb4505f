"""Range-only initialization of unknown beacons, for estimators that need a unimodal start.

After one range a beacon is anywhere on a circle; after ranges from a straight stretch of path
it is at one of two mirror positions. A particle filter can carry that multimodality, an EKF or
a Gauss-Newton smoother cannot: they need a starting point near the right mode. This module
gives one, honestly, from the data an online estimator would see first:

1. Dead-reckon the robot from the prior start pose with the odometry (no ground truth).
2. For each beacon take its earliest ranges, converted to distances with the prior range
   calibration (scale, offset), paired with the dead-reckoned antenna positions.
3. Trilaterate: evaluate the range residual cost on a grid covering every point within the
   largest range of the path, keep the best cell, refine it by Gauss-Newton with a Huber loss.
4. Accept when the solution is unique -- no other local minimum farther than
   ``ambiguity_distance`` has a cost within ``ambiguity_chi2`` (in units of the range variance)
   of the best -- and the path segment spans at least ``min_spread`` across its narrow
   direction. Otherwise take more ranges (the window grows by ``growth``) up to ``max_window``
   seconds after the beacon was first heard.

The covariance returned is the least-squares one, ``sigma^2 (J^T J)^-1`` scaled up by the fit's
reduced chi-square when that exceeds one, plus the effect of the errors the fit cannot see and
that do not average out over many ranges: a one-sigma error of the prior range scale (scale std
times each range) and offset, and a dead-reckoning drift of ``drift_per_m`` times the distance
driven, each propagated through the least-squares gain ``(J^T J)^-1 J^T``. Far beacons seen
from a short stretch of path thus get the wide covariance their lever arm deserves. A beacon
never heard keeps its prior; an ambiguous one gets its best mode with a covariance that spans
both modes.

A filter that calls this at frame 0 looks ahead by the window (at most ``max_window`` s of each
beacon's first ranges); that is the documented price of a unimodal start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from slacbench.core.errors import InputError
from slacbench.core.models import integrate_odometry, se2_compose
from slacbench.core.recording import Recording
from slacbench.core.settings import Settings, setting

FloatArray = NDArray[np.float64]


class RangeInitError(InputError):
    """The initializer was given unusable input."""


@dataclass(frozen=True)
class RangeInitConfig(Settings):
    """Settings of :func:`initialize_beacons`, each declared with its unit, bounds and doc.

    The default ``drift_per_m`` of 0.05 is a few times the long-run drift of the Plaza
    odometry (final error 1.5-2 % of the distance driven), because over the first minute the
    heading error's lever arm dominates.
    """

    settings_error: ClassVar[type[InputError]] = RangeInitError

    min_ranges: int = setting(10, low=3,
                              doc="ranges of a beacon used at least (two unknowns and a check)")
    growth: float = setting(1.5, unit="1", low=1, low_open=True,
                            doc="factor by which the window grows while the solution is not unique")
    max_window: float = setting(
        120.0, unit="s", low=0, low_open=True,
        doc="time after a beacon is first heard beyond which no range is used (dead reckoning "
        "drifts)")
    min_spread: float = setting(
        1.0, unit="m", low=0, low_open=True,
        doc="the path's narrow extent needed (smaller singular value of the centred positions "
        "/ sqrt(n))")
    grid_step: float = setting(1.0, unit="m", low=0, low_open=True,
                               doc="resolution of the coarse search")
    huber: float = setting(3.0, unit="1", low=0, low_open=True,
                           doc="residual (in range stds) where the loss turns linear")
    ambiguity_chi2: float = setting(25.0, unit="1", low=0, low_open=True,
                                    doc="cost gap (in range variances) a second mode must exceed")
    ambiguity_distance: float = setting(
        5.0, unit="m", low=0, low_open=True,
        doc="how far a second minimum must be to count as another mode")
    drift_per_m: float = setting(
        0.05, unit="m/m", low=0,
        doc="dead-reckoning drift assumed per metre driven, inflating the covariance")


@dataclass(frozen=True)
class Trilateration:
    """One beacon's trilateration: position ``(2,)`` m, covariance ``(2, 2)`` m^2, number of
    ranges used, residual std (m), whether a single mode was found, and the cost gap to the
    best other mode (in range variances; inf when none)."""

    position: FloatArray
    covariance: FloatArray
    n_ranges: int
    residual_std: float
    unique: bool
    mode_gap: float


def _huber_weights(r: FloatArray, scale: float) -> FloatArray:
    a = np.abs(r)
    return np.where(a <= scale, 1.0, scale / np.maximum(a, 1e-12))


def _cost_grid(points: FloatArray, distances: FloatArray, sigma: float, huber: float,
               step: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Huber cost (in range variances) on a grid; returns xs ``(X,)``, ys ``(Y,)``, cost ``(Y, X)``."""
    reach = float(distances.max()) + 2 * step
    lo = points.min(axis=0) - reach
    hi = points.max(axis=0) + reach
    xs = np.arange(lo[0], hi[0] + step, step)
    ys = np.arange(lo[1], hi[1] + step, step)
    cost = np.zeros((ys.size, xs.size))
    c = huber
    for p, d in zip(points, distances, strict=True):
        dist = np.hypot(xs[None, :] - p[0], ys[:, None] - p[1])
        a = np.abs(dist - d) / sigma
        cost += np.where(a <= c, a**2, 2 * c * a - c**2)
    return xs, ys, cost


def _local_minima(cost: FloatArray) -> NDArray[np.int64]:
    """Flat indices of the grid cells no higher than their 8 neighbours, best first."""
    padded = np.pad(cost, 1, constant_values=np.inf)
    centre = padded[1:-1, 1:-1]
    is_min = np.ones_like(centre, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                is_min &= centre <= padded[1 + dy:padded.shape[0] - 1 + dy,
                                           1 + dx:padded.shape[1] - 1 + dx]
    idx = np.flatnonzero(is_min)
    return idx[np.argsort(cost.ravel()[idx])]


def _refine(points: FloatArray, distances: FloatArray, start: FloatArray, sigma: float,
            huber: float, iterations: int = 20) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Huber-weighted Gauss-Newton from ``start``: position ``(2,)``, J^T W J ``(2, 2)``,
    residuals ``(n,)`` m."""
    b = np.array(start, dtype=float)
    info = np.eye(2)
    for _ in range(iterations):
        diff = b[None, :] - points
        dist = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)
        r = dist - distances
        jac = diff / dist[:, None]
        w = _huber_weights(r / sigma, huber)
        info = (jac * w[:, None]).T @ jac
        grad = (jac * w[:, None]).T @ r
        try:
            delta = -np.linalg.solve(info + 1e-9 * np.eye(2), grad)
        except np.linalg.LinAlgError:
            break
        b = b + delta
        if np.hypot(delta[0], delta[1]) < 1e-6:
            break
    diff = b[None, :] - points
    dist = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)
    jac = diff / dist[:, None]
    info = jac.T @ jac
    return b, info, dist - distances


def trilaterate(points: FloatArray, distances: FloatArray, sigma: float,
                config: RangeInitConfig | None = None,
                systematic: FloatArray | None = None) -> Trilateration:
    """Locate a beacon from distances ``(n,)`` (m) measured at points ``(n, 2)`` (m).

    sigma: the assumed distance noise std (m), used for the mode search and the Huber loss.
    systematic: ``(k, n)`` m, k patterns of one-sigma range errors shared by all ranges (a
    calibration error, a drift of the positions), propagated into the covariance. The global minimum is
    found on a grid, so no start point is needed; ``unique`` says whether a second mode is
    ruled out (see the module docstring).
    """
    cfg = config or RangeInitConfig()
    pts = np.asarray(points, dtype=float)
    d = np.asarray(distances, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or d.shape != (pts.shape[0],):
        raise RangeInitError("trilaterate needs points (n, 2) and distances (n,)")
    if pts.shape[0] < 3:
        raise RangeInitError("trilaterate needs at least three ranges")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(d)) and sigma > 0):
        raise RangeInitError("trilaterate needs finite points, distances and a positive sigma")
    xs, ys, cost = _cost_grid(pts, np.maximum(d, 0.0), sigma, cfg.huber, cfg.grid_step)
    minima = _local_minima(cost)
    candidates: list[tuple[float, FloatArray, FloatArray, FloatArray]] = []
    for flat in minima[:6]:
        iy, ix = np.unravel_index(flat, cost.shape)
        b, info, res = _refine(pts, d, np.array([xs[ix], ys[iy]]), sigma, cfg.huber)
        a = np.abs(res) / sigma
        c = float(np.sum(np.where(a <= cfg.huber, a**2, 2 * cfg.huber * a - cfg.huber**2)))
        candidates.append((c, b, info, res))
    candidates.sort(key=lambda t: t[0])
    best_cost, best, info, res = candidates[0]
    others = [c for c, b, _, _ in candidates[1:]
              if np.hypot(*(b - best)) > cfg.ambiguity_distance]
    gap = (min(others) - best_cost) if others else float("inf")
    centred = pts - pts.mean(axis=0)
    spread = float(np.linalg.svd(centred, compute_uv=False)[-1] / np.sqrt(pts.shape[0]))
    unique = gap > cfg.ambiguity_chi2 and spread >= cfg.min_spread
    n = pts.shape[0]
    resid_std = float(np.sqrt(np.sum(res**2) / max(n - 2, 1)))
    diff = best[None, :] - pts
    jac = diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)[:, None]
    chi2 = float(np.sum(res**2)) / sigma**2 / max(n - 2, 1)
    try:
        info_inv = np.linalg.inv(jac.T @ jac)
        cov = max(1.0, chi2) * sigma**2 * info_inv
        if systematic is not None:
            # Systematic range errors do not average out: propagate each error pattern ``a``
            # (n,) through the least-squares gain, cov += (G a)(G a)^T.
            gain = info_inv @ jac.T
            for pattern in np.atleast_2d(np.asarray(systematic, dtype=float)):
                shift = gain @ pattern
                cov = cov + np.outer(shift, shift)
    except np.linalg.LinAlgError:
        cov = np.eye(2) * float(d.max()) ** 2
    if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() <= 0:
        cov = np.eye(2) * float(d.max()) ** 2
    if others and not unique:
        # Cover the rival mode too: an estimator started here must be free to move there.
        rival = min(((c, b) for c, b, _, _ in candidates[1:]
                     if np.hypot(*(b - best)) > cfg.ambiguity_distance), key=lambda t: t[0])[1]
        sep = rival - best
        cov = cov + np.outer(sep, sep)
    return Trilateration(position=best, covariance=0.5 * (cov + cov.T), n_ranges=n,
                         residual_std=resid_std, unique=bool(unique), mode_gap=float(gap))


def antenna_track(recording: Recording) -> FloatArray:
    """Dead-reckoned antenna positions ``(T, 2)`` (m) from the prior start pose and odometry."""
    poses = integrate_odometry(recording.prior.robot_mean, recording.odometry)
    ant = np.zeros(3)
    if recording.ranges is not None:
        ant[:2] = recording.ranges.antenna
    return se2_compose(poses, ant)[:, :2]


def initialize_beacon_modes(recording: Recording,
                            config: RangeInitConfig | None = None) -> list[Trilateration | None]:
    """Per-beacon :class:`Trilateration` (None for a beacon never heard), see the module doc."""
    cfg = config or RangeInitConfig()
    rm = recording.ranges
    if rm is None:
        return []
    track = antenna_track(recording)
    dist_driven = np.concatenate([[0.0], np.cumsum(np.hypot(recording.odometry[1:, 0],
                                                            recording.odometry[1:, 1]))])
    if recording.prior.range_calibration_mean.shape[0]:
        groups = recording.prior.range_calibration_mean
        group_cov = recording.prior.range_calibration_cov
    else:
        groups = np.array([[1.0, 0.0]])
        group_cov = np.zeros((1, 2, 2))
    times = recording.timestamps
    out: list[Trilateration | None] = []
    for j in range(rm.n_beacons):
        rows = np.flatnonzero(rm.beacon == j)
        if rows.size < 3:
            out.append(None)
            continue
        g = 0 if groups.shape[0] == 1 else j
        scale, offset = groups[g]
        frames = rm.frame[rows]
        dists = (rm.value[rows] - offset) / scale
        scale_std = float(np.sqrt(group_cov[g][0, 0]))
        offset_std = float(np.sqrt(group_cov[g][1, 1]))
        # One-sigma error patterns the fit cannot see: calibration errors shift every range;
        # dead-reckoning drift (growing with the distance driven) lengthens or shortens them.
        driven = cfg.drift_per_m * dist_driven[frames]
        systematic = [scale_std * dists, offset_std * np.ones_like(dists), driven]
        t_first = times[frames[0]]
        within = int(np.searchsorted(times[frames], t_first + cfg.max_window, side="right"))
        n = min(cfg.min_ranges, rows.size)
        result: Trilateration | None = None
        while True:
            use = min(n, max(within, 3))
            result = trilaterate(track[frames[:use]], dists[:use], rm.sigma, cfg,
                                 systematic=np.array([a[:use] for a in systematic]))
            if result.unique or use >= within:
                break
            n = int(np.ceil(n * cfg.growth))
        out.append(result)
    return out


def initialize_beacons(recording: Recording, config: RangeInitConfig | None = None
                       ) -> tuple[FloatArray, FloatArray]:
    """Beacon means ``(m, 2)`` (m) and covariances ``(m, 2, 2)`` (m^2) for an estimator's start.

    Beacons never heard (fewer than three ranges) keep the recording's prior.
    """
    rm = recording.ranges
    if rm is None:
        raise RangeInitError("the recording has no range measurements")
    mean = np.array(recording.prior.beacon_mean, dtype=float)
    cov = np.array(recording.prior.beacon_cov, dtype=float)
    for j, tri in enumerate(initialize_beacon_modes(recording, config)):
        if tri is not None:
            mean[j] = tri.position
            cov[j] = tri.covariance
    return mean, cov


#: How many times smaller a beacon prior's standard deviation must be than the range fit's for
#: the prior to be kept as the start (see :func:`range_initial_guess`).
SURVEY_FACTOR = 10.0


def range_initial_guess(recording: Recording) -> tuple[FloatArray, FloatArray] | None:
    """Beacon means ``(m, 2)`` and covariances ``(m, 2, 2)`` (m, m^2) from the range-only
    initializer, or None for a recording without ranges or beacons.

    A beacon whose prior is far tighter than the initializer's fit (a survey: its standard
    deviation :data:`SURVEY_FACTOR` times smaller or less) keeps its prior mean and covariance:
    the fit would throw that information away. A looser prior (a tape-measured 1 m) is
    replaced, because the fit's covariance is deliberately conservative (drift, calibration)
    and its mean is usually the better start.
    """
    if recording.ranges is None or not recording.n_beacons:
        return None
    mean, cov = initialize_beacons(recording)
    prior = recording.prior
    surveyed = (np.trace(prior.beacon_cov, axis1=1, axis2=2) * SURVEY_FACTOR**2
                < np.trace(cov, axis1=1, axis2=2))
    return (np.where(surveyed[:, None], prior.beacon_mean, mean),
            np.where(surveyed[:, None, None], prior.beacon_cov, cov))
