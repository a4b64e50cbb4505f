"""GTSAM factor-graph smoothers of the SLAC problem: a Levenberg-Marquardt batch and iSAM2.

Both optimize the same graph (:mod:`slacbench.estimators.gtsam_factors`): the recording's priors, one
built-in ``BetweenFactorPose2`` per odometry increment with the motion model's noise, and one
factor per measurement -- for a camera detection either the shared model's pixel
``CustomFactor`` (``formulation="custom"``) or the equivalent built-in
``BearingRangeFactorPose2`` (``formulation="builtin"``, :mod:`slacbench.estimators.gtsam_builtin`), and
for a range the shared range factor. ``robust`` wraps the measurement factors in a Huber, Cauchy
or Tukey kernel for outlier detections.

Initial values: cameras at their prior means, beacons (range data) from
:func:`slacbench.estimators.range_init.initialize_beacons`, the robot by dead reckoning from the
prior start pose (iSAM2 predicts each new pose from its current estimate of the previous one);
the priors in the graph stay the recording's, so nothing is counted twice. ``gtsam-batch``
starts Levenberg-Marquardt by default from one iSAM2 pass over the frames
(``initialization="isam2"``, :func:`incremental_start`) rather than from dead reckoning: on a
long drive dead reckoning drifts metres away and the batch solve from there can settle in a
wrong minimum, while the incremental pass corrects every pose as it is added. Covariances are GTSAM
marginals converted from its body-frame tangent to additive world ``[x, y, yaw]``
(:func:`slacbench.core.models.tangent_cov_to_world`).

6-DOF cameras (``CameraRig.camera_dim == 6``) are ``Pose3`` variables: ``formulation="custom"``
is the shared ``project6`` pixel factor; ``formulation="builtin"`` GTSAM's projection factor with
a point variable per frame (:class:`slacbench.estimators.gtsam_builtin.BuiltinCamera6Factors`,
the same minimum, about 7x less CPU; lenses with k3 != 0 refused). Camera estimates and
covariances are over ``[x, y, z, roll, pitch, yaw]`` (marginals carried from the ``Pose3``
tangent by :func:`slacbench.core.models.camera6_tangent_to_params`).

Faults (issue 14; :class:`SmootherConfig`, every one off or inert by default). ``associate``:
with a blob table each camera's pixel at a frame is the blob nearest the projection of the
current estimate (:func:`~slacbench.core.models.associate_blobs` under the innovation
covariance, gated by ``gate_chi2``); iSAM2 chooses when it adds the frame, the batch in its
iSAM2 start pass and once more from its own solution (and solves again if a choice changed).
``change_detection``: iSAM2 runs the run test of the config on each camera's normalized
innovations and, when it fires, gives the camera a new variable (:func:`camera_key` with a
segment, a prior as loose as the recording's around the current estimate, no factor to the
old one) from the run's first frame, moving that run's factors onto it; the batch keeps the
pass's splits its solution supports (:func:`merge_unchanged`), looks for further ones by a
likelihood-ratio split of each camera's detections (:func:`change_points`, the candidates
decided by full solves) and reports at each frame the variable each camera used then
(diagnostic ``camera_changes``). ``calibrate_odometry``: a wheel scale ``[s_t, s_r]`` with the
recording's prior, odometry through
:func:`~slacbench.estimators.gtsam_factors.calibrated_odometry_factor`.
``estimate_time_offset``: one clock offset per camera with the recording's prior, each pixel
factor projecting the robot shifted by it at the odometry's body velocity (custom formulation
only). A common offset of every camera is nearly a time shift of the whole path, which little
but the start prior tells apart (the bound's offset std on paper-3cam is 30-40 ms).

``gtsam-batch`` returns the smoothed trajectory and the final calibration (repeated for every
frame; its whole wall time is booked on the last frame). ``gtsam-isam2`` adds each frame's new
factors and values only, and reports after every update the current robot pose and camera /
beacon estimates with their marginal covariances, i.e. the online (filtered) estimate;
its final smoothed trajectory is in ``diagnostics`` as ``smoothed_x`` / ``smoothed_y`` /
``smoothed_yaw``.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import (
    associate_blobs,
    body_velocity,
    calibrate_increments,
    camera6_retract,
    camera6_tangent_to_params,
    motion_predict,
    odometry_covariance,
    project,
    project6,
    project6_jacobians,
    project_jacobians,
    shift_pose,
    shift_pose_jacobians,
    tangent_cov_to_world,
)
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators import gtsam_builtin
from slacbench.estimators.base import (
    ConfigError,
    Estimate,
    Estimator,
    OnlineEstimator,
    Snapshot,
)
from slacbench.estimators.fault_settings import FaultSettings
from slacbench.estimators.gtsam_builtin import BuiltinCamera6Factors, BuiltinCameraFactors, lens_refusal
from slacbench.estimators.gtsam_factors import (
    ROBUST_DEFAULT_K,
    CameraFactors,
    CameraObservation,
    MeasurementFactors,
    beacon_key,
    build_graph,
    calibrated_odometry_factor,
    calibration_key,
    camera_arrays,
    camera_factors,
    camera_key,
    camera_prior_factor,
    camera_tangent_cov,
    camera_value,
    frame_factors,
    initial_values,
    measurement_factors,
    odometry_factor,
    odometry_scale_key,
    odometry_scale_prior,
    pose2,
    pose3_array,
    pose_array,
    prior_factors,
    range_factors,
    robot_key,
    time_offset_key,
    time_offset_priors,
)
from slacbench.estimators.range_init import range_initial_guess

FloatArray = NDArray[np.float64]

FORMULATIONS = ("custom", "builtin")
INITIALIZATIONS = ("isam2", "dead-reckoning")
ROBUST_KERNELS = ("none", *ROBUST_DEFAULT_K)


@dataclass(frozen=True)
class SmootherConfig(FaultSettings):
    """Settings shared by both smoothers, each declared with its unit, bounds and doc.

    The fault settings (:class:`~slacbench.estimators.fault_settings.FaultSettings`, and this
    module's doc) leave a recording without a blob table exactly as before. associate takes per
    camera and frame the blob nearest the projection of the current estimate;
    estimate_time_offset needs formulation=custom. With change detection a gated-out
    detection counts as an outlier, and a moved camera's variable is split at the first of
    the outliers.
    """

    formulation: str = setting(
        "custom", choices=FORMULATIONS,
        doc="custom: pixel CustomFactor from the shared model; builtin: BearingRangeFactorPose2 "
        "with the pixel noise propagated (6-DOF cameras: GenericProjectionFactorCal3DS2 on a "
        "point variable per frame)")
    robust: str = setting("none", choices=ROBUST_KERNELS, doc="robust kernel of the measurements")
    robust_k: float = setting(
        0.0, unit="1", low=0,
        doc="kernel threshold in whitened units (0: the 95 %-efficiency default)")
    covariances: bool = setting(True, doc="compute marginal covariances")
    # inf is allowed: no gate, as 0
    gate_chi2: float = setting(
        0.0, unit="1", low=0, allow_inf=True,
        doc="gate of association on the squared Mahalanobis distance under the innovation "
        "covariance (0: none, the nearest blob always, judged by robust)")
    def _check(self) -> None:
        super()._check()
        if self.formulation == "builtin" and self.estimate_time_offset:
            raise ConfigError("estimate_time_offset needs formulation=custom (GTSAM's built-in "
                              "camera factors cannot shift the robot pose by a clock offset)")

    @property
    def kernel(self) -> str | None:
        return None if self.robust == "none" else self.robust

    @property
    def kernel_k(self) -> float | None:
        return None if self.robust_k == 0 else self.robust_k

    def chooses_blobs(self, recording: Recording) -> bool:
        """Whether the smoother associates blobs on ``recording`` (it has a blob table)."""
        rig = recording.cameras
        return self.associate and rig is not None and rig.blobs is not None

    def models_faults(self, recording: Recording) -> bool:
        """Whether any fault setting changes the graph of ``recording`` (else the smoother
        runs exactly as without them)."""
        return (self.chooses_blobs(recording) or self.change_detection
                or self.calibrate_odometry or self.estimate_time_offset)

    def fault_settings(self) -> dict[str, Any]:
        """The fault fields, to carry into the config of a start pass."""
        return {name: getattr(self, name) for name in FAULT_FIELDS}


#: The :class:`SmootherConfig` fields of the fault models.
FAULT_FIELDS = ("associate", "gate_chi2", "change_detection", "change_window", "change_count",
                "change_chi2", "calibrate_odometry", "estimate_time_offset")


@dataclass(frozen=True)
class BatchSmootherConfig(SmootherConfig):
    """:class:`SmootherConfig` plus where Levenberg-Marquardt starts, its iteration limit and
    tolerances."""

    initialization: str = setting(
        "isam2", choices=INITIALIZATIONS,
        doc="isam2: the estimate of one iSAM2 pass over the frames; dead-reckoning: the robot "
        "by dead reckoning, sensors at their priors (cheaper, but a long drive's drift can "
        "lead the solve to a wrong minimum)")
    max_iterations: int = setting(100, low=1, doc="Levenberg-Marquardt iteration limit")
    relative_tolerance: float = setting(1e-6, unit="1", low=0, low_open=True,
                                        doc="Levenberg-Marquardt relative error tolerance")
    absolute_tolerance: float = setting(1e-6, unit="1", low=0, low_open=True,
                                        doc="Levenberg-Marquardt absolute error tolerance")


#: iSAM2's relinearization threshold by camera model (``CameraRig.camera_dim``), see
#: :class:`Isam2SmootherConfig`.
RELINEARIZE_THRESHOLD = {3: 0.1, 6: 0.01}


@dataclass(frozen=True)
class Isam2SmootherConfig(SmootherConfig):
    """:class:`SmootherConfig` plus iSAM2's relinearization settings.

    GTSAM's defaults, 0.1 and 10, suit planar cameras: on Plaza2 relinearizing every update at
    0.05 diverged and was 10x slower, while these stay within 3 cm of the batch solution.
    6-DOF cameras need 0.01: at 0.1 a camera's height, whose tangent step stays below 0.1 m,
    is never relinearized, and the final estimate stayed 1.2 cm (0.6 sigma) from the batch
    minimum, against 0.4 mm at 0.01 for 15 % more time.
    """

    relinearize_threshold: float = setting(
        0.0, low=0, doc="tangent-space change that triggers relinearizing a variable (0: the "
        "camera model's default, RELINEARIZE_THRESHOLD)")
    relinearize_skip: int = setting(10, low=1,
                                    doc="check for relinearization every this many updates")
    extra_iterations: int = setting(
        0, low=0, high=20,
        doc="additional update() calls without new factors after each frame (0: one per frame)")

    def threshold_for(self, recording: Recording) -> float:
        """The relinearization threshold used on ``recording``."""
        return self.relinearize_threshold or RELINEARIZE_THRESHOLD[recording.camera_dim]


# ----------------------------------------------------------------------------------------------
# Graph pieces shared by both smoothers
# ----------------------------------------------------------------------------------------------


def _points(recording: Recording, config: SmootherConfig) -> BuiltinCamera6Factors | None:
    """The built-in 6-DOF formulation, whose detected points are variables of their own, when
    ``config`` asks for the built-in formulation of a 6-DOF recording; else None."""
    if config.formulation == "builtin" and recording.camera_dim == 6:
        return BuiltinCamera6Factors.of(recording)
    return None


def _measurements(recording: Recording, config: SmootherConfig,
                  points: BuiltinCamera6Factors | None = None) -> MeasurementFactors:
    """The measurement-factor builder of ``config``'s formulation for ``recording``
    (``points``: its :func:`_points`)."""
    if points is not None:
        return points.measurement_factors
    if config.formulation == "builtin":
        return BuiltinCameraFactors.of(recording).measurement_factors
    return measurement_factors


def smoother_graph(recording: Recording, config: SmootherConfig) -> gtsam.NonlinearFactorGraph:
    """The whole recording's graph in the configured formulation."""
    return build_graph(recording, config.kernel, None, config.kernel_k,
                       _measurements(recording, config, _points(recording, config)))


def _refusal(name: str, config: SmootherConfig, recording: Recording) -> str | None:
    """Why smoother ``name`` cannot run on ``recording`` with ``config``, or None."""
    if config.formulation == "builtin":
        reason = lens_refusal(recording)
        if reason is not None:
            return f"{name}: {reason}"
    return None


def smoother_initial_values(recording: Recording) -> gtsam.Values:
    """Dead reckoning and prior means, with range-initialized beacons (see the module doc)."""
    values = initial_values(recording, "prior")
    guess = range_initial_guess(recording)
    if guess is not None:
        for j in range(recording.n_beacons):
            values.update(beacon_key(j), np.array(guess[0][j], dtype=float))
    return values


def _calibration_keys(recording: Recording) -> list[int]:
    return [calibration_key(g) for g in range(recording.prior.range_calibration_mean.shape[0])]


def _sensor_arrays(recording: Recording, pose_of: Callable[[int], gtsam.Pose2],
                   pose3_of: Callable[[int], gtsam.Pose3], point_of: Callable[[int], FloatArray],
                   segments: Sequence[int] | None = None
                   ) -> tuple[FloatArray | None, FloatArray | None, FloatArray | None]:
    """Cameras ``(n, d)`` (d = ``recording.camera_dim``), beacons ``(m, 2)`` and range
    calibration ``(g, 2)`` (None where the recording has none) read through ``pose_of(key)``
    (planar cameras) / ``pose3_of(key)`` (6-DOF cameras) / ``point_of(key)``; segments: each
    camera's variable (:func:`camera_key`; default the first)."""
    cams = (camera_arrays(recording, pose_of, pose3_of, segments) if recording.n_cameras
            else None)
    beacons = (np.array([point_of(beacon_key(j)) for j in range(recording.n_beacons)],
                        dtype=float) if recording.n_beacons else None)
    cal_keys = _calibration_keys(recording)
    cal = np.array([point_of(k) for k in cal_keys], dtype=float) if cal_keys else None
    return cams, beacons, cal


def _camera_covariances(marginals: gtsam.Marginals | gtsam.ISAM2, cams: FloatArray,
                        which: Sequence[int], segments: Sequence[int] | None = None
                        ) -> FloatArray:
    """Marginal covariances ``(len(which), d, d)`` of cameras ``which`` over their parameter
    vectors (``cams``: ``(n, d)`` their estimates): world-frame ``[x, y, yaw]`` for planar
    cameras, ``[x, y, z, roll, pitch, yaw]`` for 6-DOF ones (``M S M^T`` of the ``Pose3``
    tangent covariance ``S``, ``M =`` :func:`~slacbench.core.models.camera6_tangent_to_params`);
    segments: each camera's variable (:func:`camera_key`; default the first)."""
    d = cams.shape[-1]

    def key(j: int) -> int:
        return camera_key(j, 0 if segments is None else segments[j])

    if d == 6:
        out = []
        for j in which:
            m = camera6_tangent_to_params(cams[j])
            out.append(_symmetric(m @ marginals.marginalCovariance(key(j)) @ m.T))
        return np.array(out).reshape(-1, 6, 6)
    return np.array([tangent_cov_to_world(cams[j], marginals.marginalCovariance(key(j)))
                     for j in which]).reshape(-1, 3, 3)


def _beacon_covariances(marginals: gtsam.Marginals | gtsam.ISAM2,
                        which: Sequence[int]) -> FloatArray:
    """``(len(which), 2, 2)`` marginal covariances (m^2) of beacons ``which``."""
    return np.array([_symmetric(marginals.marginalCovariance(beacon_key(j)))
                     for j in which]).reshape(-1, 2, 2)


def _symmetric(c: FloatArray) -> FloatArray:
    a = np.asarray(c, dtype=float)
    return 0.5 * (a + a.T)


def _damping_graph(dims: Mapping[int, int], lam: float) -> gtsam.GaussianFactorGraph:
    """``lam * I`` on every variable's tangent (``dims``: key -> dimension) as unit-noise
    Jacobian factors."""
    damp = gtsam.GaussianFactorGraph()
    root = float(np.sqrt(lam))
    unit = {d: gtsam.noiseModel.Unit.Create(d) for d in set(dims.values())}
    for key, d in dims.items():
        damp.add(gtsam.JacobianFactor(key, np.eye(d) * root, np.zeros(d), unit[d]))
    return damp


def variable_dims(recording: Recording,
                  points: BuiltinCamera6Factors | None = None) -> dict[int, int]:
    """Tangent dimension of every variable of the recording's graph, by key (``points``: the
    built-in 6-DOF formulation's, whose point variables are added)."""
    dims = {robot_key(k): 3 for k in range(recording.n_frames)}
    if points is not None:
        dims.update({key: 3 for key in points.point_keys()})
    dims.update({camera_key(j): recording.camera_dim for j in range(recording.n_cameras)})
    dims.update({beacon_key(j): 2 for j in range(recording.n_beacons)})
    dims.update({key: 2 for key in _calibration_keys(recording)})
    return dims


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                        dims: Mapping[int, int], max_iterations: int = 100, relative_tolerance: float = 1e-6,
                        absolute_tolerance: float = 1e-6) -> tuple[gtsam.Values, int]:
    """Levenberg-Marquardt with the graph linearized from Python; returns (values, iterations).

    dims: tangent dimension of every variable (:func:`variable_dims`).

    GTSAM's own optimizer hands its internal ``Values`` to every Python ``CustomFactor``
    callback, which the bindings copy each time: the cost then grows with the number of
    variables times the number of custom factors (on Plaza2, 5x slower than this loop at 1500
    frames and getting worse). Linearizing a Python-held ``Values`` avoids that copy. The
    damping is ``lambda * I`` (GTSAM's default, lambda from 1e-5, factor 10).
    """
    lam, lam_max = 1e-5, 1e10
    current = values
    error = graph.error(current)
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 -- reported after the loop
        linear = graph.linearize(current)
        accepted = False
        while lam <= lam_max:
            damped = linear.clone()
            damped.push_back(_damping_graph(dims, lam))
            delta = damped.optimize()
            candidate = current.retract(delta)
            new_error = graph.error(candidate)
            if new_error <= error:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            break
        decrease = error - new_error
        current, error = candidate, new_error
        lam = max(lam / 10.0, 1e-12)
        if decrease <= absolute_tolerance or decrease <= relative_tolerance * max(error, 1e-300):
            break
    return current, iterations


