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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import camera6_tangent_to_params, motion_predict, tangent_cov_to_world
from slacbench.core.recording import Recording
from slacbench.estimators.base import (
    ConfigError,
    Estimate,
    Estimator,
    EstimatorConfig,
    OnlineEstimator,
    Snapshot,
)
from slacbench.estimators.gtsam_builtin import BuiltinCamera6Factors, BuiltinCameraFactors, lens_refusal
from slacbench.estimators.gtsam_factors import (
    ROBUST_DEFAULT_K,
    MeasurementFactors,
    beacon_key,
    build_graph,
    calibration_key,
    camera_arrays,
    camera_key,
    frame_factors,
    initial_values,
    measurement_factors,
    pose2,
    pose_array,
    prior_factors,
    robot_key,
)
from slacbench.estimators.range_init import range_initial_guess

FloatArray = NDArray[np.float64]

FORMULATIONS = ("custom", "builtin")
INITIALIZATIONS = ("isam2", "dead-reckoning")
ROBUST_KERNELS = ("none", *ROBUST_DEFAULT_K)


@dataclass(frozen=True)
class SmootherConfig(EstimatorConfig):
    """Settings shared by both smoothers.

    formulation: "custom" (pixel CustomFactor from the shared model) or "builtin"
    (BearingRangeFactorPose2 with the pixel noise propagated; 6-DOF cameras: GTSAM's
    GenericProjectionFactorCal3DS2 on a point variable per frame). robust: "none", "huber",
    "cauchy" or "tukey"; robust_k: kernel threshold in whitened units (0: the 95 %-efficiency
    default). covariances: compute marginal covariances.
    """

    formulation: str = "custom"
    robust: str = "none"
    robust_k: float = 0.0
    covariances: bool = True

    def __post_init__(self) -> None:
        if self.formulation not in FORMULATIONS:
            raise ConfigError(f"formulation must be one of {', '.join(FORMULATIONS)}, "
                              f"not {self.formulation!r}")
        if self.robust not in ROBUST_KERNELS:
            raise ConfigError(f"robust must be one of {', '.join(ROBUST_KERNELS)}, "
                              f"not {self.robust!r}")
        if not (np.isfinite(self.robust_k) and self.robust_k >= 0):
            raise ConfigError("robust_k must be finite and non-negative (0 = default)")

    @property
    def kernel(self) -> str | None:
        return None if self.robust == "none" else self.robust

    @property
    def kernel_k(self) -> float | None:
        return None if self.robust_k == 0 else self.robust_k


@dataclass(frozen=True)
class BatchSmootherConfig(SmootherConfig):
    """:class:`SmootherConfig` plus where Levenberg-Marquardt starts, its iteration limit and
    tolerances.

    initialization: "isam2" (the estimate of one iSAM2 pass over the frames,
    :func:`incremental_start`) or "dead-reckoning" (the robot by dead reckoning, sensors at
    their priors: cheaper, but a long drive's drift can lead the solve to a wrong minimum).
    """

    initialization: str = "isam2"
    max_iterations: int = 100
    relative_tolerance: float = 1e-6
    absolute_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.initialization not in INITIALIZATIONS:
            raise ConfigError(f"initialization must be one of {', '.join(INITIALIZATIONS)}, "
                              f"not {self.initialization!r}")
        if self.max_iterations < 1:
            raise ConfigError("max_iterations must be at least 1")
        for name in ("relative_tolerance", "absolute_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be positive")


#: iSAM2's relinearization threshold by camera model (``CameraRig.camera_dim``), see
#: :class:`Isam2SmootherConfig`.
RELINEARIZE_THRESHOLD = {3: 0.1, 6: 0.01}


