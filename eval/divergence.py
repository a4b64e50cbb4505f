"""Divergence: whether a run's estimate has left the support of its own data.

Ground truth says how wrong an estimate is; it cannot say whether the estimator lost track, and
real recordings have none. The measurements can: an estimate that still explains its data
predicts each detection to within a few pixel sigmas and each range to within a few range
sigmas, while one that diverged (cameras metres away, a warped map, the robot behind a camera)
predicts many of them tens to hundreds of sigmas off. So:

- the **normalized residual** of a detection of camera i at frame k is the Mahalanobis norm
  ``sqrt(r^T S^-1 r)`` of ``r = project(robot[k], camera_i) - detection`` (px) under the
  recording's pixel covariance S (px^2), through the shared model's pixel likelihood
  (:func:`slacbench.core.models.pixel_log_likelihood`: a prediction behind the camera counts
  as a residual the size of the image). ``project`` is the planar model's, or for 6-DOF
  cameras :func:`slacbench.core.models.project6` through the camera's lens (distortion
  included; :func:`slacbench.core.models.cameras6_log_likelihood`: a direction beyond the
  lens's fold radius counts as behind the camera); that of a range is ``|predict_range(robot[k],
  beacon_j, calibration) - range| / sigma`` (:func:`slacbench.core.models.predict_range`);
- the sensors are the estimate's **final** ones (after the last update) and the robot the
  estimated pose at each frame, over every frame: a smoother's own fit, and for a filter its
  final map against the path it reported. A filter whose map drifted or warped while each
  update still fitted the frame at hand (the plain EKF on a 30 x 20 m hall: per-frame residuals
  of 2.5 sigmas, cameras 1.8-63 m off on seed 0) fails here, because its final cameras no longer explain
  where it put the robot at the start;
- the **residual statistic** (:func:`residual_p75`) is the upper quartile (75th percentile)
  of those over every detection and range. A quantile ignores a few outlier detections and the
  frames before the sensors converged (up to a quarter of the measurements), yet sees a map
  that explains only part of the run: a warped map fits the frames near where it drifted and
  fails elsewhere, which moves the median less than the upper quartile (measured: the plain
  EKF on the hall above has medians of 2.3-15 sigmas, upper quartiles of 9-37). A consistent
  estimate gives about 1.7 (the 75th percentile of a chi with two degrees of freedom is 1.67,
  with one 1.15);
- a run has **diverged** (:func:`diverged`) when that statistic exceeds
  :data:`DIVERGED_RESIDUAL` or the estimate holds a NaN or infinite pose.

Only what the estimator claims to fit is judged: detections when it uses cameras and estimates
them, ranges when it uses ranges and reports beacons (with its range calibration, else the
prior's). Dead reckoning and laser localization leave the cameras at their hand-measured priors
without using them: they have no statistic (NaN) and diverge only by a non-finite estimate.

The threshold is measured (``residual_p75`` in sigmas; seeds 0-2 unless said):

- good runs stay at 0.5-2.8: gtsam-batch and gtsam-isam2 1.5-1.8 on paper-3cam, hall-5cam,
  tiny-2cam and sparse-overlap, 1.1-1.2 on beacons-4, 0.5-0.7 with MOG2 detections from
  rendered images (their centroids are less noisy than the 2 px assumed); rbpf 1.1-2.2; sir
  (default) 1.9-2.3; beacon-localization 1.1; the plain EKF's good runs 1.1-2.8; with 6-DOF
  cameras through distorting lenses the same: gtsam-batch (dead-reckoning start) 1.58-1.70 on
  ceiling-4cam (seeds 0-4) and 1.57-1.67 on mixed-6cam, the EKF 2.0-2.9 on ceiling-4cam;
- diverged runs reach 9-37: the plain EKF on a 30 x 20 m hall with 24 wall cameras and a 300 s
  lawnmower drive, seeds 0-3, cameras 5-24 m off: 37, 9.2, 9.3, 24; sir at 2,000 particles on
  tiny-2cam (seed 0 of the regression subset, a camera 23 deg off): 24;
- between them, runs that failed by ground truth without losing their data entirely: the
  plain EKF on paper-3cam seed 0 (cameras 3.8 m off, flagged at 8.0), on sparse-overlap
  seed 2 (1.1 m, 4.0) and on paper-3cam with MOG2 detections seed 0 (2.6 m, 6.0); sir
  (default) on ceiling-4cam seed 0 (aligned camera errors 13 times the bound in position, 23 in
  rotation: 5.0, not flagged).

:data:`DIVERGED_RESIDUAL` = 6 leaves a factor 2 above the good runs and 1.5 below the
diverged ones.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from slacbench.core import models

if TYPE_CHECKING:
    from slacbench.core.recording import Recording
    from slacbench.estimators.base import Estimate

FloatArray = NDArray[np.float64]

#: Percentile of the normalized residuals that is the residual statistic.
QUANTILE = 75.0
#: Residual statistic (sigmas) above which a run counts as diverged.
DIVERGED_RESIDUAL = 6.0
#: Measurement kinds (``Estimator.uses``) whose residuals are judged.
JUDGED = ("cameras", "ranges")


def camera_residuals(recording: Recording, estimate: Estimate) -> FloatArray:
    """Normalized residuals (sigmas) ``(M,)`` of every detection under the final cameras and
    the robot pose of its frame, through the planar model (:func:`slacbench.core.models.project`)
    or the 6-DOF one (:func:`slacbench.core.models.cameras6_log_likelihood` over ``project6``,
    lens distortion included) as the recording's cameras are. Empty without cameras in the
    recording or in the estimate. Where the rig has a blob table (people in view), a camera
    frame's residual is that of its blob nearest the estimate's prediction: the detection
    (the largest blob) is often a person, which no estimate should explain.
    """
    rig = recording.cameras
    if rig is None or estimate.cameras is None or rig.n == 0:
        return np.zeros(0)
    robot = np.asarray(estimate.robot, dtype=float)
    final = np.asarray(estimate.cameras, dtype=float)[-1]
    out = []
    for i in range(rig.n):
        if rig.blobs is None:
            frames = np.flatnonzero(rig.detected[:, i])
            measured = rig.detections[frames, i]
        else:
            mine = rig.blobs.camera == i
            frames, measured = rig.blobs.frame[mine], rig.blobs.pixel[mine]
        if frames.size == 0:
            continue
        intrinsics: models.CameraIntrinsics | models.LensIntrinsics
        # measured is (M, 2): the likelihoods broadcast its residual row by row
        if rig.camera_dim == 6:
            assert rig.point_height is not None  # a 6-DOF rig always has it
            intrinsics = rig.lenses[i]
            loglik = models.cameras6_log_likelihood(
                robot[frames], final[i:i + 1], measured[None], np.ones(1, dtype=bool),
                (intrinsics,), rig.point_height, rig.pixel_cov[i:i + 1])
        else:
            intrinsics = rig.intrinsics[i]
            pixels, depth, _ = models.project(robot[frames], final[i], intrinsics, rig.heights[i])
            loglik = models.pixel_log_likelihood(pixels, depth, measured, rig.pixel_cov[i],
                                                 intrinsics)
        # the Mahalanobis distance is what the log-likelihood loses below its peak (residual 0)
        peak = models.pixel_log_likelihood(measured[:1], np.ones(1), measured[0],
                                           rig.pixel_cov[i], intrinsics)
        sigmas = np.sqrt(np.maximum(2.0 * (peak - loglik), 0.0))
        if rig.blobs is not None:  # blobs are sorted by frame: the best of each frame's
            starts = np.flatnonzero(np.r_[True, np.diff(frames) > 0])
            sigmas = np.minimum.reduceat(sigmas, starts)
        out.append(sigmas)
    return np.concatenate(out) if out else np.zeros(0)


def range_residuals(recording: Recording, estimate: Estimate) -> FloatArray:
    """Normalized residuals ``|predicted - measured| / sigma`` ``(M,)`` of every range under
    the final beacons and range calibration (the prior's where the estimate has none) and the
    robot pose of its frame. Empty without ranges in the recording or beacons in the estimate.
    """
    ranges = recording.ranges
    if ranges is None or estimate.beacons is None or ranges.value.size == 0:
        return np.zeros(0)
    robot = np.asarray(estimate.robot, dtype=float)[ranges.frame]
    beacons = np.asarray(estimate.beacons, dtype=float)[-1][ranges.beacon]
    groups = recording.prior.range_calibration_mean.shape[0]
    if groups == 0:
        calibration = np.broadcast_to([1.0, 0.0], (ranges.value.size, 2))
    else:
        group = np.zeros_like(ranges.beacon) if groups == 1 else ranges.beacon
        cal = estimate.range_calibration
        final = (np.asarray(cal, dtype=float)[-1]
                 if cal is not None and np.asarray(cal).shape[1:] == (groups, 2)
                 else recording.prior.range_calibration_mean)
        calibration = final[group]
    predicted = models.predict_range(robot, beacons, calibration, ranges.antenna)
    return np.abs(predicted - ranges.value) / ranges.sigma


def residual_p75(recording: Recording, estimate: Estimate,
                    uses: Collection[str] = JUDGED) -> float:
    """The :data:`QUANTILE` percentile of the normalized residuals (sigmas) of the run's
    detections and ranges (module docstring). uses: the measurement kinds the estimator uses
    (``Estimator.uses``), whose residuals alone are judged. NaN without any residual to judge
    or when the estimate is not finite."""
    parts = [np.zeros(0)]
    if "cameras" in uses:
        parts.append(camera_residuals(recording, estimate))
    if "ranges" in uses:
        parts.append(range_residuals(recording, estimate))
    values = np.concatenate(parts)
    if values.size == 0 or not np.all(np.isfinite(values)):
        return math.nan
    return float(np.percentile(values, QUANTILE))


def finite_estimate(estimate: Estimate) -> bool:
    """True when every pose of the estimate (robot, cameras, beacons, calibration) is finite."""
    parts = (estimate.robot, estimate.cameras, estimate.beacons, estimate.range_calibration)
    return all(p is None or bool(np.all(np.isfinite(np.asarray(p, dtype=float)))) for p in parts)


def diverged(residual: float, estimate: Estimate) -> bool:
    """True when the run diverged: the estimate is not finite, or its residual statistic
    (:func:`residual_p75`, NaN when there is nothing to judge) exceeds
    :data:`DIVERGED_RESIDUAL`."""
    return not finite_estimate(estimate) or (math.isfinite(residual)
                                             and residual > DIVERGED_RESIDUAL)


def divergence_reason(residual: object) -> str:
    """Why a diverged run counts as diverged, in words, from its ``residual_p75`` metric
    (a number; anything else, or NaN, means the estimate was not finite)."""
    if isinstance(residual, (int, float)) and math.isfinite(residual) \
            and residual > DIVERGED_RESIDUAL:
        return (f"normalized residuals' upper quartile {residual:.3g} sigmas > "
                f"{DIVERGED_RESIDUAL:g} (residual_p75)")
    return "a NaN or infinite estimate"