# ----------------------------------------------------------------------------------------------
# Faults: blob association, change detection, wheel scale, clock offsets
# ----------------------------------------------------------------------------------------------


def predicted_pixel(recording: Recording, j: int, robot: FloatArray, robot_cov: FloatArray,
                    camera: FloatArray, camera_cov: FloatArray, offset: float = 0.0,
                    offset_var: float = 0.0, velocity: FloatArray | None = None
                    ) -> tuple[FloatArray, FloatArray]:
    """Camera j's predicted pixel of the robot ``(2,)`` px and its innovation covariance
    ``(2, 2)`` px^2 (the pixel noise plus the estimate's uncertainty, cross-covariances
    neglected).

    robot ``(3,)`` with robot_cov ``(3, 3)`` over world ``[x, y, yaw]``; camera ``(d,)`` its
    parameters with camera_cov ``(d, d)``: over world ``[x, y, yaw]`` for a planar camera, in
    ``Pose3``'s tangent for a 6-DOF one (the frames of the model's Jacobians). offset (s) with
    variance offset_var (s^2) and velocity ``(3,)`` (m/s, m/s, rad/s): the camera sees the
    robot at :func:`~slacbench.core.models.shift_pose` ``(robot, velocity, offset)``.
    """
    rig = recording.cameras
    assert rig is not None  # only cameras predict pixels
    seen, j_seen, j_offset = robot, np.eye(3), np.zeros(3)
    if velocity is not None:
        seen = np.asarray(shift_pose(robot, velocity, np.float64(offset)))
        j_seen, j_offset = (np.asarray(a) for a in shift_pose_jacobians(robot, velocity,
                                                                         np.float64(offset)))
    if rig.camera_dim == 6:
        assert rig.point_height is not None  # a validated 6-DOF rig has it
        px6, _, _ = project6(seen, camera, rig.lenses[j], rig.point_height)
        j_r6, j_c6 = project6_jacobians(seen, camera, rig.lenses[j], rig.point_height)
        px, j_r, j_c = px6[0, 0], j_r6[0, 0], j_c6[0, 0]
    else:
        pxp, _, _ = project(seen[None], camera[None], rig.intrinsics[j], float(rig.heights[j]))
        j_rp, j_cp = project_jacobians(seen[None], camera[None], rig.intrinsics[j],
                                       float(rig.heights[j]))
        px, j_r, j_c = pxp[0], j_rp[0], j_cp[0]
    j_robot = j_r @ j_seen
    j_clock = j_r @ j_offset
    cov = (np.asarray(rig.pixel_cov[j], dtype=float) + j_robot @ robot_cov @ j_robot.T
           + j_c @ camera_cov @ j_c.T + offset_var * np.outer(j_clock, j_clock))
    return np.asarray(px, dtype=float), _symmetric(cov)