@dataclass(frozen=True)
class Isam2SmootherConfig(SmootherConfig):
    """:class:`SmootherConfig` plus iSAM2's relinearization settings.

    relinearize_threshold: tangent-space change that triggers relinearizing a variable (0: the
    camera model's default, :data:`RELINEARIZE_THRESHOLD`); relinearize_skip: check for
    relinearization every this many updates (GTSAM's defaults, 0.1 and 10, for planar cameras:
    on Plaza2 relinearizing every update at 0.05 diverged and was 10x slower, while these stay
    within 3 cm of the batch solution; 6-DOF cameras need 0.01: at 0.1 a camera's height, whose
    tangent step stays below 0.1 m, is never relinearized, and the final estimate stayed
    1.2 cm (0.6 sigma) from the batch minimum, against 0.4 mm at 0.01 for 15 % more time);
    extra_iterations: additional ``update()`` calls without new factors after each frame
    (0 = one per frame).
    """

    relinearize_threshold: float = 0.0
    relinearize_skip: int = 10
    extra_iterations: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (np.isfinite(self.relinearize_threshold) and self.relinearize_threshold >= 0):
            raise ConfigError("relinearize_threshold must be finite and non-negative "
                              "(0 = the camera model's default)")
        if self.relinearize_skip < 1:
            raise ConfigError("relinearize_skip must be at least 1")
        if not 0 <= self.extra_iterations <= 20:
            raise ConfigError("extra_iterations must be between 0 and 20")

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
                   pose3_of: Callable[[int], gtsam.Pose3], point_of: Callable[[int], FloatArray]
                   ) -> tuple[FloatArray | None, FloatArray | None, FloatArray | None]:
    """Cameras ``(n, d)`` (d = ``recording.camera_dim``), beacons ``(m, 2)`` and range
    calibration ``(g, 2)`` (None where the recording has none) read through ``pose_of(key)``
    (planar cameras) / ``pose3_of(key)`` (6-DOF cameras) / ``point_of(key)``."""
    cams = camera_arrays(recording, pose_of, pose3_of) if recording.n_cameras else None
    beacons = (np.array([point_of(beacon_key(j)) for j in range(recording.n_beacons)],
                        dtype=float) if recording.n_beacons else None)
    cal_keys = _calibration_keys(recording)
    cal = np.array([point_of(k) for k in cal_keys], dtype=float) if cal_keys else None
    return cams, beacons, cal


