"""Rao-Blackwellized particle filter (FastSLAM 2.0 style) for SLAC, ``rbpf``.

Particles sample the robot's planar pose only. Given a particle's robot path the sensors are
independent, so each particle carries a Gaussian per camera over its planar extrinsics
``[x, y, yaw]`` and, with range data, one Gaussian over every beacon position and the range
calibration together (the calibration groups couple the beacons). One update at frame k:

1. Proposal (FastSLAM 2.0): the motion prior ``x_{k-1} (+) u`` with the odometry covariance
   mapped through the motion Jacobian, combined in information form with each observed
   sensor's marginal measurement model (pixels or ranges linearized at the sensor's mean, its
   covariance added to the measurement noise), relinearized ``proposal_iterations`` times.
   The robot pose is drawn from that Gaussian. A frame without measurements draws from the
   motion model itself (:func:`models.sample_motion`).
2. Weight: the marginal likelihood of the frame's measurements under the linearized model
   (motion, sensor and measurement noise together), computed through the same information
   form so its cost is linear in the observed sensors. A particle whose camera mean puts the
   robot behind that camera gets the camera's pixel likelihood of a residual as large as the
   image (:func:`models.pixel_log_likelihood`) and leaves the camera unchanged; one whose
   innovation lies outside ``gate_probability`` of its predictive Gaussian takes the density
   at the gate and leaves that sensor unchanged too.
3. Sensor update: an iterated EKF per observed sensor with the sampled robot pose held fixed.
4. Resampling (:mod:`slacbench.estimators.resampling`) when the effective sample size drops
   below ``resample_threshold * N``.

6-DOF cameras (``[x, y, z, roll, pitch, yaw]``, :func:`models.project6`): a particle's camera
Gaussian is an error-state one, its mean the parameter vector and its covariance over the
camera's ``Pose3`` tangent ``[w, v]`` at that mean (the EKF's chart, for the same reason: the
tangent is alike at every orientation, the Euler angles degenerate towards a camera looking
straight down). The sensor update is the iterated EKF in the tangent at the Gaussian's mean,
relinearized through SE(3)'s right Jacobian (:func:`models.camera6_retract_jacobian`) and
applied by :func:`models.camera6_retract`; the proposal and the weight take the tangent
Jacobian of :func:`models.project6_jacobians` with the tangent covariance. The prior enters
the tangent through :func:`models.camera6_params_to_tangent`; the reported moments are over the
parameter vector (:func:`models.camera6_tangent_to_params`), and the gauge (x, y and yaw, the
SE(2) motion of the scene) acts on a camera's x, y and yaw as it does on a planar camera.

Sensor Gaussians live in a :class:`GaussianPool` (means ``(M, d)``, covariances ``(M, d, d)``)
that particles reference through an index table ``(N, L)``: resampling copies table rows, never
Gaussians, and an update writes a new slot for the particles it changes (copy-on-write), the
slots no particle references any more being reclaimed. The cost of a frame is linear in the
particles times the sensors that measured the robot, apart from the estimate itself (below)
and resampling, which copies ``N x L`` indices.

The estimate after each update: the robot's weighted mean (circular yaw) and covariance, and
for every sensor the moments of the particles' Gaussian mixture (weighted mean, and the
weighted covariances plus the spread of the means), so a covariance covers both the
per-particle uncertainty and the disagreement between particles. Every particle descends
from few ancestors after a while, so the cloud forgets the gauge (the rigid motion of the
whole scene that only the priors fix); the reported poses take it from the priors instead
(:class:`GaugePrior`).

Faults (issue 14; every one off by default or without a blob table, so a clean run is the
same bits as before):

- Several blobs per camera (``associate``, ``outlier_probability``): the cloud's predicted
  pixel picks each camera's blob (:func:`choose_blobs`), which the particles gate and update
  with; a particle's weight exchanges that blob's Gaussian for the mixture over every blob
  with clutter uniform over the image (:func:`models.blob_log_likelihood`).
- A moved camera (``change_detection``): a camera whose recent detections are mostly NIS
  outliers of the particles' predictions (:class:`ChangeMonitor`) goes back to its prior's
  covariance around each particle's mean, so it re-converges instead of averaging two poses.
- Wheels (``calibrate_odometry``): each particle's scale ``[s_t, s_r]`` is a Gaussian given its
  path, as a landmark is (:func:`update_scale`); the motion prior marginalizes it.
- Clocks (``estimate_time_offset``): each camera Gaussian ends in the camera's clock offset,
  its detections projected from :func:`models.shift_pose` of the particle's pose.

Per-update diagnostics: ``ess`` (after weighting, before resampling), ``resampled`` (0/1),
``measurements_used`` (camera detections and ranges of the frame), ``pool_slots`` (live
Gaussians); with change detection ``camera_changes`` (moves detected so far, every camera).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators.base import OnlineEstimator, Snapshot
from slacbench.estimators.fault_settings import FaultSettings
from slacbench.estimators.particles import (
    deviations,
    normalize_log_weights,
    normalized_weights,
    weighted_covariance,
    weighted_mean,
    weighted_moments,
)
from slacbench.estimators.range_init import range_initial_guess
from slacbench.estimators.resampling import RESAMPLERS, get_resampler

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RBPFConfig(FaultSettings):
    """Settings of :class:`RaoBlackwellizedParticleFilter`, each field declared with its unit,
    bounds and doc; the defaults are the ``default`` preset, :meth:`presets` holds it and
    ``fast`` as complete configs.

    The fault settings are the ones every camera estimator shares; their defaults change no
    run without a blob table. With change detection, a detection is an outlier when the
    weighted majority of the particles that predict the robot inside the image has a
    normalized innovation squared above ``change_chi2`` or gates it out (a detection no
    particle sees the robot for is clutter, not counted); a moved camera's Gaussian goes back
    to the prior's covariance around each particle's current mean. ``calibrate_odometry``
    gives each particle a Gaussian over the wheels' scale, updated from its sampled path
    (:func:`update_scale`), and adds the scale's uncertainty to the motion noise.
    """

    particles: int = setting(1000, low=1, doc="number of robot-pose particles N (fixed)")
    resampler: str = setting("systematic", choices=tuple(sorted(RESAMPLERS)),
                             doc="resampling scheme")
    resample_threshold: float = setting(
        0.5, unit="1", low=0, high=1, low_open=True,
        doc="resample when ESS < threshold * N (1: after every weighted update)")
    iterations: int = setting(
        3, low=1, high=50,
        doc="Gauss-Newton iterations of each sensor's iterated-EKF update (1: plain EKF)")
    proposal_iterations: int = setting(
        2, low=1, high=10,
        doc="linearizations of the robot proposal (1: FastSLAM 2.0's one, at the motion "
        "prior's mean; more relinearize at the proposal's mean)")
    use_range_initializer: bool = setting(
        True, doc="with range data, start the beacons from the range-only initializer "
        "instead of the broad prior")
    gate_probability: float = setting(
        0.9997, unit="1", low=0.5, high=1,
        doc="a particle ignores a measurement outside this probability of its predictive "
        "Gaussian, taking the density at the gate as its likelihood (1: no gate)")
    outlier_probability: float = setting(
        0.0, unit="1", low=0, high=1, high_open=True,
        doc="chance w that what a camera detected is clutter (0: none; above 0 also applies "
        "to the single detection of a rig without a blob table)")

    @classmethod
    def presets(cls) -> Mapping[str, RBPFConfig]:
        """``default`` (these defaults) and ``fast`` (fewer particles, one linearization)."""
        return PRESETS

    def _check(self) -> None:
        super()._check()


PRESETS: Mapping[str, RBPFConfig] = MappingProxyType({
    "default": RBPFConfig(),
    "fast": RBPFConfig(particles=200, iterations=2, proposal_iterations=1),
})


# ----------------------------------------------------------------------------------------------
# Copy-on-write Gaussian storage
# ----------------------------------------------------------------------------------------------


class GaussianPool:
    """Gaussians of dimension d in slots: means ``(M, d)``, covariances ``(M, d, d)`` and the
    number of table entries referencing each slot ``refs (M,)``.

    Mutable, like the index tables that reference it: a state hands its pools and tables on
    to the state ``step`` makes from it (so a frame costs no copy of every sensor's entry),
    and the earlier state must not be used afterwards. A written slot is never
    changed while referenced; :meth:`add` fills free slots (growing the arrays when none are
    left) and :meth:`release` frees the slots whose last reference went.
    """

    def __init__(self, dim: int, capacity: int) -> None:
        self.means = np.zeros((capacity, dim))
        self.covs = np.zeros((capacity, dim, dim))
        self.refs = np.zeros(capacity, dtype=np.int64)
        self._free = np.arange(capacity - 1, -1, -1, dtype=np.int64)  # a stack, top at the end
        self._n_free = capacity

    @property
    def live(self) -> int:
        """Slots referenced by at least one particle."""
        return int(self.refs.shape[0] - self._n_free)

    def nbytes(self) -> int:
        return int(self.means.nbytes + self.covs.nbytes + self.refs.nbytes + self._free.nbytes)

    def add(self, means: FloatArray, covs: FloatArray) -> IntArray:
        """Store k Gaussians ``(k, d)``, ``(k, d, d)``, each referenced once; their slots ``(k,)``."""
        k = means.shape[0]
        if k > self._n_free:
            self._grow(k)
        slots = self._free[self._n_free - k:self._n_free][::-1].copy()
        self._n_free -= k
        self.means[slots] = means
        self.covs[slots] = covs
        self.refs[slots] = 1
        return slots

    def release(self, slots: IntArray) -> None:
        """Drop one reference per entry of ``slots`` (repeats allowed); free emptied slots."""
        used, counts = np.unique(slots, return_counts=True)
        self.refs[used] -= counts
        emptied = used[self.refs[used] == 0]
        self._push_free(emptied)

    def recount(self, tables: list[IntArray]) -> None:
        """Set the references from the index tables that use this pool (after resampling)."""
        m = self.refs.shape[0]
        refs = np.zeros(m, dtype=np.int64)
        for table in tables:
            refs += np.bincount(table.ravel(), minlength=m)
        self.refs = refs
        free = np.flatnonzero(refs == 0)[::-1]
        self._free[:free.size] = free
        self._n_free = int(free.size)

    def _push_free(self, slots: IntArray) -> None:
        self._free[self._n_free:self._n_free + slots.size] = slots
        self._n_free += int(slots.size)

    def _grow(self, needed: int) -> None:
        old = self.refs.shape[0]
        new = max(2 * old, old + needed)
        d = self.means.shape[1]
        means = np.zeros((new, d))
        covs = np.zeros((new, d, d))
        refs = np.zeros(new, dtype=np.int64)
        means[:old], covs[:old], refs[:old] = self.means, self.covs, self.refs
        free = np.empty(new, dtype=np.int64)
        free[:self._n_free] = self._free[:self._n_free]
        added = np.arange(new - 1, old - 1, -1, dtype=np.int64)
        free[self._n_free:self._n_free + added.size] = added
        self.means, self.covs, self.refs, self._free = means, covs, refs, free
        self._n_free += int(added.size)


# ----------------------------------------------------------------------------------------------
# One frame's measurements of one sensor
# ----------------------------------------------------------------------------------------------

#: Predicted measurements ``(n, k)``, their Jacobians w.r.t. the robot ``(n, k, 3)`` and the
#: sensor ``(n, k, d)``, and which rows the model applies to ``(n,)``, for robot poses
#: ``(n, 3)`` and sensor states ``(n, d)``.
Prediction = tuple[FloatArray, FloatArray, FloatArray, BoolArray]


@dataclass(frozen=True)
class SensorMeasurement:
    """The k measurements one sensor made in a frame: values ``z (k,)`` (px or m), noise
    covariance ``R (k, k)``, the pool and table column of the sensor's Gaussians, the model
    and, for particles where it does not apply, their log-likelihood ``(n,)``."""

    pool: str
    column: int
    z: FloatArray
    R: FloatArray
    predict: Callable[[FloatArray, FloatArray], Prediction]
    outside_log_likelihood: Callable[[FloatArray, FloatArray], FloatArray] | None = None
    #: True for a 6-DOF camera: its Gaussians' covariances are over the Pose3 tangent at the
    #: mean, and the model's sensor Jacobian is with respect to that tangent.
    pose3: bool = False
    #: A camera's candidate pixels ``(B, 2)`` when the particles weigh a blob mixture
    #: (:func:`models.blob_log_likelihood`); ``z`` is then the blob they update with.
    blobs: FloatArray | None = None
    #: The mixture's pixel covariance ``(2, 2)`` px^2 (the cloud's innovation covariance).
    blob_cov: FloatArray | None = None
    #: A camera's image width and height (px); None for ranges.
    image_size: tuple[float, float] | None = None

    @property
    def image_area(self) -> float:
        """The image's area (px^2), over which clutter is uniform."""
        return 1.0 if self.image_size is None else self.image_size[0] * self.image_size[1]


def _clock_shift(velocity: FloatArray | None, d: int
                 ) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray | None,
                                                               FloatArray | None]]:
    """For a camera state ``[camera (d), offset]`` (offset s), the robot pose at the camera's
    time ``(n, 3)`` and its Jacobians w.r.t. the pose ``(n, 3, 3)`` and the offset ``(n, 3)``
    (:func:`models.shift_pose`); without a velocity ``(3,)`` the pose itself and None."""

    def shifted(poses: FloatArray, cams: FloatArray
                ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        if velocity is None:
            return poses, None, None
        offset = cams[:, d]
        j_pose, j_offset = models.shift_pose_jacobians(poses, velocity, offset)
        return models.shift_pose(poses, velocity, offset), j_pose, j_offset

    return shifted


def _chain_clock(j_robot: FloatArray, j_cam: FloatArray, j_pose: FloatArray | None,
                 j_offset: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """Pixel Jacobians ``(n, 2, 3)`` w.r.t. the shifted pose and ``(n, 2, d)`` w.r.t. the camera
    carried to the pose at frame k and the camera state with its offset column appended."""
    if j_pose is None or j_offset is None:
        return j_robot, j_cam
    j_off = np.einsum("nkj,nj->nk", j_robot, j_offset)[:, :, None]
    return j_robot @ j_pose, np.concatenate([j_cam, j_off], axis=2)


def camera_measurement(recording: Recording, k: int, c: int,
                       velocity: FloatArray | None = None) -> SensorMeasurement:
    """Camera c's detection at frame k through :func:`models.project` (or, for 6-DOF cameras,
    :func:`models.project6`) and its Jacobians. velocity ``(3,)`` (m/s, m/s, rad/s): the
    robot's body velocity at frame k, for a camera state that ends in its clock offset."""
    rig = recording.cameras
    assert rig is not None
    if rig.camera_dim == 6:
        return _camera6_measurement(recording, k, c, velocity)
    intr, height, cov = rig.intrinsics[c], float(rig.heights[c]), rig.pixel_cov[c]
    z = np.array(rig.detections[k, c], dtype=float)
    shifted = _clock_shift(velocity, 3)

    def predict(poses: FloatArray, cams: FloatArray) -> Prediction:
        at, j_pose, j_offset = shifted(poses, cams)
        pixels, depth, _ = models.project(at, cams[:, :3], intr, height)
        j_robot, j_cam = models.project_jacobians(at, cams[:, :3], intr, height)
        j_robot, j_cam = _chain_clock(j_robot, j_cam, j_pose, j_offset)
        return pixels, j_robot, j_cam, depth > models.MIN_DEPTH

    def behind(poses: FloatArray, cams: FloatArray) -> FloatArray:
        pixels, depth, _ = models.project(shifted(poses, cams)[0], cams[:, :3], intr, height)
        return models.pixel_log_likelihood(pixels, depth, z, cov, intr)

    return SensorMeasurement("cameras", c, z, np.array(cov, dtype=float), predict, behind,
                             image_size=(float(intr.width), float(intr.height)))


def _camera6_measurement(recording: Recording, k: int, c: int,
                         velocity: FloatArray | None) -> SensorMeasurement:
    """6-DOF camera c's detection at frame k: predictions for particles' cameras ``(n, 6)``
    (``(n, 7)`` with the clock offset)."""
    rig = recording.cameras
    assert rig is not None and rig.point_height is not None
    lens, height, cov = rig.lenses[c], float(rig.point_height), rig.pixel_cov[c]
    z = np.array(rig.detections[k, c], dtype=float)
    shifted = _clock_shift(velocity, 6)

    def predict(poses: FloatArray, cams: FloatArray) -> Prediction:
        # One camera per particle: cameras (n, 1, 6).
        at, j_pose, j_offset = shifted(poses, cams)
        pixels, depth, _ = models.project6(at, cams[:, None, :6], lens, height)
        j_robot, j_cam = models.project6_jacobians(at, cams[:, None, :6], lens, height)
        j_r, j_c = _chain_clock(j_robot[:, 0], j_cam[:, 0], j_pose, j_offset)
        return pixels[:, 0], j_r, j_c, depth[:, 0] > models.MIN_DEPTH

    def behind(poses: FloatArray, cams: FloatArray) -> FloatArray:
        return models.cameras6_log_likelihood(shifted(poses, cams)[0], cams[:, None, :6],
                                              z[None], np.ones(1, bool), (lens,), height,
                                              np.asarray(cov)[None])

    return SensorMeasurement("cameras", c, z, np.array(cov, dtype=float), predict, behind,
                             pose3=True, image_size=(float(lens.width), float(lens.height)))


def range_measurement(recording: Recording, k: int) -> SensorMeasurement | None:
    """Frame k's ranges as one measurement of the beacon block ``[beacon_1 .. beacon_m,
    calibration_1 .. calibration_g]`` through :func:`models.predict_range`, or None."""
    rm = recording.ranges
    if rm is None or not recording.n_beacons:
        return None
    sl = rm.at_frame(k)
    beacons = rm.beacon[sl].astype(np.int64)
    if beacons.size == 0:
        return None
    layout = recording.layout
    values = np.array(rm.value[sl], dtype=float)
    antenna = np.asarray(rm.antenna, dtype=float)
    dim = beacon_block_dim(layout)

    def predict(poses: FloatArray, block: FloatArray) -> Prediction:
        n, rows = poses.shape[0], beacons.size
        h = np.empty((n, rows))
        a = np.zeros((n, rows, 3))
        jac = np.zeros((n, rows, dim))
        for i, j in enumerate(beacons.tolist()):
            bcols = beacon_block_columns(layout, layout.beacon(j))
            cal: FloatArray | tuple[float, float] = (1.0, 0.0)
            if layout.range_calibration_groups:
                gcols = beacon_block_columns(layout, layout.range_calibration(j))
                cal = block[:, gcols]
            h[:, i] = models.predict_range(poses, block[:, bcols], cal, antenna)
            j_r, j_b, j_cal = models.range_jacobians(poses, block[:, bcols], cal, antenna)
            a[:, i] = j_r
            jac[:, i, bcols] = j_b
            if layout.range_calibration_groups:
                jac[:, i, gcols] = j_cal
        return h, a, jac, np.ones(n, dtype=bool)

    return SensorMeasurement("beacons", 0, values, rm.sigma**2 * np.eye(beacons.size), predict)


def beacon_block_dim(layout: models.StateLayout) -> int:
    """Dimension of the beacon block: 2 per beacon and per calibration group, the joint
    layout's beacons and range calibration (contiguous there)."""
    return layout.range_calibrations.stop - layout.beacons.start


def beacon_block_columns(layout: models.StateLayout, block: slice) -> slice:
    """``block``, a beacon's or a calibration group's slice of the joint layout, as columns
    of the beacon block."""
    start = layout.beacons.start
    return slice(block.start - start, block.stop - start)


def frame_measurements(recording: Recording, k: int, candidates: str | None = None,
                       velocity: FloatArray | None = None) -> list[SensorMeasurement]:
    """Every camera detection and the ranges of frame k.

    candidates: ``"blobs"``: each camera measurement carries every blob of the camera
    (:meth:`CameraRig.frame_blobs`; a camera measures when it has a blob); ``"detection"``:
    its detection as its one blob; then ``z`` is the first of them until :func:`choose_blobs`
    picks. None: the detections alone. velocity ``(T, 3)``: the robot's body velocity per
    frame, for camera states that end in their clock offset."""
    out: list[SensorMeasurement] = []
    rig = recording.cameras
    if rig is not None:
        v = None if velocity is None else velocity[k]
        if candidates is not None:
            per_camera = rig.frame_blobs(k) if candidates == "blobs" else tuple(
                rig.detections[k, c][None] if rig.detected[k, c] else np.zeros((0, 2))
                for c in range(rig.n))
            for c, pixels in enumerate(per_camera):
                if pixels.shape[0]:
                    meas = camera_measurement(recording, k, c, v)
                    cands = np.array(pixels, dtype=float)
                    out.append(dataclasses.replace(meas, z=cands[0].copy(), blobs=cands))
        else:
            out.extend(camera_measurement(recording, k, int(c), v)
                       for c in np.flatnonzero(rig.detected[k]))
    ranges = range_measurement(recording, k)
    if ranges is not None:
        out.append(ranges)
    return out


def choose_blobs(sensors: list[tuple[SensorMeasurement, FloatArray, FloatArray]],
                 prior_mean: FloatArray, prior_cov: FloatArray, weights: FloatArray
                 ) -> list[tuple[SensorMeasurement, FloatArray, FloatArray]]:
    """The blob each camera measurement with candidates updates with, and its mixture
    covariance.

    sensors as :func:`propose` takes them; prior_mean ``(N, 3)``, prior_cov ``(N, 3, 3)``, the
    particles' pose Gaussians; weights ``(N,)`` normalized. Per camera the cloud's predicted
    pixel (weighted mean) and innovation covariance (the particles' weighted predictive
    covariance plus their predictions' spread) pick the nearest blob through
    :func:`models.associate_blobs` without a gate (each particle gates it in :func:`propose`):
    the particles' predictions agree to a pixel or so, and one call per frame costs what one
    per particle would cost per camera. The mixture covariance ``(2, 2)`` is the weighted
    predictive covariance.
    """
    picked = [i for i, (meas, _, _) in enumerate(sensors) if meas.blobs is not None]
    if not picked:
        return sensors
    predicted = np.zeros((len(picked), 2))
    cloud_cov = np.zeros((len(picked), 2, 2))
    mixture_cov: list[FloatArray] = []
    for row, i in enumerate(picked):
        meas, means, covs = sensors[i]
        h, a, jac, ok = meas.predict(prior_mean, means)
        if not ok.any():  # every particle has the robot behind this camera: nothing to pick
            predicted[row] = np.nan
            mixture_cov.append(np.array(meas.R))
            continue
        w = weights[ok] / weights[ok].sum()
        a_r, j_r = a[ok], jac[ok]
        s_cov = _sym(j_r @ covs[ok] @ np.swapaxes(j_r, 1, 2) + meas.R
                     + a_r @ prior_cov[ok] @ np.swapaxes(a_r, 1, 2))
        mean_cov = np.einsum("n,nij->ij", w, s_cov)
        predicted[row] = w @ h[ok]
        spread = h[ok] - predicted[row]
        cloud_cov[row] = mean_cov + weighted_covariance(spread, w)
        mixture_cov.append(_sym(mean_cov))
    candidates = [sensors[i][0].blobs for i in picked]
    blob_pixels = np.concatenate([c for c in candidates if c is not None])
    blob_rows = np.concatenate([np.full(c.shape[0], row)
                                for row, c in enumerate(candidates) if c is not None])
    chosen = models.associate_blobs(predicted, cloud_cov, blob_pixels, blob_rows, 0.0)
    out = list(sensors)
    for row, i in enumerate(picked):
        meas, means, covs = sensors[i]
        z = blob_pixels[chosen[row]] if chosen[row] >= 0 else meas.z
        out[i] = (dataclasses.replace(meas, z=np.array(z, dtype=float),
                                      blob_cov=mixture_cov[row]), means, covs)
    return out


# ----------------------------------------------------------------------------------------------
# Batched Gaussian algebra over particles
# ----------------------------------------------------------------------------------------------


def _sym(a: NDArray[np.floating]) -> FloatArray:
    """The symmetric part of square matrices ``(..., d, d)`` (rounding leaves them lopsided)."""
    return np.asarray(0.5 * (a + np.swapaxes(a, -1, -2)), dtype=np.float64)


def inverse_and_logdet(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverses ``(n, d, d)`` and log-determinants ``(n,)`` of positive-definite ``(n, d, d)``.

    For d = 2 and 3 in closed form (the adjugate): numpy's batched LAPACK calls cost far more
    than the arithmetic on such small matrices; larger d through numpy.
    """
    d = a.shape[-1]
    if d == 2:
        det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
        inv = np.empty_like(a)
        inv[:, 0, 0] = a[:, 1, 1]
        inv[:, 1, 1] = a[:, 0, 0]
        inv[:, 0, 1] = -a[:, 0, 1]
        inv[:, 1, 0] = -a[:, 1, 0]
        return inv / det[:, None, None], np.log(det)
    if d == 3:
        r0, r1, r2 = a[:, 0], a[:, 1], a[:, 2]
        cols = np.stack([np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)], axis=-1)
        det = np.einsum("ni,ni->n", r0, cols[:, :, 0])
        return cols / det[:, None, None], np.log(det)
    return np.asarray(np.linalg.inv(a), dtype=np.float64), np.linalg.slogdet(a)[1]


def _wrapped(diff: FloatArray, angle_cols: tuple[int, ...]) -> FloatArray:
    out = diff.copy()
    for j in angle_cols:
        out[..., j] = models.wrap_angle(out[..., j])
    return out


def sensor_angle_columns(pool: str, camera_dim: int = 3) -> tuple[int, ...]:
    """Angle columns of a pool's sensor state: the camera yaw (a 6-DOF camera's roll, pitch
    and yaw); none in the beacon block."""
    if pool != "cameras":
        return ()
    return (2,) if camera_dim == 3 else (3, 4, 5)


def iterated_update(poses: FloatArray, means: FloatArray, covs: FloatArray,
                    meas: SensorMeasurement, iterations: int
                    ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Iterated-EKF update of n sensor Gaussians ``(n, d)``, ``(n, d, d)`` with the robot at
    ``poses (n, 3)``: Gauss-Newton on the measurement, relinearized at each iterate; the
    covariance from the last linearization (Joseph form). Returns new means and covariances
    and the rows ``(n,)`` the measurement model applies to at the prior means (the robot in
    front of the camera); the other rows' results are meaningless and must be dropped.

    For a 6-DOF camera (``meas.pose3``) the covariances are over the tangent at the means, and
    Gauss-Newton runs in that tangent (:func:`_iterated_pose3_update`)."""
    if meas.pose3:
        return _iterated_pose3_update(poses, means, covs, meas, iterations)
    angles = sensor_angle_columns(meas.pool)
    x = means.copy()
    gain = jac = np.zeros((means.shape[0], means.shape[1], meas.z.size))
    applies = np.ones(means.shape[0], dtype=bool)
    for it in range(iterations):
        h, _, jac, ok = meas.predict(poses, x)
        if it == 0:
            applies = ok
        s = _sym(jac @ covs @ np.swapaxes(jac, 1, 2) + meas.R)
        gain = np.swapaxes(inverse_and_logdet(s)[0] @ (jac @ covs), 1, 2)
        lin = meas.z - h - np.einsum("nkd,nd->nk", jac, _wrapped(means - x, angles))
        x = means + np.einsum("ndk,nk->nd", gain, lin)
        for j in angles:
            x[:, j] = models.wrap_angle(x[:, j])
    eye = np.eye(means.shape[1])
    i_kh = eye - gain @ jac
    cov = i_kh @ covs @ np.swapaxes(i_kh, 1, 2) + gain @ meas.R @ np.swapaxes(gain, 1, 2)
    return x, _sym(cov), applies


def _iterated_pose3_update(poses: FloatArray, means: FloatArray, covs: FloatArray,
                           meas: SensorMeasurement, iterations: int
                           ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """:func:`iterated_update` of 6-DOF cameras ``(n, 6)`` with covariances ``(n, 6, 6)`` over
    the tangent at the means: the iterate is ``mean (+) e_i``, its Jacobian the model's at the
    iterate times SE(3)'s right Jacobian at ``e_i``, ``e_{i+1} = K_i (z - h_i + H_i e_i)``;
    the posterior covariance is carried to the tangent at the new mean by the right Jacobian
    at the final correction."""
    n, d = means.shape
    e = np.zeros((n, d))
    x = means
    gain = jac = np.zeros((n, d, meas.z.size))
    applies = np.ones(n, dtype=bool)
    for it in range(iterations):
        h, _, jac_x, ok = meas.predict(poses, x)
        if it == 0:
            applies = ok
        jac = jac_x if it == 0 else jac_x @ _camera6_state_retract_jacobian(e)
        s = _sym(jac @ covs @ np.swapaxes(jac, 1, 2) + meas.R)
        gain = np.swapaxes(inverse_and_logdet(s)[0] @ (jac @ covs), 1, 2)
        lin = meas.z - h + np.einsum("nkd,nd->nk", jac, e)
        e = np.einsum("ndk,nk->nd", gain, lin)
        x = _camera6_state_retract(means, e)
    i_kh = np.eye(d) - gain @ jac
    cov = i_kh @ covs @ np.swapaxes(i_kh, 1, 2) + gain @ meas.R @ np.swapaxes(gain, 1, 2)
    carry = _camera6_state_retract_jacobian(e)
    return x, _sym(carry @ cov @ np.swapaxes(carry, 1, 2)), applies


def _camera6_state_retract(means: FloatArray, e: FloatArray) -> FloatArray:
    """6-DOF camera states ``(n, 6 + j)`` (the camera, then j additive entries: a clock offset)
    moved by ``e (n, 6 + j)``: :func:`models.camera6_retract` on the camera, sums on the rest."""
    if means.shape[1] == 6:
        return models.camera6_retract(means, e)
    return np.concatenate([models.camera6_retract(means[:, :6], e[:, :6]),
                           means[:, 6:] + e[:, 6:]], axis=1)


def _camera6_block(block: Callable[[FloatArray], FloatArray], states: FloatArray) -> FloatArray:
    """``(n, 6 + j, 6 + j)``: ``block`` (6-vectors ``(n, 6)`` to matrices ``(n, 6, 6)``) on the
    camera part of states ``(n, 6 + j)``, the identity on their additive rest."""
    if states.shape[1] == 6:
        return block(states)
    out = np.zeros((states.shape[0], states.shape[1], states.shape[1]))
    out[:, :6, :6] = block(states[:, :6])
    out[:, 6:, 6:] = np.eye(states.shape[1] - 6)
    return out


def _camera6_state_retract_jacobian(e: FloatArray) -> FloatArray:
    """SE(3)'s right Jacobian (:func:`models.camera6_retract_jacobian`) on the camera block of
    corrections ``(n, 6 + j)``."""
    return _camera6_block(models.camera6_retract_jacobian, e)


def _camera6_state_to_params(means: FloatArray) -> FloatArray:
    """:func:`models.camera6_tangent_to_params` on the camera block of states ``(n, 6 + j)``."""
    return _camera6_block(models.camera6_tangent_to_params, means)


@dataclass(frozen=True)
class ChangeMonitor:
    """Each camera's last detections as outliers or not, for change detection.

    flags ``(n, W)``: 1 an outlier, 0 an inlier, -1 no detection yet, the newest at the column
    ``filled % W``... kept as a ring per camera: ``cursor (n,)`` the next column to write;
    changes: the moves detected so far (every camera).
    """

    flags: NDArray[np.int8]
    cursor: IntArray
    changes: int = 0

    @classmethod
    def empty(cls, n_cameras: int, window: int) -> ChangeMonitor:
        return cls(np.full((n_cameras, window), -1, dtype=np.int8),
                   np.zeros(n_cameras, dtype=np.int64))

    def record(self, camera: int, outlier: bool, count: int) -> tuple[ChangeMonitor, bool]:
        """The monitor after camera's next detection, and whether the camera has moved (at
        least ``count`` outliers in the window); a move restarts the camera's window."""
        flags, cursor = self.flags.copy(), self.cursor.copy()
        flags[camera, cursor[camera] % flags.shape[1]] = 1 if outlier else 0
        cursor[camera] += 1
        moved = int(np.count_nonzero(flags[camera] == 1)) >= count
        if moved:
            flags[camera] = -1
            cursor[camera] = 0
        return ChangeMonitor(flags, cursor, self.changes + int(moved)), moved


# ----------------------------------------------------------------------------------------------
# The filter state
# ----------------------------------------------------------------------------------------------


@dataclass
class RBPFState:
    """Robot poses ``(N, 3)``, normalized log-weights ``(N,)``, the sensor pools and index
    tables (``cameras`` ``(N, n)``, ``beacons`` ``(N, 1)``), and what the last update did."""

    poses: FloatArray
    log_weights: FloatArray
    pools: dict[str, GaussianPool]
    tables: dict[str, IntArray]
    layout: models.StateLayout
    ess: float
    #: each particle's pose at frame 0 ``(N, 3)``, resampled with it: the gauge it carries
    starts: FloatArray
    gauge: GaugePrior
    #: per pool ``(L,)``: True where every particle references the same slot of that sensor
    shared: dict[str, BoolArray]
    resampled: bool = False
    used: int = 0
    #: with odometry calibration, each particle's Gaussian over the wheels' scale
    #: ``[s_t, s_r]``: means ``(N, 2)`` and covariances ``(N, 2, 2)``
    scale: tuple[FloatArray, FloatArray] | None = None
    #: with change detection, each camera's recent outliers
    monitor: ChangeMonitor | None = None
    #: with clock offsets, the robot's body velocity at every frame ``(T, 3)``
    velocity: FloatArray | None = None

    def moved(self, poses: FloatArray, log_weights: FloatArray, tables: dict[str, IntArray],
              ess: float, starts: FloatArray | None = None,
              shared: dict[str, BoolArray] | None = None, resampled: bool = False,
              used: int = 0, scale: tuple[FloatArray, FloatArray] | None = None,
              monitor: ChangeMonitor | None = None) -> RBPFState:
        """The state after an update, handed this state's pools (see :class:`GaussianPool`)."""
        return RBPFState(poses, log_weights, self.pools, tables, self.layout, ess,
                         self.starts if starts is None else starts, self.gauge,
                         self.shared if shared is None else shared, resampled, used,
                         self.scale if scale is None else scale,
                         self.monitor if monitor is None else monitor, self.velocity)


class RaoBlackwellizedParticleFilter(OnlineEstimator[RBPFConfig, RBPFState]):
    """FastSLAM 2.0 over the robot pose with per-particle sensor Gaussians (``rbpf``)."""

    name = "rbpf"
    config_type = RBPFConfig
    uses = ("odometry", "cameras", "ranges")
    camera_dof = (3, 6)

    def supports(self, recording: Recording) -> str | None:
        reason = super().supports(recording)  # planar or 6-DOF cameras
        if reason is not None:
            return reason
        if recording.n_cameras == 0 and recording.n_beacons == 0:
            return "rbpf calibrates cameras or range beacons; the recording has neither"
        return None

    def memory_needs(self, recording: Recording) -> dict[str, float]:
        """Adds the sensor pools (at most one Gaussian per particle and sensor, plus the
        slots an update writes before it frees the old ones, growing by doubling: twice
        that), the index tables and their resampled copies, and the per-update mixture
        moments, which gather every particle's camera Gaussians ``(N, n, d + d^2)``, d the
        camera state's dimension (3 or 6, plus one with a clock offset)."""
        needs = super().memory_needs(recording)
        n = self.config.particles
        layout = recording.layout
        cams = layout.n_cameras
        d = self._camera_state_dim(layout)
        db = beacon_block_dim(layout)
        slot_bytes = 8.0 * (d + d * d + 2)
        pools = 2.0 * (n * (cams + 1) + cams) * slot_bytes
        if db:
            pools += 2.0 * (2 * n + 1) * 8.0 * (db + db * db + 2)
        needs[f"sensor pools of {n} particles x {cams} cameras"] = pools
        needs[f"index tables and mixture moments of {n} particles"] = \
            8.0 * n * (3 * (cams + 1) + 3 * (d + d * d) * cams + 3 * db * (db + 1) + 40)
        return needs

    def _camera_state_dim(self, layout: models.StateLayout) -> int:
        """A camera Gaussian's dimension: the camera's (3 or 6), plus its clock offset."""
        return layout.camera_dim + int(self.config.estimate_time_offset)

    def _camera_prior(self, recording: Recording) -> tuple[FloatArray, FloatArray]:
        """Every camera's prior Gaussian in the pool's form: means ``(n, D)``, covariances
        ``(n, D, D)`` (a 6-DOF camera's over the tangent at the mean; the clock offset last,
        prior N(0, ``Prior.camera_time_offset_std``^2))."""
        prior = recording.prior
        d = recording.layout.camera_dim
        mean = np.array(prior.camera_mean, dtype=float)
        cov = _camera_cov_at(recording, np.arange(mean.shape[0]), mean)
        if not self.config.estimate_time_offset:
            return mean, cov
        full = np.zeros((cov.shape[0], d + 1, d + 1))
        full[:, :d, :d] = cov
        full[:, d, d] = prior.camera_time_offset_std ** 2
        return np.concatenate([mean, np.zeros((mean.shape[0], 1))], axis=1), full

    # -- the online interface ----------------------------------------------------------------

    def initialize(self, recording: Recording, rng: np.random.Generator) -> RBPFState:
        cfg = self.config
        n = cfg.particles
        layout = recording.layout
        prior = recording.prior
        pools: dict[str, GaussianPool] = {}
        tables: dict[str, IntArray] = {}
        if layout.n_cameras:
            camera_mean, camera_cov = self._camera_prior(recording)
            pool = GaussianPool(camera_mean.shape[1], 2 * layout.n_cameras + 2 * n)
            slots = pool.add(camera_mean, camera_cov)
            pool.refs[slots] = n  # every particle starts on the prior's one Gaussian per camera
            pools["cameras"] = pool
            tables["cameras"] = np.tile(slots, (n, 1))
        if layout.n_beacons:
            mean, cov = _beacon_block_prior(recording, cfg.use_range_initializer)
            pool = GaussianPool(mean.size, 2 * n + 2)
            slots = pool.add(mean[None], cov[None])
            pool.refs[slots] = n
            pools["beacons"] = pool
            tables["beacons"] = np.tile(slots, (n, 1))
        scale = None
        if cfg.calibrate_odometry:
            std = np.asarray(prior.odometry_scale_std, dtype=float)
            scale = (np.ones((n, 2)), np.broadcast_to(np.diag(std ** 2), (n, 2, 2)).copy())
        monitor = None
        if cfg.change_detection and layout.n_cameras:
            monitor = ChangeMonitor.empty(layout.n_cameras, cfg.change_window)
        velocity = None
        if cfg.estimate_time_offset and layout.n_cameras:
            velocity = models.body_velocity(recording.odometry, recording.timestamps)
        # Frame 0: the proposal's prior is the robot prior itself, the same for every particle.
        mean0 = np.broadcast_to(np.asarray(prior.robot_mean, dtype=float), (n, 3)).copy()
        cov0 = np.broadcast_to(np.asarray(prior.robot_cov, dtype=float), (n, 3, 3)).copy()
        shared = {name: np.all(t == t[:1], axis=0) for name, t in tables.items()}
        state = RBPFState(mean0, np.full(n, -math.log(n)), pools, tables, layout, float(n),
                          mean0, GaugePrior.of(recording), shared, scale=scale,
                          monitor=monitor, velocity=velocity)
        first = self._update(state, mean0, cov0, 0, recording, rng)
        return first.moved(first.poses, first.log_weights, first.tables, first.ess,
                           starts=first.poses, resampled=first.resampled, used=first.used)

    def step(self, state: RBPFState, k: int, recording: Recording,
             rng: np.random.Generator) -> RBPFState:
        u = np.asarray(recording.odometry[k], dtype=float)
        noise = recording.odometry_noise
        if state.scale is None:
            predicted = models.motion_predict(state.poses, u)
            _, j_u = models.motion_jacobians(state.poses, u[None])
            q = models.odometry_covariance(u, noise)
        else:
            # Each particle's calibrated increment; its scale's uncertainty joins the noise.
            scale_mean, scale_cov = state.scale
            true_u = models.calibrate_increments(u, scale_mean)
            j_s = models.calibrate_increments_jacobian(u, scale_mean)
            predicted = models.motion_predict(state.poses, true_u)
            _, j_u = models.motion_jacobians(state.poses, true_u)
            q = (models.odometry_covariance(true_u, noise)
                 + j_s @ scale_cov @ np.swapaxes(j_s, 1, 2))
        motion_cov = _sym(j_u @ q @ np.swapaxes(j_u, 1, 2))
        return self._update(state, predicted, motion_cov, k, recording, rng,
                            previous=state.poses, increment=u)

    def snapshot(self, state: RBPFState) -> Snapshot:
        """The cloud's moments, moved to the gauge the priors give (:class:`GaugePrior`)."""
        w = normalized_weights(state.log_weights)
        robot, robot_cov = weighted_moments(state.poses, w, (2,))
        start, start_cov = weighted_moments(state.starts, w, (2,))
        layout = state.layout
        cameras = cameras_cov = beacons = beacons_cov = calibration = offsets = None
        if layout.n_cameras:
            pool, table = state.pools["cameras"], state.tables["cameras"]
            d = layout.camera_dim
            cameras, cameras_cov = mixture_moments(
                pool.means, pool.covs, table, w, sensor_angle_columns("cameras", d),
                state.shared["cameras"], _camera6_state_to_params if d == 6 else None)
            if cameras.shape[1] > d:  # the clock offsets, after the cameras
                offsets = cameras[:, d].copy()
                cameras, cameras_cov = cameras[:, :d].copy(), cameras_cov[:, :d, :d].copy()
        if layout.n_beacons:
            pool, table = state.pools["beacons"], state.tables["beacons"]
            mean, cov = mixture_moments(pool.means, pool.covs, table, w, (),
                                        state.shared["beacons"])
            m, g = layout.n_beacons, layout.range_calibration_groups
            beacons = mean[0, beacon_block_columns(layout, layout.beacons)].reshape(m, 2)
            cols = [beacon_block_columns(layout, layout.beacon(j)) for j in range(m)]
            beacons_cov = np.stack([cov[0, c, c] for c in cols])
            if g:
                calibration = mean[0, beacon_block_columns(
                    layout, layout.range_calibrations)].reshape(g, 2)
        gauge = state.gauge
        shift, missing = gauge.fit(start, start_cov, cameras, beacons)
        robot, robot_cov = gauge.apply(robot[None], robot_cov[None], shift, missing)
        if cameras is not None and cameras_cov is not None:
            cameras, cameras_cov = gauge.apply(cameras, cameras_cov, shift, missing)
        if beacons is not None and beacons_cov is not None:
            beacons, beacons_cov = gauge.apply(beacons, beacons_cov, shift, missing)
        live = sum(p.live for p in state.pools.values())
        diagnostics = {"ess": state.ess, "resampled": float(state.resampled),
                       "measurements_used": float(state.used), "pool_slots": float(live),
                       "gauge_shift_m": float(np.hypot(shift[0], shift[1])),
                       "gauge_shift_deg": float(np.degrees(shift[2]))}
        if state.monitor is not None:
            diagnostics["camera_changes"] = float(state.monitor.changes)
        scale = None if state.scale is None else w @ state.scale[0]
        return Snapshot(robot=robot[0], robot_cov=robot_cov[0], cameras=cameras,
                        cameras_cov=cameras_cov, beacons=beacons, beacons_cov=beacons_cov,
                        range_calibration=calibration, odometry_scale=scale,
                        camera_time_offset=offsets, diagnostics=diagnostics)

    # -- one update ---------------------------------------------------------------------------

    def _candidates(self, recording: Recording) -> str | None:
        """What a camera measurement weighs: ``blobs`` (every blob of a rig with a blob table),
        ``detection`` (its one detection, with an outlier mixture), or None (the plain
        Gaussian)."""
        cfg = self.config
        rig = recording.cameras
        if rig is None:
            return None
        if cfg.associate and rig.blobs is not None:
            return "blobs"
        return "detection" if cfg.outlier_probability > 0.0 else None

    def _update(self, state: RBPFState, prior_mean: FloatArray, prior_cov: FloatArray, k: int,
                recording: Recording, rng: np.random.Generator,
                previous: FloatArray | None = None,
                increment: FloatArray | None = None) -> RBPFState:
        """Propose, weight, update the observed sensors and resample for frame k, from the
        per-particle Gaussian ``prior_mean (N, 3)``, ``prior_cov (N, 3, 3)`` of the pose."""
        cfg = self.config
        measurements = frame_measurements(recording, k, self._candidates(recording),
                                          state.velocity)
        pools, tables, shared = state.pools, state.tables, dict(state.shared)
        log_w = state.log_weights
        if not measurements:
            if previous is None:  # frame 0 without measurements: a draw from the prior
                poses = _draw(prior_mean, prior_cov, rng)
            elif state.scale is not None:  # the calibrated motion differs per particle
                poses = _draw(prior_mean, prior_cov, rng)
            else:
                assert increment is not None
                poses = models.sample_motion(previous, increment, recording.odometry_noise, rng)
            _, ess = normalize_log_weights(log_w)
            return state.moved(poses, log_w, tables, ess,
                               scale=self._calibrated(state, previous, poses, increment,
                                                      recording))
        sensors = [(m, pools[m.pool].means[tables[m.pool][:, m.column]],
                    pools[m.pool].covs[tables[m.pool][:, m.column]]) for m in measurements]
        sensors = choose_blobs(sensors, prior_mean, prior_cov, normalized_weights(log_w))
        proposal = propose(prior_mean, prior_cov, sensors, cfg.proposal_iterations, rng,
                           cfg.gate_probability, cfg.outlier_probability,
                           want_nis=state.monitor is not None)
        poses = proposal.poses
        for (meas, means, covs), ok in zip(sensors, proposal.valid, strict=True):
            rows = np.flatnonzero(ok)
            if rows.size == 0:
                continue
            # Rows whose sampled pose is behind the camera (rare: the robot at its edge of
            # view) give no update; their arithmetic may overflow before they are dropped.
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                new_means, new_covs, front = iterated_update(poses[rows], means[rows],
                                                             covs[rows], meas, cfg.iterations)
            rows, new_means, new_covs = rows[front], new_means[front], new_covs[front]
            if rows.size == 0:
                continue
            # In place: the tables, like the pools, pass from this state to the next.
            pool, table = pools[meas.pool], tables[meas.pool]
            pool.release(table[rows, meas.column])
            table[rows, meas.column] = pool.add(new_means, new_covs)
            if shared[meas.pool][meas.column]:
                shared[meas.pool] = shared[meas.pool].copy()
                shared[meas.pool][meas.column] = False
        monitor = state.monitor
        if monitor is not None:
            monitor = self._watch(monitor, sensors, proposal, normalized_weights(log_w),
                                  recording, pools["cameras"], tables["cameras"])
        scale = self._calibrated(state, previous, poses, increment, recording)
        log_w, ess = normalize_log_weights(log_w + proposal.log_likelihood)
        resampled = ess < cfg.resample_threshold * poses.shape[0] or cfg.resample_threshold >= 1.0
        starts = state.starts
        if resampled:
            n = poses.shape[0]
            idx = get_resampler(cfg.resampler)(normalized_weights(log_w), n, rng)
            poses = poses[idx]
            starts = starts[idx]
            tables = {name: t[idx] for name, t in tables.items()}
            for name, pool in pools.items():
                pool.recount([tables[name]])
            shared = {name: np.all(t == t[:1], axis=0) for name, t in tables.items()}
            log_w = np.full(n, -math.log(n))
            if scale is not None:
                scale = (scale[0][idx], scale[1][idx])
        return state.moved(poses, log_w, tables, ess, starts, shared, resampled,
                           len(measurements), scale, monitor)

    def _calibrated(self, state: RBPFState, previous: FloatArray | None, poses: FloatArray,
                    increment: FloatArray | None, recording: Recording
                    ) -> tuple[FloatArray, FloatArray] | None:
        """Each particle's wheel-scale Gaussian after its sampled step ``previous -> poses``
        (:func:`update_scale`); unchanged at frame 0 and without calibration."""
        if state.scale is None or previous is None or increment is None:
            return state.scale
        return update_scale(state.scale[0], state.scale[1], increment,
                            models.se2_between(previous, poses), recording.odometry_noise)

    def _watch(self, monitor: ChangeMonitor,
               sensors: list[tuple[SensorMeasurement, FloatArray, FloatArray]],
               proposal: Proposal, weights: FloatArray, recording: Recording,
               pool: GaussianPool, table: IntArray) -> ChangeMonitor:
        """Record each camera detection of the frame as an outlier or not (the particles'
        weighted majority, ``weights (N,)`` before the frame, has its normalized innovation
        squared above ``change_chi2`` or gated it out) and re-open every camera that moved."""
        cfg = self.config
        for (meas, _, _), ok, nis, seen in zip(sensors, proposal.valid, proposal.nis,
                                                proposal.in_view, strict=True):
            if meas.pool != "cameras":
                continue
            # A detection while the robot is out of view is clutter (a person), not a
            # moved camera: only particles that see the robot in the image judge it.
            applies = np.isfinite(nis) & seen
            if not applies.any():
                continue
            far = applies & ((nis > cfg.change_chi2) | ~ok)
            share = float(weights[far].sum() / weights[applies].sum())
            monitor, moved = monitor.record(meas.column, share > 0.5, cfg.change_count)
            if moved:
                self._reopen(pool, table, meas.column, recording)
        return monitor

    def _reopen(self, pool: GaussianPool, table: IntArray, camera: int,
                recording: Recording) -> None:
        """Every particle's Gaussian of ``camera`` back to the prior's covariance around its
        current mean (a clock offset keeps its variance; the cross-covariances go), in new
        slots; in place, like an update."""
        slots, inverse = np.unique(table[:, camera], return_inverse=True)
        means = pool.means[slots].copy()
        covs = pool.covs[slots].copy()
        d = recording.layout.camera_dim
        reopened = np.zeros_like(covs)
        reopened[:, :d, :d] = _camera_cov_at(recording, np.full(slots.size, camera), means)
        reopened[:, d:, d:] = covs[:, d:, d:]
        pool.release(table[:, camera])
        fresh = pool.add(means, reopened)
        pool.refs[fresh] = np.bincount(inverse, minlength=slots.size)
        table[:, camera] = fresh[inverse]


def _camera_cov_at(recording: Recording, cameras: IntArray, means: FloatArray) -> FloatArray:
    """The prior covariances ``(k, d, d)`` of cameras ``(k,)`` in the pool's form at camera
    states ``(k, D)``: a 6-DOF camera's carried to the tangent at that state's camera."""
    cov = np.array(recording.prior.camera_cov, dtype=float)[cameras]
    if recording.layout.camera_dim != 6:
        return cov
    to_tangent = models.camera6_params_to_tangent(means[:, :6])
    return _sym(to_tangent @ cov @ np.swapaxes(to_tangent, 1, 2))


def update_scale(mean: FloatArray, cov: FloatArray, measured: FloatArray, sampled: FloatArray,
                 noise: models.OdometryNoise) -> tuple[FloatArray, FloatArray]:
    """The particles' wheel-scale Gaussians after one step (an EKF update each).

    mean ``(N, 2)``, cov ``(N, 2, 2)`` over ``[s_t, s_r]``; measured ``(3,)``: the odometry
    increment (m, m, rad); sampled ``(N, 3)``: each particle's step between its last two poses.
    Given its path, a particle's step is the calibrated increment plus the odometry noise,
    ``sampled = calibrate_increments(measured, s) + e``, ``e ~ N(0, odometry_covariance)``:
    a measurement of s, linearized at the mean (the scale is conditionally Gaussian given the
    path, as a landmark is in FastSLAM).
    """
    predicted = models.calibrate_increments(measured, mean)
    h = models.calibrate_increments_jacobian(measured, mean)
    r = sampled - predicted
    r[:, 2] = models.wrap_angle(r[:, 2])
    s = _sym(h @ cov @ np.swapaxes(h, 1, 2) + models.odometry_covariance(predicted, noise))
    gain = cov @ np.swapaxes(h, 1, 2) @ inverse_and_logdet(s)[0]
    new_mean = mean + np.einsum("nij,nj->ni", gain, r)
    i_kh = np.eye(2) - gain @ h
    new_cov = (i_kh @ cov @ np.swapaxes(i_kh, 1, 2)
               + gain @ models.odometry_covariance(predicted, noise) @ np.swapaxes(gain, 1, 2))
    return new_mean, _sym(new_cov)


@dataclass(frozen=True)
class GaugePrior:
    """What fixes the gauge: the rigid motion of the whole scene (robot path and every sensor
    together) that no measurement sees, so that only the priors on the robot's start pose and
    on the sensors determine it.

    Resampling forgets it: descendants of a few ancestors share those ancestors' start poses,
    so the cloud's gauge wanders and its spread shrinks (the long-run inconsistency of FastSLAM,
    Bailey et al. 2006). The snapshot therefore takes the gauge from the priors in closed form:
    the small rigid motion ``delta = (tx, ty, theta)`` (m, m, rad; rotation about the prior start
    position) that best fits the cloud's start pose and sensor means to their priors (one
    Gauss-Newton step of the weighted least squares), applied to every reported pose, with the
    part of its posterior covariance ``Lambda^-1`` that the cloud's own start-pose spread no
    longer holds added to every reported covariance.

    pivot ``(2,)`` m; start_mean ``(3,)``, start_info ``(3, 3)``; camera_mean ``(n, d)``,
    camera_info ``(n, d, d)`` (d = 3 for planar cameras; 6 for 6-DOF ones, whose x, y and yaw
    the gauge moves, their height, roll and pitch staying); beacon_mean ``(m, 2)``,
    beacon_info ``(m, 2, 2)``.
    """

    pivot: FloatArray
    start_mean: FloatArray
    start_info: FloatArray
    camera_mean: FloatArray
    camera_info: FloatArray
    beacon_mean: FloatArray
    beacon_info: FloatArray

    @classmethod
    def of(cls, recording: Recording) -> GaugePrior:
        """The recording's priors (the surveyed beacon prior, not the range initializer's
        fit, which the ranges themselves made)."""
        p = recording.prior
        mean = np.array(p.robot_mean, dtype=float)
        def info(cov: FloatArray, d: int) -> FloatArray:
            c = np.asarray(cov, dtype=np.float64).reshape(-1, d, d)
            return np.asarray(np.linalg.inv(c) if c.shape[0] else c, dtype=np.float64)

        d = recording.camera_dim
        return cls(mean[:2].copy(), mean, info(p.robot_cov, 3)[0],
                   np.array(p.camera_mean, dtype=float).reshape(-1, d), info(p.camera_cov, d),
                   np.array(p.beacon_mean, dtype=float).reshape(-1, 2), info(p.beacon_cov, 2))

    def camera_jacobian(self, cameras: FloatArray) -> FloatArray:
        """``(k, d, 3)`` derivative of cameras ``(k, d)`` w.r.t. delta at delta = 0: a planar
        camera's is a pose's (:meth:`jacobian`); a 6-DOF camera's x and y move as a point's
        and its yaw turns with theta."""
        if cameras.shape[1] == 3:
            return self.jacobian(cameras)
        jac = np.zeros((cameras.shape[0], 6, 3))
        jac[:, :2] = self.jacobian(cameras)[:, :2]
        jac[:, 5, 2] = 1.0
        return jac

    def jacobian(self, points: FloatArray) -> FloatArray:
        """``(k, 3, 3)`` derivative of poses ``(k, 3)`` (or ``(k, 2)`` points: the first two
        rows apply) w.r.t. delta at delta = 0."""
        jac = np.zeros((points.shape[0], 3, 3))
        jac[:, 0, 0] = jac[:, 1, 1] = jac[:, 2, 2] = 1.0
        jac[:, 0, 2] = -(points[:, 1] - self.pivot[1])
        jac[:, 1, 2] = points[:, 0] - self.pivot[0]
        return jac

    def fit(self, start: FloatArray, start_cov: FloatArray, cameras: FloatArray | None,
            beacons: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """The gauge shift delta ``(3,)`` and the covariance ``(3, 3)`` to add, from the
        cloud's start pose ``(3,)`` with its spread ``(3, 3)`` and sensor means."""
        terms: list[tuple[FloatArray, FloatArray, FloatArray]] = []
        r0 = start - self.start_mean
        r0[2] = float(models.wrap_angle(r0[2]))
        terms.append((self.jacobian(start[None])[0], self.start_info, r0))
        if cameras is not None:
            rc = cameras - self.camera_mean
            if cameras.shape[1] == 3:
                rc[:, 2] = models.wrap_angle(rc[:, 2])
            else:
                rc[:, 3:] = models.wrap_angle(rc[:, 3:])
            for jac, info, r in zip(self.camera_jacobian(cameras), self.camera_info, rc,
                                    strict=True):
                terms.append((jac, info, r))
        if beacons is not None:
            rb = beacons - self.beacon_mean
            for jac, info, r in zip(self.jacobian(beacons), self.beacon_info, rb, strict=True):
                terms.append((jac[:2], info, r))
        lam = sum(j.T @ i @ j for j, i, _ in terms)
        grad = sum(j.T @ i @ r for j, i, r in terms)
        shift = np.asarray(-np.linalg.solve(lam, grad), dtype=np.float64)
        posterior = _sym(np.linalg.inv(lam))
        # Only the part of the gauge's posterior the cloud's spread no longer holds.
        values, vectors = np.linalg.eigh(_sym(posterior - start_cov))
        missing = (vectors * np.maximum(values, 0.0)) @ vectors.T
        return shift, _sym(missing)

    def apply(self, poses: FloatArray, covs: FloatArray, shift: FloatArray,
              missing: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Poses ``(k, 3)``, points ``(k, 2)`` or 6-DOF cameras ``(k, 6)`` and their
        covariances moved by the rigid motion delta, with the gauge covariance
        ``missing (3, 3)`` added."""
        d = poses.shape[1]
        c, s = math.cos(shift[2]), math.sin(shift[2])
        rot = np.array([[c, -s], [s, c]])
        out = poses.copy()
        out[:, :2] = (poses[:, :2] - self.pivot) @ rot.T + self.pivot + shift[:2]
        turn = np.eye(d)
        turn[:2, :2] = rot
        if d == 3:
            out[:, 2] = models.wrap_angle(poses[:, 2] + shift[2])
        if d == 6:
            out[:, 5] = models.wrap_angle(poses[:, 5] + shift[2])
        jac = self.camera_jacobian(out) if d == 6 else self.jacobian(out)[:, :d]
        cov = turn @ covs @ turn.T + jac @ missing @ np.swapaxes(jac, 1, 2)
        return out, _sym(cov)


@functools.cache
def _chi2_limit(probability: float, dof: int) -> float:
    return float(stats.chi2.ppf(probability, dof))


@dataclass(frozen=True)
class Proposal:
    """What :func:`propose` gives for N particles: the sampled poses ``(N, 3)``, their
    log-likelihoods ``(N,)`` and, per measurement, the particles ``(N,)`` whose sensor takes
    it (the robot in front of the sensor's mean, inside the gate), the normalized
    innovation squared ``(N,)`` of each particle (NaN where the model does not apply) and, for
    a camera, the particles ``(N,)`` that predict the robot inside its image."""

    poses: FloatArray
    log_likelihood: FloatArray
    valid: list[BoolArray]
    nis: list[FloatArray]
    in_view: list[BoolArray]


def propose(prior_mean: FloatArray, prior_cov: FloatArray,
            sensors: list[tuple[SensorMeasurement, FloatArray, FloatArray]], iterations: int,
            rng: np.random.Generator, gate_probability: float = 1.0,
            outlier_probability: float = 0.0, want_nis: bool = False) -> Proposal:
    """FastSLAM 2.0 proposal and weight for N particles.

    prior_mean ``(N, 3)``, prior_cov ``(N, 3, 3)``: each particle's Gaussian over its pose
    before the frame's measurements; sensors: per measurement, the particles' sensor means
    ``(N, d)`` and covariances ``(N, d, d)``. Each measurement is linearized at the sensor mean
    and the current linearization pose (first the prior mean, then the proposal's mean);
    ``Z = H P H^T + R`` is its noise once the sensor is marginalized, and
    ``Lambda = prior_cov^-1 + sum A^T Z^-1 A``, ``b = sum A^T Z^-1 r`` (A the Jacobian w.r.t.
    the robot, r the innovation at the prior mean) give the proposal ``N(prior_mean +
    Lambda^-1 b, Lambda^-1)``. The log-weight is the log-density of the measurements under
    the linearized model, ``log N(r; 0, Z + A prior_cov A^T)``, evaluated through the matrix
    determinant lemma and Woodbury so it needs 3 x 3 and k x k solves only.

    gate_probability < 1: a measurement whose innovation lies outside this probability of its
    predictive Gaussian is not used for that particle, which gets the density at the gate.

    A camera measurement with blobs (``meas.blobs``) is weighed as the mixture of
    :func:`models.blob_log_likelihood` (``outlier_probability`` w): the Gaussian term of the
    blob the particle updates with is exchanged for the mixture over every blob at the
    mixture's covariance, and a particle that gates that blob out takes the mixture (w > 0) or
    the density at the gate (w = 0). want_nis: compute every particle's normalized
    innovation squared even without a gate (change detection).
    """
    n = prior_mean.shape[0]
    prior_info, prior_logdet = inverse_and_logdet(prior_cov)
    lin = prior_mean
    info = prior_info
    b = np.zeros((n, 3))
    quad = np.zeros(n)
    logdet_z = np.zeros(n)
    outside = np.zeros(n)
    valid: list[BoolArray] = []
    nis_all: list[FloatArray] = []
    in_view: list[BoolArray] = []
    for it in range(iterations):
        info = prior_info.copy()
        b = np.zeros((n, 3))
        quad = np.zeros(n)
        logdet_z = np.zeros(n)
        outside = np.zeros(n)
        valid = []
        nis_all = []
        in_view = []
        offset = _wrapped(prior_mean - lin, (2,))
        for meas, means, covs in sensors:
            h, a, jac, ok = meas.predict(lin, means)
            ok = ok.copy()
            rows = np.flatnonzero(ok)
            if rows.size < n and meas.outside_log_likelihood is not None:
                away = np.flatnonzero(~ok)
                outside[away] += meas.outside_log_likelihood(lin[away], means[away])
            k = meas.z.size
            nis_meas = np.full(n, np.nan)
            mixture = gaussian = None
            if (rows.size and meas.blobs is not None and meas.blob_cov is not None
                    and (meas.blobs.shape[0] > 1 or outlier_probability > 0.0)):
                # The mixture over every blob at the predicted pixel of the prior mean (one
                # blob and no clutter: the Gaussian itself, left as it is).
                pixel = h[rows] + np.einsum("nkj,nj->nk", a[rows], offset[rows])
                mixture = models.blob_log_likelihood(pixel, meas.blobs, meas.blob_cov,
                                                     outlier_probability, meas.image_area)
            if rows.size and (gate_probability < 1.0 or want_nis or mixture is not None):
                # The innovation under the whole predictive covariance (pose, sensor, noise):
                # beyond the gate the linearization is not to be trusted, and the particle
                # gets the likelihood at the gate instead (continuous, the same for all).
                a_r, j_r = a[rows], jac[rows]
                s_cov = _sym(j_r @ covs[rows] @ np.swapaxes(j_r, 1, 2) + meas.R
                             + a_r @ prior_cov[rows] @ np.swapaxes(a_r, 1, 2))
                s_info, s_logdet = inverse_and_logdet(s_cov)
                innov = meas.z - h[rows] - np.einsum("nkj,nj->nk", a_r, offset[rows])
                nis = np.einsum("nk,nkl,nl->n", innov, s_info, innov)
                nis_meas[rows] = nis
                if mixture is not None and meas.blobs is not None:
                    # The Gaussian term of the blob the particle updates with, which the
                    # mixture replaces in its weight; a particle to which that blob is more
                    # likely clutter or another blob than the robot leaves its camera as it is
                    # (weighed by the mixture alone).
                    gaussian = -0.5 * (nis + s_logdet + k * models.LOG_2PI)
                    robot_share = (math.log((1.0 - outlier_probability) / meas.blobs.shape[0])
                                   + gaussian - mixture)
                    unlikely = robot_share < math.log(0.5)
                    if unlikely.any():
                        outside[rows[unlikely]] += mixture[unlikely]
                        ok[rows[unlikely]] = False
                        keep = ~unlikely
                        rows, nis, s_logdet = rows[keep], nis[keep], s_logdet[keep]
                        mixture, gaussian = mixture[keep], gaussian[keep]
                        a_r, j_r = a_r[keep], j_r[keep]
                if gate_probability < 1.0:
                    limit = _chi2_limit(gate_probability, k)
                    far = nis > limit
                    if far.any():
                        at_gate = -0.5 * (limit + s_logdet[far] + k * models.LOG_2PI)
                        if mixture is not None and outlier_probability > 0.0:
                            at_gate = mixture[far]  # the mixture's clutter term holds them
                        outside[rows[far]] += at_gate
                        ok[rows[far]] = False
                        if mixture is not None and gaussian is not None:
                            mixture, gaussian = mixture[~far], gaussian[~far]
                        rows = rows[~far]
            valid.append(ok)
            nis_all.append(nis_meas)
            seen = np.zeros(n, dtype=bool)
            if meas.image_size is not None:
                pixel_at_prior = h + np.einsum("nkj,nj->nk", a, offset)
                seen = (ok | np.isfinite(nis_meas)) & np.all(
                    (pixel_at_prior >= 0.0) & (pixel_at_prior <= np.asarray(meas.image_size)),
                    axis=1)
            in_view.append(seen)
            if rows.size == 0:
                continue
            if mixture is not None and gaussian is not None:
                outside[rows] += mixture - gaussian
            a_r, j_r, p_r = a[rows], jac[rows], covs[rows]
            z_cov = _sym(j_r @ p_r @ np.swapaxes(j_r, 1, 2) + meas.R)
            z_info, z_logdet = inverse_and_logdet(z_cov)
            r = meas.z - h[rows] - np.einsum("nkj,nj->nk", a_r, offset[rows])
            at_zi = np.swapaxes(a_r, 1, 2) @ z_info
            info[rows] += at_zi @ a_r
            b[rows] += np.einsum("njk,nk->nj", at_zi, r)
            quad[rows] += np.einsum("nk,nkl,nl->n", r, z_info, r)
            logdet_z[rows] += z_logdet + k * models.LOG_2PI
        info = _sym(info)
        cov_raw, info_logdet = inverse_and_logdet(info)
        cov = _sym(cov_raw)
        mean = prior_mean + np.einsum("nij,nj->ni", cov, b)
        mean[:, 2] = models.wrap_angle(mean[:, 2])
        if it + 1 < iterations:
            lin = mean
    poses = _draw(mean, cov, rng)
    log_lik = (-0.5 * (quad - np.einsum("ni,nij,nj->n", b, cov, b) + logdet_z
                       + info_logdet + prior_logdet)
               + outside)
    return Proposal(poses, log_lik, valid, nis_all, in_view)


def _draw(mean: FloatArray, cov: FloatArray, rng: np.random.Generator) -> FloatArray:
    """One draw per row of ``N(mean (N, 3), cov (N, 3, 3))``, yaw wrapped."""
    chol = np.linalg.cholesky(cov)
    out = mean + np.einsum("nij,nj->ni", chol, rng.standard_normal(mean.shape))
    out[:, 2] = models.wrap_angle(out[:, 2])
    return out


def mixture_moments(means: FloatArray, covs: FloatArray, table: IntArray, weights: FloatArray,
                    angle_cols: tuple[int, ...], shared: BoolArray | None = None,
                    to_params: Callable[[FloatArray], FloatArray] | None = None
                    ) -> tuple[FloatArray, FloatArray]:
    """Moments of each sensor's Gaussian mixture over the particles.

    means ``(M, d)``, covs ``(M, d, d)``: the pool; table ``(N, L)`` slots per particle and
    sensor; weights ``(N,)`` normalized. Returns means ``(L, d)`` (circular at angle columns)
    and covariances ``(L, d, d)``: the weighted covariances plus the weighted spread of the
    means. Slots shared by several particles are gathered once with their summed weight.
    shared ``(L,)``: True for sensors every particle references one slot of (computed from
    the table when not given). to_params: for covariances over a tangent at each mean, the
    map ``(k, d, d)`` of means ``(k, d)`` that carries them to the mean's parameters (the
    moments are over the parameters).
    """
    # A sensor every particle shares one Gaussian of (the usual case for the sensors not
    # seen lately: resampling spreads one ancestor's slot) is that Gaussian: no weighting.
    if shared is None:
        shared = np.all(table == table[:1], axis=0)
    def params_cov(slots: IntArray) -> FloatArray:
        if to_params is None:
            return covs[slots]
        carry = to_params(means[slots])
        return np.asarray(carry @ covs[slots] @ np.swapaxes(carry, 1, 2), dtype=np.float64)

    out_mean = np.array(means[table[0]])
    out_cov = np.array(params_cov(table[0]))
    for c in np.flatnonzero(~shared):
        slots, inverse = np.unique(table[:, c], return_inverse=True)
        w = np.asarray(np.bincount(inverse, weights=weights, minlength=slots.size),
                       dtype=np.float64)
        m = means[slots]
        mean = weighted_mean(m, w, angle_cols)
        cov = (np.einsum("s,sij->ij", w, params_cov(slots))
               + weighted_covariance(deviations(m, mean, angle_cols), w))
        out_mean[c] = mean
        out_cov[c] = _sym(cov)
    return out_mean, out_cov


def _beacon_block_prior(recording: Recording, use_initializer: bool
                        ) -> tuple[FloatArray, FloatArray]:
    """Mean ``(D_b,)`` and block-diagonal covariance ``(D_b, D_b)`` of the beacon block."""
    layout = recording.layout
    prior = recording.prior
    beacon_mean = np.array(prior.beacon_mean, dtype=float)
    beacon_cov = np.array(prior.beacon_cov, dtype=float)
    guess = range_initial_guess(recording) if use_initializer else None
    if guess is not None:
        beacon_mean, beacon_cov = guess
    dim = beacon_block_dim(layout)
    mean = np.zeros(dim)
    cov = np.zeros((dim, dim))
    for j in range(layout.n_beacons):
        sl = beacon_block_columns(layout, layout.beacon(j))
        mean[sl] = beacon_mean[j]
        cov[sl, sl] = beacon_cov[j]
    for g in range(layout.range_calibration_groups):
        sl = beacon_block_columns(layout, layout.range_calibration_group(g))
        mean[sl] = prior.range_calibration_mean[g]
        cov[sl, sl] = prior.range_calibration_cov[g]
    return mean, cov