def normalized_innovation(residual: FloatArray, cov: FloatArray) -> float:
    """``r^T S^-1 r`` of a residual ``(2,)`` px under covariance ``(2, 2)`` px^2."""
    return float(residual @ np.linalg.solve(cov, residual))


@dataclass
class CameraTimeline:
    """Which variable each camera uses when: camera j's segment s >= 1 starts at frame
    ``splits[j][s - 1]`` with its prior centred on ``means[j][s - 1]`` ``(d,)``."""

    splits: list[list[int]]
    means: list[list[FloatArray]] = field(default_factory=list)

    @classmethod
    def unsplit(cls, n_cameras: int) -> CameraTimeline:
        return cls([[] for _ in range(n_cameras)], [[] for _ in range(n_cameras)])

    def segment(self, j: int, k: int) -> int:
        """Camera j's segment at frame k."""
        return int(np.searchsorted(self.splits[j], k, side="right"))

    def segments_at(self, k: int) -> list[int]:
        return [self.segment(j, k) for j in range(len(self.splits))]

    def keys(self) -> list[tuple[int, int]]:
        """Every ``(camera, segment)`` after a split."""
        return [(j, s + 1) for j, cuts in enumerate(self.splits) for s in range(len(cuts))]

    def changes_by(self, k: int) -> int:
        """Splits whose first frame is at or before k."""
        return sum(int(np.searchsorted(cuts, k, side="right")) for cuts in self.splits)

    def priors(self, recording: Recording) -> list[gtsam.NonlinearFactor]:
        """The split variables' priors, each as loose as the recording's camera prior."""
        return [camera_prior_factor(recording, j, self.means[j][s - 1], s)
                for j, s in self.keys()]


def _camera_factor_builder(recording: Recording, config: SmootherConfig,
                           points: BuiltinCamera6Factors | None) -> CameraFactors:
    """The pixel-factor builder of ``config``'s formulation for chosen observations."""
    if points is not None:
        return points.camera_factors
    if config.formulation == "builtin":
        return gtsam_builtin.camera_factors
    return camera_factors


def _frame_extras(recording: Recording, config: SmootherConfig,
                  points: BuiltinCamera6Factors | None, k: int) -> list[gtsam.NonlinearFactor]:
    """Frame k's factors besides odometry and pixels: ranges and a built-in point's tie."""
    ties = [] if points is None else points.tie_factors(k)
    return ties + range_factors(recording, k, config.kernel, config.kernel_k)


def _fault_priors(recording: Recording, config: SmootherConfig) -> list[gtsam.NonlinearFactor]:
    """Priors of the wheel scale and the clock offsets, where estimated."""
    out: list[gtsam.NonlinearFactor] = []
    if config.calibrate_odometry:
        out.append(odometry_scale_prior(recording))
    if config.estimate_time_offset and recording.n_cameras:
        out.extend(time_offset_priors(recording))
    return out


def _fault_values(recording: Recording, config: SmootherConfig) -> gtsam.Values:
    """The wheel scale and clock offsets at their prior means, where estimated."""
    values = gtsam.Values()
    if config.calibrate_odometry:
        values.insert(odometry_scale_key(), np.ones(2))
    if config.estimate_time_offset:
        for j in range(recording.n_cameras):
            values.insert(time_offset_key(j), np.zeros(1))
    return values


def _odometry(recording: Recording, config: SmootherConfig, k: int) -> gtsam.NonlinearFactor:
    if config.calibrate_odometry:
        return calibrated_odometry_factor(recording, k)
    return odometry_factor(recording, k)


def _candidates(recording: Recording, config: SmootherConfig, k: int
                ) -> tuple[FloatArray, ...]:
    """Each camera's candidate pixels at frame k ``(B_c, 2)``: every blob when associating,
    else the detection (or none)."""
    rig = recording.cameras
    assert rig is not None
    if config.chooses_blobs(recording):
        return rig.frame_blobs(k)
    return tuple(np.asarray(rig.detections[k, j], dtype=float)[None] if rig.detected[k, j]
                 else np.zeros((0, 2)) for j in range(rig.n))


def fault_graph(recording: Recording, config: SmootherConfig,
                observations: Mapping[int, Sequence[CameraObservation]],
                timeline: CameraTimeline,
                points: BuiltinCamera6Factors | None) -> gtsam.NonlinearFactorGraph:
    """The whole recording's graph with the fault models: priors (the split cameras' and the
    wheel scale's and clock offsets' too), odometry (calibrated where asked) and the chosen
    ``observations`` by frame."""
    graph = gtsam.NonlinearFactorGraph()
    for f in (*prior_factors(recording), *_fault_priors(recording, config),
              *timeline.priors(recording)):
        graph.add(f)
    build = _camera_factor_builder(recording, config, points)
    for k in range(recording.n_frames):
        if k:
            graph.add(_odometry(recording, config, k))
        for f in _frame_extras(recording, config, points, k):
            graph.add(f)
        for f in build(recording, k, observations.get(k, ()), config.kernel, config.kernel_k):
            graph.add(f)
    return graph