def _camera_covariances(marginals: gtsam.Marginals | gtsam.ISAM2, cams: FloatArray,
                        which: Sequence[int]) -> FloatArray:
    """Marginal covariances ``(len(which), d, d)`` of cameras ``which`` over their parameter
    vectors (``cams``: ``(n, d)`` their estimates): world-frame ``[x, y, yaw]`` for planar
    cameras, ``[x, y, z, roll, pitch, yaw]`` for 6-DOF ones (``M S M^T`` of the ``Pose3``
    tangent covariance ``S``, ``M =`` :func:`~slacbench.core.models.camera6_tangent_to_params`)."""
    d = cams.shape[-1]
    if d == 6:
        out = []
        for j in which:
            m = camera6_tangent_to_params(cams[j])
            out.append(_symmetric(m @ marginals.marginalCovariance(camera_key(j)) @ m.T))
        return np.array(out).reshape(-1, 6, 6)
    return np.array([tangent_cov_to_world(cams[j], marginals.marginalCovariance(camera_key(j)))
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
            return None if a is None else np.broadcast_to(a, (n_frames, *a.shape)).copy()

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
        self._last_robot: FloatArray | None = None
        self._cameras_cov: FloatArray | None = None
        self._beacons_cov: FloatArray | None = None
        self.next_frame = 0
        self.latest: Snapshot | None = None

    def add_frame(self, k: int) -> int:
        """Add frame k (must be :attr:`next_frame`) and update; returns the factors added."""
        if k != self.next_frame:
            raise ValueError(f"iSAM2 frames must be added in order: expected {self.next_frame}, "
                             f"got {k}")
        rec = self.recording
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            for f in prior_factors(rec):
                graph.add(f)
            guess = np.asarray(rec.prior.robot_mean, dtype=float)
            values.insert(robot_key(0), pose2(guess))
            camera_at = self._initial.atPose3 if rec.camera_dim == 6 else self._initial.atPose2
            for j in range(rec.n_cameras):
                values.insert(camera_key(j), camera_at(camera_key(j)))
            for key in (*[beacon_key(j) for j in range(rec.n_beacons)], *_calibration_keys(rec)):
                values.insert(key, self._initial.atPoint2(key))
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
        for _ in range(self.config.extra_iterations):
            self.isam.update()
        self.next_frame = k + 1
        self._last_robot = pose_array(self.isam.calculateEstimatePose2(robot_key(k)))
        return int(graph.size())

    def update(self, k: int) -> Snapshot:
        """Add frame k (must be :attr:`next_frame`) and return the estimate after it."""
        factors = self.add_frame(k)
        rec = self.recording
        assert self._last_robot is not None
        robot = self._last_robot
        cams, beacons, cal = _sensor_arrays(rec, self.isam.calculateEstimatePose2,
                                            self.isam.calculateEstimatePose3,
                                            self.isam.calculateEstimatePoint2)
        robot_cov = None
        if self.config.covariances:
            robot_cov = tangent_cov_to_world(robot, self.isam.marginalCovariance(robot_key(k)))
            self._refresh_covariances(k, cams)
        self.latest = Snapshot(robot=robot, robot_cov=robot_cov, cameras=cams,
                               cameras_cov=_copy(self._cameras_cov), beacons=beacons,
                               beacons_cov=_copy(self._beacons_cov), range_calibration=cal,
                               diagnostics={"factors": float(factors)})
        return self.latest

    def _refresh_covariances(self, k: int, cams: FloatArray | None) -> None:
        """Recompute the marginals of the sensors frame k measured; all of them at the first
        and the last frame.

        A sensor that frame k did not measure keeps its last marginal: at 100 cameras one
        marginal each per frame costs 10 times the update itself, and new information only
        shrinks a marginal, so the carried one is an upper bound at the same linearization
        (relinearizing moves it by about 1 %); the last frame replaces it with the exact one.
        """
        rec = self.recording
        every = k in (0, rec.n_frames - 1)
        if cams is not None:
            which = (range(rec.n_cameras) if every or self._cameras_cov is None
                     else measured_cameras(rec, k))
            fresh = _camera_covariances(self.isam, cams, which)
            if self._cameras_cov is None:
                self._cameras_cov = fresh
            else:
                self._cameras_cov[list(which)] = fresh
        if rec.n_beacons:
            which = (range(rec.n_beacons) if every or self._beacons_cov is None
                     else measured_beacons(rec, k))
            fresh = _beacon_covariances(self.isam, which)
            if self._beacons_cov is None:
                self._beacons_cov = fresh
            else:
                self._beacons_cov[list(which)] = fresh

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


def incremental_start(recording: Recording, config: SmootherConfig) -> gtsam.Values:
    """Start values for the batch solve: the estimate after one iSAM2 pass over every frame.

    The pass uses the built-in camera formulation (its factors are linearized in C++, and the
    batch solve that follows refines the estimate in ``config``'s own formulation; the 6-DOF
    one's point variables are dropped for the custom formulation), except on lenses it cannot
    model (k3 != 0), where it uses the custom one; ``config``'s robust kernel and no
    covariances. Unlike dead reckoning, whose error grows with the drive, each new pose starts
    from the current estimate of the one before.
    """
    builtin = lens_refusal(recording) is None
    session = Isam2Session(recording, Isam2SmootherConfig(
        formulation="builtin" if builtin else "custom", robust=config.robust,
        robust_k=config.robust_k, covariances=False))
    for k in range(recording.n_frames):
        session.add_frame(k)
    estimate = session.isam.calculateEstimate()
    if session.points is not None and config.formulation != "builtin":
        for key in session.points.point_keys():
            estimate.erase(key)
    return estimate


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