def fault_dims(recording: Recording, config: SmootherConfig, timeline: CameraTimeline,
               points: BuiltinCamera6Factors | None) -> dict[int, int]:
    """:func:`variable_dims` plus the split cameras, the wheel scale and the clock offsets."""
    dims = variable_dims(recording, points)
    dims.update({camera_key(j, s): recording.camera_dim for j, s in timeline.keys()})
    if config.calibrate_odometry:
        dims[odometry_scale_key()] = 2
    if config.estimate_time_offset:
        dims.update({time_offset_key(j): 1 for j in range(recording.n_cameras)})
    return dims


class FaultTracker:
    """Blob association and change detection of one incremental pass (see
    :class:`Isam2Session`), and the observations it chose, by frame and camera."""

    def __init__(self, recording: Recording, config: SmootherConfig) -> None:
        self.recording = recording
        self.config = config
        n = recording.n_cameras
        self.timeline = CameraTimeline.unsplit(n)
        self.velocity = (body_velocity(recording.odometry, recording.timestamps)
                         if config.estimate_time_offset else None)
        #: the last change_window detections of each camera: (frame, outlier, candidates)
        self.windows: list[deque[tuple[int, bool, FloatArray]]] = [
            deque(maxlen=config.change_window) for _ in range(n)]
        self.observations: dict[int, dict[int, CameraObservation]] = {}

    def segment(self, j: int) -> int:
        """Camera j's current segment."""
        return len(self.timeline.splits[j])

    def observation(self, j: int, pixel: FloatArray, k: int) -> CameraObservation:
        """Camera j's pixel at frame k on its current variable."""
        offset = None if self.velocity is None else time_offset_key(j)
        velocity = None if self.velocity is None else self.velocity[k]
        return CameraObservation(j, np.asarray(pixel, dtype=float), camera_key(j, self.segment(j)),
                                 offset, velocity)

    def observations_by_frame(self) -> dict[int, list[CameraObservation]]:
        return {k: [obs[j] for j in sorted(obs)] for k, obs in self.observations.items()}


def _camera_projection(recording: Recording, j: int, seen: FloatArray, camera: FloatArray
                       ) -> tuple[FloatArray, FloatArray]:
    """Camera j's pixels ``(N, 2)`` of robot poses ``seen`` ``(N, 3)`` and their Jacobians
    ``(N, 2, d)`` w.r.t. the camera (world ``[x, y, yaw]`` planar, ``Pose3`` tangent 6-DOF)."""
    rig = recording.cameras
    assert rig is not None
    if rig.camera_dim == 6:
        assert rig.point_height is not None
        px, _, _ = project6(seen, camera, rig.lenses[j], rig.point_height)
        _, j_c = project6_jacobians(seen, camera, rig.lenses[j], rig.point_height)
        return px[:, 0], j_c[:, 0]
    px, _, _ = project(seen, camera, rig.intrinsics[j], float(rig.heights[j]))
    _, j_c = project_jacobians(seen, camera, rig.intrinsics[j], float(rig.heights[j]))
    return px, j_c


def fit_camera(recording: Recording, j: int, seen: FloatArray, pixels: FloatArray,
               camera: FloatArray, cap: float, iterations: int = 5) -> tuple[FloatArray, float]:
    """Camera j's pose ``(d,)`` fitted to its pixels ``(N, 2)`` of fixed robot poses ``seen``
    ``(N, 3)`` from ``camera`` by reweighted Gauss-Newton, and the fit's chi-square with each
    detection's normalized residual capped at ``cap`` (an outlier counts as at most that)."""
    rig = recording.cameras
    assert rig is not None
    omega = np.linalg.inv(np.asarray(rig.pixel_cov[j], dtype=float))
    c = np.asarray(camera, dtype=float)
    six = c.shape[0] == 6
    for _ in range(iterations):
        px, jac = _camera_projection(recording, j, seen, c)
        r = pixels - px
        nis = np.einsum("ni,ij,nj->n", r, omega, r)
        w = np.where(nis > cap, cap / np.maximum(nis, 1e-300), 1.0)
        h = np.einsum("n,nia,ij,njb->ab", w, jac, omega, jac)
        g = np.einsum("n,nia,ij,nj->a", w, jac, omega, r)
        step = np.linalg.solve(h + 1e-9 * np.eye(h.shape[0]), g)
        c = camera6_retract(c, step) if six else c + step
    px, _ = _camera_projection(recording, j, seen, c)
    r = pixels - px
    nis = np.einsum("ni,ij,nj->n", r, omega, r)
    return c, float(np.minimum(nis, cap).sum())


def change_points(recording: Recording, config: SmootherConfig, j: int, seen: FloatArray,
                  pixels: FloatArray, camera: FloatArray, count: int = 6
                  ) -> list[tuple[int, FloatArray]]:
    """Likelihood-ratio splits of camera j's detections (in frame order, ``seen`` ``(N, 3)``
    the robot poses they see, held fixed; ``pixels`` ``(N, 2)``): up to ``count`` indices i,
    best first and at least ``change_count`` apart, whose split (one pose for the detections
    before i, another from i on) lowers the capped chi-square by more than ``change_count *
    change_chi2`` (the evidence of a full run of outliers), each with the pose after it. Each
    side keeps at least ``change_count`` detections."""
    cap = config.change_chi2
    n, least = pixels.shape[0], config.change_count
    if n < 2 * least:
        return []
    _, whole = fit_camera(recording, j, seen, pixels, camera, cap)
    scored: list[tuple[float, int, FloatArray]] = []
    for i in range(least, n - least + 1):
        _, before = fit_camera(recording, j, seen[:i], pixels[:i], camera, cap)
        after_pose, after = fit_camera(recording, j, seen[i:], pixels[i:], camera, cap)
        scored.append((whole - before - after, i, after_pose))
    out: list[tuple[int, FloatArray]] = []
    for drop, i, pose in sorted(scored, key=lambda item: -item[0]):
        if drop <= config.change_count * config.change_chi2 or len(out) == count:
            break
        if all(abs(i - other) >= least for other, _ in out):
            out.append((i, pose))
    return out


def _camera_detections(recording: Recording, values: gtsam.Values, key: int, j: int,
                       observations: Mapping[int, Sequence[CameraObservation]]
                       ) -> tuple[list[tuple[int, CameraObservation]], FloatArray]:
    """Camera j's observations on variable ``key`` in frame order and the robot poses
    ``(N, 3)`` they see at ``values`` (shifted by the camera's clock offset where estimated)."""
    mine = [(k, obs) for k in sorted(observations) for obs in observations[k]
            if obs.camera == j and obs.key == key]
    seen = []
    for k, obs in mine:
        robot = pose_array(values.atPose2(robot_key(k)))
        if obs.offset_key is not None and obs.velocity is not None:
            delta = np.float64(values.atVector(obs.offset_key)[0])
            robot = np.asarray(shift_pose(robot, obs.velocity, delta))
        seen.append(robot)
    return mine, np.array(seen).reshape(-1, 3)


def merge_unchanged(recording: Recording, config: SmootherConfig, values: gtsam.Values,
                    timeline: CameraTimeline,
                    observations: Mapping[int, Sequence[CameraObservation]]
                    ) -> tuple[gtsam.Values, dict[int, list[CameraObservation]]] | None:
    """Undo the incremental pass's splits the solution ``values`` does not support: a camera's
    last variable whose detections and the previous variable's fit one pose to within
    ``change_count * change_chi2`` of two (capped chi-square, robot poses held fixed; a
    moved camera elsewhere can push an unmoved one's innovations past the run test) is
    merged back into the previous one (``timeline`` shortened). Returns the values without
    the merged variables and the observations re-keyed, or None when nothing merged."""
    out = {k: list(obs) for k, obs in observations.items()}
    kept = gtsam.Values(values)
    merged = False
    for j in range(recording.n_cameras):
        while timeline.splits[j]:
            segment = len(timeline.splits[j])
            old_key, key = camera_key(j, segment - 1), camera_key(j, segment)
            before, seen_before = _camera_detections(recording, kept, old_key, j, out)
            after, seen_after = _camera_detections(recording, kept, key, j, out)
            if not before or not after:
                break
            pixels = np.array([obs.pixel for _, obs in before + after])
            seen = np.concatenate([seen_before, seen_after])
            camera = (pose3_array(kept.atPose3(old_key)) if recording.camera_dim == 6
                      else pose_array(kept.atPose2(old_key)))
            cap = config.change_chi2
            _, whole = fit_camera(recording, j, seen, pixels, camera, cap)
            _, first = fit_camera(recording, j, seen_before, pixels[:len(before)], camera, cap)
            _, second = fit_camera(recording, j, seen_after, pixels[len(before):], camera, cap)
            if whole - first - second > config.change_count * config.change_chi2:
                break
            moved = {id(obs) for _, obs in after}
            out = {k: [dataclasses.replace(o, key=old_key) if id(o) in moved else o
                       for o in obs] for k, obs in out.items()}
            timeline.splits[j].pop()
            timeline.means[j].pop()
            kept.erase(key)
            merged = True
    return (kept, out) if merged else None


def reassociate(recording: Recording, config: SmootherConfig, graph: gtsam.NonlinearFactorGraph,
                values: gtsam.Values, timeline: CameraTimeline,
                observations: Mapping[int, Sequence[CameraObservation]]
                ) -> dict[int, list[CameraObservation]] | None:
    """Every frame's blobs associated again against the projection of a solution ``values``
    of ``graph`` (innovation covariances from its marginals); None when every frame keeps the
    blobs of ``observations``, else the new observations by frame."""
    rig = recording.cameras
    assert rig is not None
    marginals = gtsam.Marginals(graph, values)
    velocity = (body_velocity(recording.odometry, recording.timestamps)
                if config.estimate_time_offset else None)
    cameras: dict[int, tuple[FloatArray, FloatArray]] = {}

    def camera_at(j: int, k: int) -> tuple[FloatArray, FloatArray]:
        key = camera_key(j, timeline.segment(j, k))
        if key not in cameras:
            cameras[key] = _camera_estimate(recording, values.atPose2, values.atPose3,
                                            marginals.marginalCovariance, key)
        return cameras[key]

    new: dict[int, list[CameraObservation]] = {}
    changed = False
    for k in range(recording.n_frames):
        blobs = rig.frame_blobs(k)
        seen = [j for j in range(rig.n) if blobs[j].shape[0]]
        if not seen:
            continue
        robot = pose_array(values.atPose2(robot_key(k)))
        robot_cov = tangent_cov_to_world(robot, marginals.marginalCovariance(robot_key(k)))
        pred = np.full((rig.n, 2), np.nan)
        cov = np.tile(np.eye(2), (rig.n, 1, 1))
        for j in seen:
            camera, camera_cov = camera_at(j, k)
            offset, offset_var = 0.0, 0.0
            if velocity is not None:
                offset = float(values.atVector(time_offset_key(j))[0])
                offset_var = float(marginals.marginalCovariance(time_offset_key(j))[0, 0])
            pred[j], cov[j] = predicted_pixel(recording, j, robot, robot_cov, camera, camera_cov,
                                              offset, offset_var,
                                              None if velocity is None else velocity[k])
        pixels = np.concatenate([blobs[j] for j in seen])
        owners = np.concatenate([np.full(blobs[j].shape[0], j) for j in seen])
        chosen = associate_blobs(pred, cov, pixels, owners, config.gate_chi2)
        before = {obs.camera: obs for obs in observations.get(k, ())}
        frame: list[CameraObservation] = []
        for j in seen:
            old = before.get(j)
            if chosen[j] < 0:
                changed |= old is not None
                continue
            z = pixels[chosen[j]]
            changed |= old is None or not np.array_equal(old.pixel, z)
            frame.append(CameraObservation(
                j, z, camera_key(j, timeline.segment(j, k)),
                None if velocity is None else time_offset_key(j),
                None if velocity is None else velocity[k]))
        new[k] = frame
    return new if changed else None


def _camera_estimate(recording: Recording, pose2_of: Callable[[int], gtsam.Pose2],
                     pose3_of: Callable[[int], gtsam.Pose3],
                     covariance_of: Callable[[int], FloatArray], key: int
                     ) -> tuple[FloatArray, FloatArray]:
    """A camera variable's parameters ``(d,)`` and covariance in the frame of the model's
    camera Jacobians (world ``[x, y, yaw]`` planar, ``Pose3`` tangent 6-DOF)."""
    if recording.camera_dim == 6:
        return pose3_array(pose3_of(key)), _symmetric(covariance_of(key))
    mean = pose_array(pose2_of(key))
    return mean, tangent_cov_to_world(mean, covariance_of(key))


# ----------------------------------------------------------------------------------------------
# Batch
# ----------------------------------------------------------------------------------------------


class GtsamBatchSmoother(Estimator[BatchSmootherConfig]):
    """Levenberg-Marquardt over the whole recording (registered as ``gtsam-batch``)."""

    name = "gtsam-batch"
    config_type = BatchSmootherConfig
    uses = ("odometry", "cameras", "ranges")
    camera_dof = (3, 6)

    def supports(self, recording: Recording) -> str | None:
        return super().supports(recording) or _refusal(self.name, self.config, recording)

    def run(self, recording: Recording, rng: np.random.Generator) -> Estimate:
        cfg = self.config
        if cfg.models_faults(recording):
            return self._run_faults(recording)
        t0 = time.perf_counter()
        points = _points(recording, cfg)
        graph = build_graph(recording, cfg.kernel, None, cfg.kernel_k,
                            _measurements(recording, cfg, points))
        if cfg.initialization == "isam2":
            values = incremental_start(recording, cfg)
        else:
            values = smoother_initial_values(recording)
            if points is not None:
                values = points.add_points(values)
        t_init = time.perf_counter() - t0
        result, iterations = levenberg_marquardt(graph, values, variable_dims(recording, points),
                                                 cfg.max_iterations,
                                                 cfg.relative_tolerance, cfg.absolute_tolerance)
        t_opt = time.perf_counter() - t0
        n_frames = recording.n_frames
        robot = np.array([pose_array(result.atPose2(robot_key(k))) for k in range(n_frames)])
        cams, beacons, cal = _sensor_arrays(recording, result.atPose2, result.atPose3,
                                            result.atPoint2)
        robot_cov = cams_cov = beacons_cov = None
        if cfg.covariances:
            marginals = gtsam.Marginals(graph, result)
            robot_cov = np.stack([tangent_cov_to_world(robot[k],
                                                       marginals.marginalCovariance(robot_key(k)))
                                  for k in range(n_frames)])
            if cams is not None:
                cams_cov = _camera_covariances(marginals, cams, range(recording.n_cameras))
            if beacons is not None:
                beacons_cov = _beacon_covariances(marginals, range(recording.n_beacons))
        seconds = np.zeros(n_frames)
        seconds[-1] = time.perf_counter() - t0

        def tile(a: FloatArray | None) -> FloatArray | None:
            return _tile(a, n_frames)

        diagnostics = {
            "lm_iterations": np.full(n_frames, float(iterations)),
            "final_error": np.full(n_frames, float(graph.error(result))),
            "initial_error": np.full(n_frames, float(graph.error(values))),
            "initialize_seconds": np.full(n_frames, t_init),
            "optimize_seconds": np.full(n_frames, t_opt - t_init),
        }
        return Estimate(timestamps=np.array(recording.timestamps), robot=robot,
                        update_seconds=seconds, robot_cov=robot_cov, cameras=tile(cams),
                        cameras_cov=tile(cams_cov), beacons=tile(beacons),
                        beacons_cov=tile(beacons_cov), range_calibration=tile(cal),
                        diagnostics=diagnostics)

    def _run_faults(self, recording: Recording) -> Estimate:
        """:meth:`run` with the fault models: the iSAM2 start pass associates the blobs and
        splits moved cameras; the batch solves the graph of its choices, associates the
        blobs again against its solution and solves again if any choice changed."""
        cfg = self.config
        t0 = time.perf_counter()
        n_frames, n_cams = recording.n_frames, recording.n_cameras
        points = _points(recording, cfg)
        session = start_session(recording, cfg)
        tracker = session.faults
        assert tracker is not None  # the pass has the same fault models
        values = start_values(session, cfg)
        timeline = tracker.timeline
        observations = tracker.observations_by_frame()
        graph = fault_graph(recording, cfg, observations, timeline, points)
        dims = fault_dims(recording, cfg, timeline, points)
        initial_error = float(graph.error(values))
        t_init = time.perf_counter() - t0
        result, iterations = levenberg_marquardt(graph, values, dims, cfg.max_iterations,
                                                 cfg.relative_tolerance, cfg.absolute_tolerance)
        if cfg.change_detection:
            for j in range(n_cams):
                split = self._split_camera(recording, j, result, timeline, observations, points)
                if split is not None:
                    result, observations, more = split
                    iterations += more
            merged = merge_unchanged(recording, cfg, result, timeline, observations)
            if merged is not None:
                result, observations = merged
            graph = fault_graph(recording, cfg, observations, timeline, points)
            dims = fault_dims(recording, cfg, timeline, points)
            if merged is not None:
                result, more = levenberg_marquardt(graph, result, dims, cfg.max_iterations,
                                                   cfg.relative_tolerance,
                                                   cfg.absolute_tolerance)
                iterations += more
        resolved = 0.0
        if cfg.chooses_blobs(recording):
            again = reassociate(recording, cfg, graph, result, timeline, observations)
            if again is not None:
                resolved = 1.0
                graph = fault_graph(recording, cfg, again, timeline, points)
                result, more = levenberg_marquardt(graph, result, dims, cfg.max_iterations,
                                                   cfg.relative_tolerance,
                                                   cfg.absolute_tolerance)
                iterations += more
        t_opt = time.perf_counter() - t0
        robot = np.array([pose_array(result.atPose2(robot_key(k))) for k in range(n_frames)])
        marginals = gtsam.Marginals(graph, result) if cfg.covariances else None
        cams = cams_cov = None
        if n_cams:
            # Each frame reports the variable each camera used then.
            cams = np.stack([camera_arrays(recording, result.atPose2, result.atPose3,
                                           timeline.segments_at(k)) for k in range(n_frames)])
            if marginals is not None:
                per_segment: dict[tuple[int, ...], FloatArray] = {}
                rows = []
                for k in range(n_frames):
                    segs = tuple(timeline.segments_at(k))
                    if segs not in per_segment:
                        per_segment[segs] = _camera_covariances(marginals, cams[k], range(n_cams),
                                                                segs)
                    rows.append(per_segment[segs])
                cams_cov = np.stack(rows)
        _, beacons, cal = _sensor_arrays(recording, result.atPose2, result.atPose3,
                                         result.atPoint2)
        robot_cov = beacons_cov = None
        diagnostics = {
            "lm_iterations": np.full(n_frames, float(iterations)),
            "final_error": np.full(n_frames, float(graph.error(result))),
            "initial_error": np.full(n_frames, initial_error),
            "initialize_seconds": np.full(n_frames, t_init),
            "optimize_seconds": np.full(n_frames, t_opt - t_init),
            "camera_changes": np.array([float(timeline.changes_by(k))
                                        for k in range(n_frames)]),
            "reassociated": np.full(n_frames, resolved),
        }
        if marginals is not None:
            robot_cov = np.stack([tangent_cov_to_world(robot[k],
                                                       marginals.marginalCovariance(robot_key(k)))
                                  for k in range(n_frames)])
            if beacons is not None:
                beacons_cov = _beacon_covariances(marginals, range(recording.n_beacons))
        scale = offsets = None
        if cfg.calibrate_odometry:
            scale = np.asarray(result.atVector(odometry_scale_key()), dtype=float)
            if marginals is not None:
                std = np.sqrt(np.diag(marginals.marginalCovariance(odometry_scale_key())))
                diagnostics["odometry_scale_std_t"] = np.full(n_frames, std[0])
                diagnostics["odometry_scale_std_r"] = np.full(n_frames, std[1])
        if cfg.estimate_time_offset and n_cams:
            offsets = np.array([result.atVector(time_offset_key(j))[0] for j in range(n_cams)])
        seconds = np.zeros(n_frames)
        seconds[-1] = time.perf_counter() - t0
        return Estimate(timestamps=np.array(recording.timestamps), robot=robot,
                        update_seconds=seconds, robot_cov=robot_cov, cameras=cams,
                        cameras_cov=cams_cov, beacons=_tile(beacons, n_frames),
                        beacons_cov=_tile(beacons_cov, n_frames),
                        range_calibration=_tile(cal, n_frames),
                        odometry_scale=_tile(scale, n_frames),
                        camera_time_offset=_tile(offsets, n_frames), diagnostics=diagnostics)

    def _split_camera(self, recording: Recording, j: int, values: gtsam.Values,
                      timeline: CameraTimeline,
                      observations: Mapping[int, Sequence[CameraObservation]],
                      points: BuiltinCamera6Factors | None
                      ) -> tuple[gtsam.Values, dict[int, list[CameraObservation]], int] | None:
        """The batch's change test of camera j's last variable at the solution ``values``:
        each candidate split of :func:`change_points` solved in full and the one of the
        lowest graph error kept (``timeline`` extended); returns the new solution, the
        observations re-keyed and the iterations, or None when camera j did not change. The
        candidates are ranked with the robot poses held fixed, which an averaged camera
        biases, so full solves choose among them."""
        cfg = self.config
        segment = len(timeline.splits[j])
        key, new_key = camera_key(j, segment), camera_key(j, segment + 1)
        mine, seen = _camera_detections(recording, values, key, j, observations)
        if not mine:
            return None
        camera = (pose3_array(values.atPose3(key)) if recording.camera_dim == 6
                  else pose_array(values.atPose2(key)))
        best: tuple[float, gtsam.Values, dict[int, list[CameraObservation]], int, int,
                    FloatArray] | None = None
        for index, after in change_points(recording, cfg, j, seen,
                                          np.array([obs.pixel for _, obs in mine]), camera):
            moved = {id(obs) for _, obs in mine[index:]}
            trial = {k: [dataclasses.replace(o, key=new_key) if id(o) in moved else o
                         for o in obs] for k, obs in observations.items()}
            start = mine[index][0]
            trial_timeline = CameraTimeline([list(c) for c in timeline.splits],
                                            [list(m) for m in timeline.means])
            trial_timeline.splits[j].append(start)
            trial_timeline.means[j].append(after)
            graph = fault_graph(recording, cfg, trial, trial_timeline, points)
            begin = gtsam.Values(values)
            begin.insert(new_key, camera_value(after))
            solved, iterations = levenberg_marquardt(
                graph, begin, fault_dims(recording, cfg, trial_timeline, points),
                cfg.max_iterations, cfg.relative_tolerance, cfg.absolute_tolerance)
            error = float(graph.error(solved))
            if best is None or error < best[0]:
                best = (error, solved, trial, iterations, start, after)
        if best is None:
            return None
        _, solved, trial, iterations, start, after = best
        timeline.splits[j].append(start)
        timeline.means[j].append(after)
        return solved, trial, iterations


def _tile(a: FloatArray | None, n_frames: int) -> FloatArray | None:

    """``a`` repeated for every frame ``(T, ...)`` (None stays None)."""
    return None if a is None else np.broadcast_to(a, (n_frames, *a.shape)).copy()


# ----------------------------------------------------------------------------------------------
# iSAM2
# ----------------------------------------------------------------------------------------------


class Isam2Session:
    """An incremental smoother over one recording: call :meth:`update` for k = 0, 1, 2, ...

    Each update adds only frame k's factors (and, at k = 0, the priors) and frame k's new
    values, runs one iSAM2 update (plus ``extra_iterations``) and returns the online
    :class:`~slacbench.estimators.base.Snapshot` (also kept as :attr:`latest`);
    :meth:`add_frame` does the same without the snapshot. The session is the state of
    :class:`GtsamIsam2Smoother`; it advances in place, as GTSAM's ISAM2 does (copying the
    solver every frame would defeat incremental smoothing).

    With a fault model on (:meth:`SmootherConfig.models_faults`) each frame's pixels are
    chosen by :attr:`faults` (a :class:`FaultTracker`) against the current estimate; a camera
    found moved gets a new variable, and its factors from the first outlier of the run on are
    removed from iSAM2 and added again on the new variable.
    """

    def __init__(self, recording: Recording, config: Isam2SmootherConfig) -> None:
        self.recording = recording
        self.config = config
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(config.threshold_for(recording))
        params.relinearizeSkip = config.relinearize_skip
        self.isam = gtsam.ISAM2(params)
        self._initial = smoother_initial_values(recording)
        self.points = _points(recording, config)
        self._measurements = _measurements(recording, config, self.points)
        self.faults = FaultTracker(recording, config) if config.models_faults(recording) else None
        self._camera_factors = _camera_factor_builder(recording, config, self.points)
        self._factor_ids: dict[tuple[int, int], int] = {}
        self._stale_cameras: set[int] = set()
        self._last_robot: FloatArray | None = None
        self._cameras_cov: FloatArray | None = None
        self._beacons_cov: FloatArray | None = None
        self.next_frame = 0
        self.latest: Snapshot | None = None

    def _first_values(self) -> gtsam.Values:
        """Frame 0's sensor values: cameras, beacons and range calibration at their starts."""
        rec = self.recording
        values = gtsam.Values()
        camera_at = self._initial.atPose3 if rec.camera_dim == 6 else self._initial.atPose2
        for j in range(rec.n_cameras):
            values.insert(camera_key(j), camera_at(camera_key(j)))
        for key in (*[beacon_key(j) for j in range(rec.n_beacons)], *_calibration_keys(rec)):
            values.insert(key, self._initial.atPoint2(key))
        return values

    def add_frame(self, k: int) -> int:
        """Add frame k (must be :attr:`next_frame`) and update; returns the factors added."""
        if k != self.next_frame:
            raise ValueError(f"iSAM2 frames must be added in order: expected {self.next_frame}, "
                             f"got {k}")
        if self.faults is not None:
            added = self._add_fault_frame(k)
        else:
            added = self._add_plain_frame(k)
        for _ in range(self.config.extra_iterations):
            self.isam.update()
        self.next_frame = k + 1
        self._last_robot = pose_array(self.isam.calculateEstimatePose2(robot_key(k)))
        return added

    def _add_plain_frame(self, k: int) -> int:
        rec = self.recording
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            for f in prior_factors(rec):
                graph.add(f)
            guess = np.asarray(rec.prior.robot_mean, dtype=float)
            values.insert(robot_key(0), pose2(guess))
            values.insert(self._first_values())
        else:
            assert self._last_robot is not None
            guess = motion_predict(self._last_robot[None], rec.odometry[k])[0]
            values.insert(robot_key(k), pose2(guess))
        if self.points is not None:
            values.insert(self.points.point_values(k, guess))
        for f in frame_factors(rec, k, self.config.kernel, self.config.kernel_k,
                               self._measurements):
            graph.add(f)
        self.isam.update(graph, values)
        return int(graph.size())

    def _add_fault_frame(self, k: int) -> int:
        rec, cfg = self.recording, self.config
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            for f in (*prior_factors(rec), *_fault_priors(rec, cfg)):
                graph.add(f)
            values.insert(self._first_values())
            values.insert(_fault_values(rec, cfg))
            guess = np.asarray(rec.prior.robot_mean, dtype=float)
        else:
            assert self._last_robot is not None
            u = np.asarray(rec.odometry[k], dtype=float)
            if cfg.calibrate_odometry:
                u = calibrate_increments(u, self._scale())
            guess = motion_predict(self._last_robot[None], u)[0]
            graph.add(_odometry(rec, cfg, k))
        values.insert(robot_key(k), pose2(guess))
        if self.points is not None:
            values.insert(self.points.point_values(k, guess))
        for f in _frame_extras(rec, cfg, self.points, k):
            graph.add(f)
        chosen, removed = self._observe(k, guess, graph, values)
        labelled: list[tuple[int, int, int]] = []
        for frame, obs in chosen:
            for factor in self._camera_factors(rec, frame, [obs], cfg.kernel, cfg.kernel_k):
                labelled.append((int(graph.size()), frame, obs.camera))
                graph.add(factor)
        result = self.isam.update(graph, values, removed)
        ids = result.getNewFactorsIndices()
        for position, frame, j in labelled:
            self._factor_ids[(frame, j)] = int(ids[position])
        return int(graph.size())

    def _scale(self) -> FloatArray:
        """The wheel scale's current estimate ``(2,)``."""
        return np.asarray(self.isam.calculateEstimateVector(odometry_scale_key()), dtype=float)

    def _robot_cov(self, k: int) -> FloatArray:
        """Frame k's predicted robot covariance ``(3, 3)`` (world) before its factors: the prior
        at k = 0, else the last pose's marginal plus the increment's noise."""
        rec = self.recording
        if k == 0:
            return np.asarray(rec.prior.robot_cov, dtype=float)
        assert self._last_robot is not None
        last = tangent_cov_to_world(self._last_robot,
                                    self.isam.marginalCovariance(robot_key(k - 1)))
        return last + odometry_covariance(rec.odometry[k], rec.odometry_noise)

    def _camera_now(self, j: int) -> tuple[FloatArray, FloatArray]:
        """Camera j's current variable: parameters ``(d,)`` and covariance (as
        :func:`predicted_pixel` takes it); its prior before the first update."""
        rec = self.recording
        assert self.faults is not None
        if self.next_frame == 0:
            mean = np.asarray(rec.prior.camera_mean[j], dtype=float)
            cov = np.asarray(rec.prior.camera_cov[j], dtype=float)
            return mean, (camera_tangent_cov(mean, cov) if rec.camera_dim == 6 else cov)
        return _camera_estimate(rec, self.isam.calculateEstimatePose2,
                                self.isam.calculateEstimatePose3, self.isam.marginalCovariance,
                                camera_key(j, self.faults.segment(j)))

    def _offset_now(self, j: int) -> tuple[float, float]:
        """Camera j's clock offset estimate (s) and its variance (s^2); (0, 0) unestimated."""
        if not self.config.estimate_time_offset:
            return 0.0, 0.0
        if self.next_frame == 0:
            return 0.0, float(self.recording.prior.camera_time_offset_std) ** 2
        key = time_offset_key(j)
        return (float(self.isam.calculateEstimateVector(key)[0]),
                float(self.isam.marginalCovariance(key)[0, 0]))

    def _predict(self, k: int, j: int, robot: FloatArray, robot_cov: FloatArray,
                 camera: tuple[FloatArray, FloatArray] | None = None
                 ) -> tuple[FloatArray, FloatArray]:
        """Camera j's predicted pixel of the robot at ``robot`` (frame k) and its innovation
        covariance, from the current estimate (or the given camera parameters and cov)."""
        assert self.faults is not None
        mean, cov = self._camera_now(j) if camera is None else camera
        offset, offset_var = self._offset_now(j)
        velocity = None if self.faults.velocity is None else self.faults.velocity[k]
        return predicted_pixel(self.recording, j, robot, robot_cov, mean, cov, offset,
                               offset_var, velocity)

    def _observe(self, k: int, guess: FloatArray, graph: gtsam.NonlinearFactorGraph,
                 values: gtsam.Values) -> tuple[list[tuple[int, CameraObservation]], list[int]]:
        """Frame k's chosen observations (with those a split moves from earlier frames, as
        (frame, observation)) and the iSAM2 indices of the factors a split replaces; a split's
        new variable and prior go into ``values`` and ``graph``."""
        rec, cfg, tracker = self.recording, self.config, self.faults
        assert tracker is not None
        if rec.cameras is None:
            return [], []
        candidates = _candidates(rec, cfg, k)
        seen = [j for j in range(rec.n_cameras) if candidates[j].shape[0]]
        choose, judge = cfg.chooses_blobs(rec), cfg.change_detection
        if not seen or not (choose or judge):
            out = [(k, tracker.observation(j, candidates[j][0], k)) for j in seen]
            self._record(out)
            return out, []
        robot_cov = self._robot_cov(k)
        predictions = {j: self._predict(k, j, guess, robot_cov) for j in seen}
        if choose:
            pixels = np.concatenate([candidates[j] for j in seen])
            owners = np.concatenate([np.full(candidates[j].shape[0], j) for j in seen])
            pred = np.full((rec.n_cameras, 2), np.nan)
            cov = np.tile(np.eye(2), (rec.n_cameras, 1, 1))
            for j in seen:
                pred[j], cov[j] = predictions[j]
            index = associate_blobs(pred, cov, pixels, owners, cfg.gate_chi2)
            chosen = {j: pixels[index[j]] for j in seen if index[j] >= 0}
        else:
            chosen = {j: candidates[j][0] for j in seen}
        out = [(k, tracker.observation(j, z, k)) for j, z in chosen.items()]
        removed: list[int] = []
        if judge:
            for j in seen:
                pred_j, cov_j = predictions[j]
                z = chosen.get(j)
                outlier = (z is None or not np.all(np.isfinite(pred_j))
                           or normalized_innovation(z - pred_j, cov_j) > cfg.change_chi2)
                tracker.windows[j].append((k, outlier, candidates[j]))
                if sum(o for _, o, _ in tracker.windows[j]) >= cfg.change_count:
                    out = [(f, obs) for f, obs in out if obs.camera != j]
                    moved, replaced = self._split(j, k, guess, graph, values)
                    out.extend(moved)
                    removed.extend(replaced)
        self._record(out)
        return out, removed

    def _record(self, chosen: Sequence[tuple[int, CameraObservation]]) -> None:
        assert self.faults is not None
        for f, obs in chosen:
            self.faults.observations.setdefault(f, {})[obs.camera] = obs

    def _split(self, j: int, k: int, guess: FloatArray, graph: gtsam.NonlinearFactorGraph,
               values: gtsam.Values) -> tuple[list[tuple[int, CameraObservation]], list[int]]:
        """Camera j has moved: a new variable from the first outlier of its window on (prior
        as loose as the recording's, around the current estimate); returns that run's
        observations on it (each frame's blob nearest the current projection) and the
        indices of the factors they replace."""
        rec, tracker = self.recording, self.faults
        assert tracker is not None
        window = list(tracker.windows[j])
        start = next(f for f, outlier, _ in window if outlier)
        mean, _ = self._camera_now(j)
        segment = tracker.segment(j) + 1
        tracker.timeline.splits[j].append(start)
        tracker.timeline.means[j].append(mean)
        graph.add(camera_prior_factor(rec, j, mean, segment))
        values.insert(camera_key(j, segment), camera_value(mean))
        replaced = [self._factor_ids.pop((f, j)) for f, _, _ in window
                    if f >= start and (f, j) in self._factor_ids]
        pixel_only = (mean, np.zeros((mean.shape[0], mean.shape[0])))
        moved: list[tuple[int, CameraObservation]] = []
        for f, _, blobs in window:
            if f < start:
                continue
            robot = guess if f == k else pose_array(self.isam.calculateEstimatePose2(robot_key(f)))
            pred, cov = self._predict(f, j, robot, np.zeros((3, 3)), pixel_only)
            nearest = associate_blobs(pred[None], cov[None], blobs, np.zeros(blobs.shape[0]), 0.0)
            moved.append((f, tracker.observation(j, blobs[int(nearest[0])], f)))
        tracker.windows[j].clear()
        self._stale_cameras.add(j)
        return moved, replaced

    def segments(self) -> list[int] | None:
        """Each camera's current segment (None without change detection's tracker)."""
        return None if self.faults is None else [self.faults.segment(j)
                                                 for j in range(self.recording.n_cameras)]

    def update(self, k: int) -> Snapshot:
        """Add frame k (must be :attr:`next_frame`) and return the estimate after it."""
        factors = self.add_frame(k)
        rec, cfg = self.recording, self.config
        assert self._last_robot is not None
        robot = self._last_robot
        segments = self.segments()
        cams, beacons, cal = _sensor_arrays(rec, self.isam.calculateEstimatePose2,
                                            self.isam.calculateEstimatePose3,
                                            self.isam.calculateEstimatePoint2, segments)
        robot_cov = None
        if cfg.covariances:
            robot_cov = tangent_cov_to_world(robot, self.isam.marginalCovariance(robot_key(k)))
            self._refresh_covariances(k, cams, segments)
        diagnostics = {"factors": float(factors)}
        scale = offsets = None
        if self.faults is not None:
            diagnostics["camera_changes"] = float(self.faults.timeline.changes_by(k))
            if cfg.calibrate_odometry:
                scale = self._scale()
            if cfg.estimate_time_offset:
                offsets = np.array([self._offset_now(j)[0] for j in range(rec.n_cameras)])
        self.latest = Snapshot(robot=robot, robot_cov=robot_cov, cameras=cams,
                               cameras_cov=_copy(self._cameras_cov), beacons=beacons,
                               beacons_cov=_copy(self._beacons_cov), range_calibration=cal,
                               odometry_scale=scale, camera_time_offset=offsets,
                               diagnostics=diagnostics)
        return self.latest

    def _refresh_covariances(self, k: int, cams: FloatArray | None,
                             segments: Sequence[int] | None = None) -> None:
        """Recompute the marginals of the sensors frame k measured (and of cameras that
        moved to a new variable); all of them at the first and the last frame.

        A sensor that frame k did not measure keeps its last marginal: at 100 cameras one
        marginal each per frame costs 10 times the update itself, and new information only
        shrinks a marginal, so the carried one is an upper bound at the same linearization
        (relinearizing moves it by about 1 %); the last frame replaces it with the exact one.
        """
        rec = self.recording
        every = k in (0, rec.n_frames - 1)
        if cams is not None:
            which = (list(range(rec.n_cameras)) if every or self._cameras_cov is None
                     else sorted(set(measured_cameras(rec, k)) | self._stale_cameras))
            self._stale_cameras.clear()
            fresh = _camera_covariances(self.isam, cams, which, segments)
            if self._cameras_cov is None:
                self._cameras_cov = fresh
            else:
                self._cameras_cov[list(which)] = fresh
        if rec.n_beacons:
            beacons = (range(rec.n_beacons) if every or self._beacons_cov is None
                       else measured_beacons(rec, k))
            fresh = _beacon_covariances(self.isam, beacons)
            if self._beacons_cov is None:
                self._beacons_cov = fresh
            else:
                self._beacons_cov[list(beacons)] = fresh

    def smoothed_trajectory(self) -> FloatArray:
        """``(K, 3)`` smoothed robot poses of the frames added so far."""
        estimate = self.isam.calculateEstimate()
        return np.array([pose_array(estimate.atPose2(robot_key(k)))
                         for k in range(self.next_frame)])


def measured_cameras(recording: Recording, k: int) -> list[int]:
    """Indices of the cameras that detected the robot at frame k."""
    rig = recording.cameras
    return [] if rig is None else np.flatnonzero(rig.detected[k]).tolist()


def measured_beacons(recording: Recording, k: int) -> list[int]:
    """Indices of the beacons ranged at frame k, each once."""
    r = recording.ranges
    return [] if r is None else np.unique(r.beacon[r.at_frame(k)]).tolist()


def _copy(a: FloatArray | None) -> FloatArray | None:
    return None if a is None else a.copy()


def start_session(recording: Recording, config: SmootherConfig) -> Isam2Session:
    """The iSAM2 pass over every frame that starts the batch solve (see
    :func:`incremental_start`), with ``config``'s robust kernel and fault models."""
    builtin = lens_refusal(recording) is None and not config.estimate_time_offset
    session = Isam2Session(recording, Isam2SmootherConfig(
        formulation="builtin" if builtin else "custom", robust=config.robust,
        robust_k=config.robust_k, covariances=False, **config.fault_settings()))
    for k in range(recording.n_frames):
        session.add_frame(k)
    return session


def start_values(session: Isam2Session, config: SmootherConfig) -> gtsam.Values:
    """The estimate of a start pass, without the built-in point variables where ``config``'s
    formulation has none."""
    estimate = session.isam.calculateEstimate()
    if session.points is not None and config.formulation != "builtin":
        for key in session.points.point_keys():
            estimate.erase(key)
    return estimate


def incremental_start(recording: Recording, config: SmootherConfig) -> gtsam.Values:
    """Start values for the batch solve: the estimate after one iSAM2 pass over every frame.

    The pass uses the built-in camera formulation (its factors are linearized in C++, and the
    batch solve that follows refines the estimate in ``config``'s own formulation; the 6-DOF
    one's point variables are dropped for the custom formulation), except on lenses it cannot
    model (k3 != 0) or with clock offsets, where it uses the custom one; ``config``'s robust
    kernel and fault models, and no covariances. Unlike dead reckoning, whose error grows with
    the drive, each new pose starts from the current estimate of the one before.
    """
    return start_values(start_session(recording, config), config)


class GtsamIsam2Smoother(OnlineEstimator[Isam2SmootherConfig, Isam2Session]):
    """iSAM2, one update per frame with only the new factors (registered as ``gtsam-isam2``).

    The per-frame estimate is the online one; the final smoothed trajectory is added to the
    diagnostics as ``smoothed_x`` / ``smoothed_y`` / ``smoothed_yaw``."""

    name = "gtsam-isam2"
    config_type = Isam2SmootherConfig
    uses = ("odometry", "cameras", "ranges")
    camera_dof = (3, 6)

    def supports(self, recording: Recording) -> str | None:
        return super().supports(recording) or _refusal(self.name, self.config, recording)

    def initialize(self, recording: Recording, rng: np.random.Generator) -> Isam2Session:
        session = Isam2Session(recording, self.config)
        session.update(0)
        return session

    def step(self, state: Isam2Session, k: int, recording: Recording,
             rng: np.random.Generator) -> Isam2Session:
        state.update(k)
        return state

    def snapshot(self, state: Isam2Session) -> Snapshot:
        assert state.latest is not None
        return state.latest

    def finalize(self, state: Isam2Session, estimate: Estimate,
                 recording: Recording) -> Estimate:
        smoothed = state.smoothed_trajectory()
        diagnostics = dict(estimate.diagnostics)
        diagnostics.update(smoothed_x=smoothed[:, 0], smoothed_y=smoothed[:, 1],
                           smoothed_yaw=smoothed[:, 2])
        return dataclasses.replace(estimate, diagnostics=diagnostics)
