"""The paper's SIR particle filter over the joint SLAC state (robot + every sensor), ``sir``.

Each particle is one joint state ``[robot(3), cameras(dn), beacons(2m), range calibration(2g)]``
in the order of :class:`slacbench.core.models.StateLayout`: d = 3 per planar camera
``[x, y, yaw]``, d = 6 per 6-DOF camera ``[x, y, z, roll, pitch, yaw]`` (m, rad; pitch folded into
[-pi/2, pi/2] by :func:`fold_pitch`). One update (Ji, Yamashita, Asama):

1. Sampling (eq. 12-13): the robot part moves by the odometry increment with noise drawn from
   the recording's odometry model (:func:`models.sample_motion`); static sensor parameters have
   no motion model. The ``paper`` preset adds a random walk to them at every update; the
   ``default`` preset leaves them alone during prediction and instead re-diversifies them with
   Liu-West kernel shrinkage right after each resampling (see below).
2. Weighting (eq. 14-16): log-weights plus the log of the product of the cameras' 2-D Gaussian
   pixel likelihoods (:func:`models.cameras_log_likelihood`; 6-DOF cameras through their lenses,
   :func:`models.cameras6_log_likelihood`, in numpy with either kernel) and the Gaussian range likelihoods
   (:func:`models.range_log_likelihood`). Frames without any measurement only predict.
3. Resampling, then the estimate (eq. 17): the weighted mean, circular for angles, and the
   weighted covariance.

The particle count adapts between ``particles_min`` and ``particles_max`` by KLD-sampling
(Fox 2003): at every resampling, candidates are drawn until their count exceeds the bound for
the number of occupied histogram bins over the joint state.

Improvements over the paper kept in ``default`` (each switchable in the config):

- log-domain weights (the paper's products of 3 Gaussians underflow for wide priors);
- resampling only when the effective sample size drops below ``resample_threshold * N``;
- low-variance resampling (systematic) instead of multinomial draws;
- Liu-West kernel shrinkage of the static parameters after resampling instead of a blind
  random walk: jitter with the weighted covariance, shrunk toward the mean so the spread is
  preserved rather than inflated at every update;
- adaptive likelihood tempering: when one update would leave fewer than ``tempering_ess * N``
  effective particles, the likelihood is applied in stages ``beta_1 + beta_2 + ... = 1``, each
  chosen so the effective sample size stays at the target, with resampling and the shrinkage
  move between stages (a tempered sequential Monte Carlo update);
- optional robot-pose roughening after resampling.

The two presets are complete configs: ``SIRConfig()`` is ``default`` and
``SIRConfig.from_preset("paper")`` the paper's sampling (``PRESETS``); the override
``preset=paper`` starts from it, and any field can still be overridden on top. Weights,
moments and KLD-sampling come from the particle toolkit :mod:`slacbench.estimators.particles`.

Faults (all off by default, so a run without them is the paper's filter bit for bit):

- ``associate`` (on): where the rig has a blob table (people in view), each camera's
  likelihood is :func:`models.blob_log_likelihood` over every blob of that camera and frame,
  with the clutter weight ``outlier_probability`` (0 keeps the plain Gaussian); without a blob
  table nothing changes.
- ``change_detection``: per camera, a detection is an outlier when its normalized innovation
  squared against the cloud's predictive (the weighted mean and spread of the particles'
  predicted pixels plus the pixel covariance; the nearest of the camera's blobs) exceeds
  ``change_chi2``; ``change_count`` outliers among the camera's last ``change_window``
  detections mean the camera has moved, and its parameters in every particle are re-spread by
  the prior's covariance around their current values (:func:`respread_camera`).
- ``calibrate_odometry``: two columns ``[s_t, s_r]`` after the joint state, drawn from
  N(1, ``Prior.odometry_scale_std``^2); each particle moves by
  :func:`models.calibrate_increments` of the noisy increment (:func:`predict_calibrated`).
- ``estimate_time_offset``: one clock offset per camera (s) after those, drawn from
  N(0, ``Prior.camera_time_offset_std``^2); a camera sees the robot at
  :func:`models.shift_pose` of the particle's pose by the odometry's body velocity
  (:func:`models.body_velocity`).

Those columns (the calibration states of the particles'
:class:`~slacbench.core.models.StateLayout`, :meth:`SIRParticleFilter.state_layout`) go
through resampling and the shrinkage move with the rest of the state. The weighted means are
``Estimate.odometry_scale`` and ``Estimate.camera_time_offset``; ``diagnostics["camera_changes"]``
counts the re-spread cameras so far and ``diagnostics["camera_outliers"]`` the outlier
detections (left out of the weighting).

``cloud_updates`` selects updates at which a weighted subsample of ``cloud_size`` particles is
kept; they come back in ``Estimate.diagnostics["clouds"]`` ``(C, cloud_size, D)`` with
``diagnostics["cloud_updates"]`` ``(C,)``. Per-update diagnostics: ``particles`` (count after
the update), ``ess`` (effective sample size after weighting, before resampling), ``resampled``
(0/1), ``tempering_stages``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators.base import (
    ConfigError,
    Estimate,
    OnlineEstimator,
    Snapshot,
)
from slacbench.estimators.fault_settings import FaultSettings
from slacbench.estimators.particles import (
    deviations,
    kld_count,
    log_effective_sample_size,
    normalize_log_weights,
    normalized_weights,
    weighted_covariance,
    weighted_mean,
    weighted_moments,
)
from slacbench.estimators.range_init import range_initial_guess
from slacbench.estimators.resampling import RESAMPLERS, get_resampler

FloatArray = NDArray[np.float64]

STATIC_NOISE_KINDS = ("random-walk", "shrinkage", "none")
SHRINKAGE_SCOPES = ("static", "joint")
#: ``numba``: compiled loops of :mod:`slacbench.estimators._sir_kernels`; ``numpy``: models.py directly.
KERNELS = ("numba", "numpy")

#: Resampler names in the order every message lists them.
_RESAMPLER_NAMES = tuple(sorted(RESAMPLERS))


@dataclass(frozen=True)
class SIRConfig(FaultSettings):
    """Settings of :class:`SIRParticleFilter`, each field declared with its unit, bounds and
    doc. The defaults are the ``default`` preset; :meth:`presets` holds it and ``paper`` as
    complete configs (``--set preset=paper``). The fault settings are
    :class:`~slacbench.estimators.fault_settings.FaultSettings`: associate weighs every blob of
    a camera (:func:`models.blob_log_likelihood`), and change detection re-spreads a camera
    that has moved.
    """

    # Ours, from the 10-seed runs documented in the README: gentle tempering (every stage keeps
    # 90 % of the particles effective, up to 60 stages) is what brings the camera error to the
    # bound; at 50 % the cloud collapsed onto wrong camera poses in the first updates, at 80 %
    # the gauge-aligned camera error stayed 1.4-2.1x the bound.
    particles_min: int = setting(
        10_000, low=2, doc="lower bound of the KLD-adaptive particle count (equal to "
        "particles_max: fixed)")
    particles_max: int = setting(
        50_000, low=2, doc="upper bound of the KLD-adaptive particle count, >= particles_min")
    resampler: str = setting("systematic", choices=_RESAMPLER_NAMES, doc="resampling scheme")
    resample_threshold: float = setting(
        0.5, unit="1", low=0, high=1, low_open=True,
        doc="resample when ESS < threshold * N (1: after every weighted update)")
    static_noise: str = setting(
        "shrinkage", choices=STATIC_NOISE_KINDS,
        doc="random-walk: noise on the static parameters at every update (the paper); "
        "shrinkage: Liu-West kernel after resampling; none")
    walk_xy: float = setting(0.005, unit="m", low=0,
                             doc="random-walk std per update of sensor positions")
    walk_yaw_deg: float = setting(0.2, unit="deg", low=0,
                                  doc="random-walk std per update of camera angles")
    walk_scale: float = setting(1e-4, unit="1", low=0,
                                doc="random-walk std per update of the range scale")
    walk_offset: float = setting(0.002, unit="m", low=0,
                                 doc="random-walk std per update of the range offset")
    shrinkage_discount: float = setting(
        0.98, unit="1", low=0, high=1, low_open=True,
        doc="Liu-West discount delta; shrink a = (3 delta - 1) / (2 delta)")
    shrinkage_scope: str = setting(
        "joint", choices=SHRINKAGE_SCOPES,
        doc="static: the kernel moves the sensor parameters only; joint: robot and sensors "
        "with their joint covariance (a regularized particle filter)")
    tempering_ess: float = setting(
        0.9, unit="1", low=0, high=1, high_open=True,
        doc="split an update into tempered stages when its ESS would fall below this "
        "fraction of N (0: off)")
    max_tempering_stages: int = setting(60, low=1, doc="most tempered stages per update")
    robot_roughening: float = setting(
        0.0, unit="1", low=0,
        doc="std of robot-pose jitter after resampling, as a fraction of the weighted std of "
        "each robot coordinate (0: off)")
    kld_epsilon: float = setting(0.05, unit="1", low=0, high=1, low_open=True, high_open=True,
                                 doc="KLD-sampling error bound (Fox 2003)")
    kld_delta: float = setting(0.01, unit="1", low=0, high=1, low_open=True, high_open=True,
                               doc="KLD-sampling confidence (Fox 2003)")
    kld_bin_xy: float = setting(0.1, unit="m", low=0, low_open=True,
                                doc="KLD histogram bin size of positions")
    kld_bin_yaw_deg: float = setting(5.0, unit="deg", low=0, low_open=True,
                                     doc="KLD histogram bin size of angles")
    cloud_updates: tuple[int, ...] = setting(
        (), low=0, doc="update indices at which to keep a particle cloud "
        "(diagnostics clouds, cloud_updates)")
    cloud_size: int = setting(2000, low=1, doc="particles in each kept cloud")
    kernel: str = setting(
        "numba", choices=KERNELS,
        doc="numba: compiled loops (the same numbers up to rounding); numpy: models.py itself")
    # One core per run by default: runs side by side (sweeps) or beside other work lose more to
    # threads waiting on each other than a second thread gains (measured on 2 shared cores).
    threads: int = setting(
        1, low=0, doc="threads of the compiled passes over large clouds (1: the calling "
        "thread; 0: numba's thread count); the numbers are the same for any count")
    use_range_initializer: bool = setting(
        True, doc="with range data, draw the beacons from the range-only initializer instead "
        "of the recording's broad prior")
    outlier_probability: float = setting(
        0.0, unit="1", low=0, high=1, high_open=True,
        doc="clutter weight w of the blob likelihood (0: the plain Gaussian)")
    @classmethod
    def presets(cls) -> Mapping[str, SIRConfig]:
        """``default`` (these defaults) and ``paper`` (the paper's sampling)."""
        return PRESETS

    def _check(self) -> None:
        if self.particles_max < self.particles_min:
            raise ConfigError(f"sir needs 2 <= particles_min <= particles_max, got "
                              f"{self.particles_min} > {self.particles_max}")
        super()._check()


#: The presets as complete configs. ``paper``: 20k..200k adaptive particles, resampling after
#: every weighted frame by plain draws by weight, a random walk on the sensor parameters at
#: every update (the paper does not give the walk's size; the defaults' 5 mm and 0.2 deg per
#: update are ours), no tempering.
PRESETS: Mapping[str, SIRConfig] = MappingProxyType({
    "default": SIRConfig(),
    "paper": SIRConfig(particles_min=20_000, particles_max=200_000, resampler="multinomial",
                       resample_threshold=1.0, static_noise="random-walk",
                       shrinkage_scope="static", tempering_ess=0.0, max_tempering_stages=1),
})


@dataclass(frozen=True)
class ChangeWatch:
    """Change detection's memory: per camera, whether each of its last detections was an
    outlier (oldest first, at most ``change_window``); the cameras re-spread and the outlier
    detections so far."""

    recent: tuple[tuple[bool, ...], ...]
    changes: int = 0
    outliers: int = 0


@dataclass
class SIRState:
    """Particles ``(N, D)`` and normalized log-weights ``(N,)`` (logsumexp 0), plus what the
    last update did and the clouds kept so far. layout: the particles' columns, the joint state
    and the calibration states the filter estimates (D is ``layout.dim``); velocity ``(T, 3)``:
    the odometry's body velocity (m/s, rad/s) where clock offsets are estimated; watch: change
    detection's memory, where it is on."""

    particles: FloatArray
    log_weights: FloatArray
    layout: models.StateLayout
    ess: float = 0.0
    resampled: bool = False
    stages: int = 0
    clouds: dict[int, FloatArray] = field(default_factory=dict)
    velocity: FloatArray | None = None
    watch: ChangeWatch | None = None


# ----------------------------------------------------------------------------------------------
# Pure helpers
# ----------------------------------------------------------------------------------------------


_HASH_MULTIPLIERS = np.array(
    [0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93,
     0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53, 0x94D049BB133111EB, 0xBF58476D1CE4E5B9],
    dtype=np.uint64)


def state_bins(particles: FloatArray, layout: models.StateLayout, bin_xy: float,
               bin_yaw: float) -> NDArray[np.uint64]:
    """One 64-bit histogram-bin id per particle ``(N,)`` over the joint state (m, rad bins)."""
    d = particles.shape[1]
    sizes = np.full(d, bin_xy)
    angles = list(layout.angle_indices)
    sizes[angles] = bin_yaw
    if layout.range_calibration_groups:
        # Scale is unitless: one bin per 1 % of scale; the offset bins like a position.
        for g in range(layout.range_calibration_groups):
            sizes[layout.range_calibration_group(g).start] = 0.01
    q = np.floor(particles / sizes).astype(np.int64).view(np.uint64)
    h = np.zeros(particles.shape[0], dtype=np.uint64)
    for j in range(d):
        h ^= q[:, j] * _HASH_MULTIPLIERS[j % len(_HASH_MULTIPLIERS)]
        h = (h << np.uint64(7)) | (h >> np.uint64(57))
    return h


def static_columns(layout: models.StateLayout) -> slice:
    """Columns of the static sensor parameters (everything after the robot)."""
    return layout.static


def walk_std(layout: models.StateLayout, s: SIRConfig) -> FloatArray:
    """Random-walk std per update of every static column ``(D - 3,)`` (m, rad, 1): ``walk_xy``
    on camera and beacon positions (a 6-DOF camera's height too), ``walk_yaw_deg`` on camera
    angles (a 6-DOF camera's roll, pitch and yaw), ``walk_scale`` and ``walk_offset`` on the
    range calibration; none on the calibration states (their spread is the prior's, kept by
    resampling)."""
    std = np.zeros(layout.dim - 3)
    std[layout.in_static(layout.cameras)] = s.walk_xy
    std[[j - 3 for j in layout.angle_indices[1:]]] = math.radians(s.walk_yaw_deg)
    std[layout.in_static(layout.beacons)] = s.walk_xy
    for g in range(layout.range_calibration_groups):
        scale = layout.in_static(layout.range_calibration_group(g)).start
        std[scale] = s.walk_scale
        std[scale + 1] = s.walk_offset
    return std


def wrap_state(particles: FloatArray, layout: models.StateLayout) -> FloatArray:
    """Copy of particles ``(N, D)`` with the angle columns wrapped and 6-DOF cameras' pitches
    reflected into [-pi/2, pi/2] (:func:`fold_pitch`)."""
    out = particles.copy()
    for j in layout.angle_indices:
        out[:, j] = models.wrap_angle(out[:, j])
    return fold_pitch(out, layout, wrapped=True)


def pitch_columns(layout: models.StateLayout) -> list[int]:
    """State columns of the 6-DOF cameras' pitches (none for planar cameras)."""
    if layout.camera_dim != 6:
        return []
    return [layout.camera(k).start + 4 for k in range(layout.n_cameras)]


def fold_pitch(particles: FloatArray, layout: models.StateLayout,
               wrapped: bool = False) -> FloatArray:
    """Particles ``(N, D)`` whose 6-DOF camera pitches are reflected into [-pi/2, pi/2]
    (``wrapped``: the angle columns are already wrapped; else they are wrapped here). The
    parameter vector's pitch lives there, and a reflecting boundary keeps a jitter or walk
    that crosses it on that side, with roll and yaw untouched so their circular means stay
    those of one continuous cloud (the equivalent Euler triple across the boundary has roll
    and yaw half a turn away). Planar cameras: the particles themselves."""
    columns = pitch_columns(layout)
    if not columns:
        return particles
    out = particles.copy()
    pitch = out[:, columns] if wrapped else models.wrap_angle(out[:, columns])
    half = 0.5 * math.pi
    out[:, columns] = np.where(pitch > half, math.pi - pitch,
                               np.where(pitch < -half, -math.pi - pitch, pitch))
    return out


def sample_prior(recording: Recording, n: int, rng: np.random.Generator,
                 beacon_prior: tuple[FloatArray, FloatArray] | None = None,
                 layout: models.StateLayout | None = None) -> FloatArray:
    """Draw n joint states ``(n, D)`` from the recording's Gaussian priors.

    beacon_prior: beacon means ``(m, 2)`` (m) and covariances ``(m, 2, 2)`` (m^2) replacing the
    recording's beacon prior, e.g. from :func:`slacbench.estimators.range_init.range_initial_guess`.
    layout: the particles' columns (D = ``layout.dim``; default the recording's joint state):
    its calibration states are drawn after the joint state, so that its draws are those of a
    run without them: the wheel scale from N(1, ``Prior.odometry_scale_std``^2), the clock
    offsets from N(0, ``Prior.camera_time_offset_std``^2) s.
    """
    joint = recording.layout
    layout = joint if layout is None else layout
    p = recording.prior
    beacon_mean, beacon_cov = (p.beacon_mean, p.beacon_cov) if beacon_prior is None \
        else beacon_prior
    blocks: list[tuple[slice, FloatArray, FloatArray]] = [(joint.robot, p.robot_mean, p.robot_cov)]
    for k in range(joint.n_cameras):
        blocks.append((joint.camera(k), p.camera_mean[k], p.camera_cov[k]))
    for j in range(joint.n_beacons):
        blocks.append((joint.beacon(j), beacon_mean[j], beacon_cov[j]))
    for g in range(joint.range_calibration_groups):
        blocks.append((joint.range_calibration_group(g), p.range_calibration_mean[g],
                       p.range_calibration_cov[g]))
    z = rng.standard_normal((n, joint.dim))
    out = np.empty((n, layout.dim))
    for sl, mean, cov in blocks:
        chol = np.linalg.cholesky(cov)
        out[:, sl] = mean + np.einsum("nj,ij->ni", z[:, sl], chol)
    out[:, :joint.dim] = wrap_state(out[:, :joint.dim], joint)
    if layout.scale_slice is not None:
        out[:, layout.scale_slice] = 1.0 + rng.standard_normal((n, 2)) * p.odometry_scale_std
    if layout.offset_slice is not None:
        out[:, layout.offset_slice] = (rng.standard_normal((n, layout.n_cameras))
                                       * p.camera_time_offset_std)
    return out


def frame_log_likelihood(particles: FloatArray, k: int, recording: Recording,
                         kernel: str = "numpy", threads: int = 1,
                         ignored: frozenset[int] = frozenset()) -> FloatArray | None:
    """Log-likelihood ``(N,)`` of frame k's measurements at each joint state, or None if the
    frame has none. Cameras through :func:`models.cameras_log_likelihood` (eq. 15-16) or its
    compiled loop (on up to ``threads`` threads, see :class:`SIRConfig`), ranges through
    :func:`models.predict_range` and :func:`models.range_log_likelihood`. ignored: cameras
    whose detections are left out (outliers of change detection)."""
    layout = recording.layout
    total: FloatArray | None = None
    rig = recording.cameras
    seen = rig.detected[k] if rig is not None else np.zeros(0, dtype=bool)
    if ignored:
        seen = seen & ~np.isin(np.arange(seen.shape[0]), sorted(ignored))
    if rig is not None and bool(seen.any()) and rig.camera_dim == 6:
        cams6 = particles[:, layout.cameras].reshape(particles.shape[0], layout.n_cameras, 6)
        assert rig.point_height is not None  # a validated 6-DOF rig has it
        total = models.cameras6_log_likelihood(particles[:, :3], cams6, rig.detections[k],
                                               seen, rig.lenses, rig.point_height,
                                               rig.pixel_cov)
    elif rig is not None and bool(seen.any()):
        if kernel == "numba":
            from slacbench.estimators import _sir_kernels as kernels

            total = kernels.cameras_log_likelihood(particles,
                                                   *_camera_table(k, recording, seen), threads)
        else:
            cams = particles[:, layout.cameras].reshape(particles.shape[0], layout.n_cameras, 3)
            total = models.cameras_log_likelihood(
                particles[:, :3], cams, rig.detections[k], seen, rig.intrinsics,
                rig.heights, rig.pixel_cov)
    return _plus_ranges_log_likelihood(total, particles, k, recording)


def _plus_ranges_log_likelihood(total: FloatArray | None, particles: FloatArray, k: int,
                                recording: Recording) -> FloatArray | None:
    """``total`` ``(N,)`` (None: nothing yet) plus the log-likelihood of frame k's ranges."""
    layout = recording.layout
    ranges = recording.ranges
    if ranges is not None:
        sl = ranges.at_frame(k)
        for b, value in zip(ranges.beacon[sl], ranges.value[sl], strict=True):
            cal: FloatArray | tuple[float, float] = (1.0, 0.0)
            if layout.range_calibration_groups:
                cal = particles[:, layout.range_calibration(int(b))]
            pred = models.predict_range(particles[:, :3], particles[:, layout.beacon(int(b))],
                                        cal, ranges.antenna)
            ll = models.range_log_likelihood(pred, float(value), ranges.sigma)
            total = ll if total is None else total + ll
    return total


def _camera_table(k: int, recording: Recording, detected: NDArray[np.bool_] | None = None
                  ) -> tuple[NDArray[np.int64], FloatArray]:
    """State offsets ``(c,)`` and the compiled likelihood's camera table ``(c, 13)`` of the
    cameras that saw the robot at frame k (c = 0 when none did), or of those of ``detected``
    ``(n,)``."""
    from slacbench.estimators import _sir_kernels as kernels

    rig = recording.cameras
    if rig is None:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 13))
    seen = np.flatnonzero(rig.detected[k] if detected is None else detected)
    intr = [rig.intrinsics[j] for j in seen]

    def col(name: str) -> FloatArray:
        return np.array([float(getattr(c, name)) for c in intr])

    table = kernels.camera_table(rig.detections[k][seen], col("f"), col("skew"), col("cx"),
                                 col("cy"), col("width"), col("height"), rig.heights[seen],
                                 rig.pixel_cov[seen])
    return (3 + 3 * seen).astype(np.int64), table


def predict_and_weigh(particles: FloatArray, k: int, recording: Recording,
                      walk: FloatArray | None, rng: np.random.Generator,
                      kernel: str = "numpy", threads: int = 1
                      ) -> tuple[FloatArray, FloatArray | None]:
    """:func:`predict_particles` by frame k's odometry, then :func:`frame_log_likelihood` of
    the moved particles ``(N, D)``: the moved particles and their log-likelihood ``(N,)`` (None
    when the frame has no measurement). The compiled kernel moves and weighs each row in one
    pass; the random numbers and the results are the same either way."""
    increment = recording.odometry[k]
    noise = recording.odometry_noise
    layout = recording.layout
    if kernel == "numba" and noise.kind == "increment" and layout.camera_dim == 3:
        from slacbench.estimators import _sir_kernels as kernels

        offsets, table = _camera_table(k, recording)
        moved, cam_ll = kernels.predict_log_likelihood(
            particles, np.asarray(increment, dtype=float), _increment_std(increment, noise),
            walk if walk is not None else np.zeros(layout.dim - 3), walk is not None,
            angle_mask(layout), rng, offsets, table, threads)
        return moved, _plus_ranges_log_likelihood(cam_ll if offsets.size else None, moved, k,
                                                  recording)
    moved = predict_particles(particles, increment, noise, layout, walk, rng, kernel, threads)
    return moved, frame_log_likelihood(moved, k, recording, kernel, threads)


def _increment_std(increment: FloatArray, noise: models.OdometryNoise) -> FloatArray:
    """Std ``(3,)`` of ``increment``-kind odometry noise about an increment (m, m, rad)."""
    return np.sqrt(np.diagonal(models.odometry_covariance(increment, noise)))


# ----------------------------------------------------------------------------------------------
# Faults: blobs, clock offsets and a moved camera
# ----------------------------------------------------------------------------------------------


def camera_measurements(recording: Recording, k: int,
                        associate: bool) -> tuple[FloatArray, ...]:
    """What each camera measured at frame k: n arrays ``(B_c, 2)`` px. Every blob of the rig's
    blob table when ``associate`` (:meth:`CameraRig.frame_blobs`), else the one detection (or
    none)."""
    rig = recording.cameras
    if rig is None:
        return ()
    if associate:
        return rig.frame_blobs(k)
    return tuple(rig.detections[k, c][None] if rig.detected[k, c] else np.zeros((0, 2))
                 for c in range(rig.n))


def camera_pixels(particles: FloatArray, k: int, c: int, recording: Recording,
                  layout: models.StateLayout, velocity: FloatArray | None
                  ) -> tuple[FloatArray, FloatArray]:
    """Each particle's pixel of the robot in camera c at frame k ``(N, 2)`` px, and the depth
    ``(N,)`` m to score it with (<= ``models.MIN_DEPTH`` where the camera does not image the
    point: behind it, or a 6-DOF lens's direction beyond its fold, whose pixel is a ghost).
    layout: the particles' columns. With clock offsets (``layout.offset_slice`` and the body
    velocity ``(T, 3)``) the camera sees the robot at :func:`models.shift_pose` of the
    particle's pose by its offset."""
    rig = recording.cameras
    assert rig is not None
    robot = particles[:, layout.robot]
    if layout.offset_slice is not None:
        assert velocity is not None
        robot = models.shift_pose(robot, velocity[k], particles[:, layout.clock_offset(c)])
    camera = particles[:, layout.camera(c)]
    if rig.camera_dim == 6:
        assert rig.point_height is not None  # a validated 6-DOF rig has it
        lens = rig.lenses[c]
        px, depth, in_view = models.project6(robot, camera[:, None, :], (lens,), rig.point_height)
        px, depth, in_view = px[:, 0], depth[:, 0], in_view[:, 0]
        # In front and inside the image but not in view: beyond the fold (a ghost pixel).
        inside = ((px[:, 0] >= 0) & (px[:, 0] < lens.width) & (px[:, 1] >= 0)
                  & (px[:, 1] < lens.height))
        return px, np.where(inside & ~in_view, 0.0, depth)
    px, depth, _ = models.project(robot, camera, rig.intrinsics[c], rig.heights[c])
    return px, depth


def fault_frame_log_likelihood(particles: FloatArray, k: int, recording: Recording,
                               layout: models.StateLayout, velocity: FloatArray | None,
                               associate: bool, outlier_probability: float,
                               ignored: frozenset[int] = frozenset()) -> FloatArray | None:
    """:func:`frame_log_likelihood` with the faults' camera models: each camera's measurements
    (:func:`camera_measurements`) scored by :func:`models.blob_log_likelihood` with clutter
    weight ``outlier_probability`` over its image, at the pixels of :func:`camera_pixels`
    (clock offsets included). One detection and no clutter is the plain Gaussian of eq. 16.
    ignored: cameras whose measurements are left out."""
    rig = recording.cameras
    total: FloatArray | None = None
    if rig is not None:
        images = rig.lenses if rig.camera_dim == 6 else rig.intrinsics
        for c, blobs in enumerate(camera_measurements(recording, k, associate)):
            if not blobs.shape[0] or c in ignored:
                continue
            px, depth = camera_pixels(particles, k, c, recording, layout, velocity)
            image = images[c]
            ll = models.blob_log_likelihood(px, blobs, rig.pixel_cov[c], outlier_probability,
                                            float(image.width * image.height), depth=depth,
                                            intrinsics=image)
            total = ll if total is None else total + ll
    return _plus_ranges_log_likelihood(total, particles, k, recording)


def innovation_nis(particles: FloatArray, weights: FloatArray, k: int, c: int,
                   blobs: FloatArray, recording: Recording, layout: models.StateLayout,
                   velocity: FloatArray | None) -> float:
    """Normalized innovation squared of camera c's measurement at frame k under the cloud's
    predictive: the weighted mean and covariance of the particles' predicted pixels (those the
    camera images) plus the pixel covariance, against the nearest of ``blobs`` ``(B, 2)`` px;
    inf when no particle predicts an imaged pixel."""
    rig = recording.cameras
    assert rig is not None
    px, depth = camera_pixels(particles, k, c, recording, layout, velocity)
    w = np.where(depth > models.MIN_DEPTH, weights, 0.0)
    if not w.sum() > 0:
        return math.inf
    w = w / w.sum()
    mean = weighted_mean(px, w, ())
    cov = weighted_covariance(deviations(px, mean, ()), w) + rig.pixel_cov[c]
    r = blobs - mean
    return float(np.min(np.einsum("bi,ij,bj->b", r, np.linalg.inv(cov), r)))


def respread_camera(particles: FloatArray, layout: models.StateLayout, c: int,
                    prior_cov: FloatArray, rng: np.random.Generator) -> FloatArray:
    """Particles ``(N, D)`` whose camera c is re-spread: each particle's camera parameters plus
    a draw of the prior's covariance ``(d, d)`` (m, rad), around the values they hold, as the
    prior spread the cameras at the start (angles wrapped, a 6-DOF pitch folded)."""
    out = particles.copy()
    sl = layout.camera(c)
    chol = np.linalg.cholesky(prior_cov)
    out[:, sl] += np.einsum("nj,ij->ni", rng.standard_normal((out.shape[0], chol.shape[0])), chol)
    return wrap_state(out, layout)


def predict_particles(particles: FloatArray, increment: FloatArray, noise: models.OdometryNoise,
                      layout: models.StateLayout, walk: FloatArray | None,
                      rng: np.random.Generator, kernel: str = "numpy",
                      threads: int = 1, scale: slice | None = None) -> FloatArray:
    """Sampling step (eq. 12-13): ``(N, D)`` -> ``(N, D)``. The robot moves by the odometry
    model; if ``walk`` ``(D - 3,)`` is given, static columns get a random walk of that std.
    scale: the columns of each particle's wheel scale ``[s_t, s_r]``: the measured increment
    with its noise is then turned into the true one by :func:`models.calibrate_increments`."""
    d = particles.shape[1]
    if kernel == "numba" and noise.kind == "increment" and scale is None:
        from slacbench.estimators import _sir_kernels as kernels

        moved = kernels.predict(np.ascontiguousarray(particles),
                                np.asarray(increment, dtype=float),
                                _increment_std(increment, noise),
                                walk if walk is not None else np.zeros(d - 3),
                                walk is not None, angle_mask(layout, d), rng, threads)
        # the kernel wraps the walked angles; a walked 6-DOF pitch is folded here
        return fold_pitch(moved, layout, wrapped=True) if walk is not None else moved
    out = particles.copy()
    if scale is None:
        out[:, :3] = models.sample_motion(particles[:, :3], increment, noise, rng)
    else:
        # The noise is the measured increment's: sampled from the origin it is the noisy
        # measured increment itself, which each particle's wheel scale then calibrates.
        noisy = models.sample_motion(np.zeros((particles.shape[0], 3)), increment, noise, rng)
        out[:, :3] = models.motion_predict(particles[:, :3],
                                           models.calibrate_increments(noisy, particles[:, scale]))
    if walk is None:
        return out
    out[:, 3:] += rng.standard_normal((particles.shape[0], d - 3)) * walk
    return wrap_state(out, layout)


def angle_mask(layout: models.StateLayout, dim: int | None = None) -> NDArray[np.bool_]:
    """``(D,)`` True at the angle columns (D: ``dim``, default the joint state's size; fault
    columns after it are no angles)."""
    mask = np.zeros(layout.dim if dim is None else dim, dtype=bool)
    mask[list(layout.angle_indices)] = True
    return mask


def block_ends(layout: models.StateLayout) -> NDArray[np.int64]:
    """``(D,)`` end column of each column's block (:meth:`StateLayout.blocks`): robot, each
    camera, each beacon, each calibration group (the blocks whose covariances a snapshot
    reports), the wheel scale and the clock offsets."""
    ends = np.empty(layout.dim, dtype=np.int64)
    for sl in layout.blocks():
        ends[sl] = sl.stop
    return ends


# ----------------------------------------------------------------------------------------------
# The estimator
# ----------------------------------------------------------------------------------------------


class SIRParticleFilter(OnlineEstimator[SIRConfig, SIRState]):
    """Sampling-importance-resampling particle filter over robot and sensor states."""

    name = "sir"
    config_type = SIRConfig
    uses = ("odometry", "cameras", "ranges")
    camera_dof = (3, 6)

    def memory_needs(self, recording: Recording) -> dict[str, float]:
        """Adds the particle arrays: sampling from the prior and the shrinkage move hold
        about six ``(N, D)`` float64 arrays at once, plus the kept clouds."""
        cfg = self.config
        d = self.state_layout(recording).dim
        needs = super().memory_needs(recording)
        needs[f"particles_max={cfg.particles_max} particles x {d} states"] = \
            8.0 * d * (6.0 * cfg.particles_max + len(cfg.cloud_updates) * cfg.cloud_size)
        return needs

    # -- the public online interface ---------------------------------------------------------

    def state_layout(self, recording: Recording) -> models.StateLayout:
        """The particles' columns: the recording's joint state with the wheel scale
        (``calibrate_odometry``) and, where there are cameras, their clock offsets
        (``estimate_time_offset``)."""
        return recording.layout.with_calibration(
            wheel_scale=self.config.calibrate_odometry,
            clock_offsets=self.config.estimate_time_offset and recording.n_cameras > 0)

    def initialize(self, recording: Recording, rng: np.random.Generator) -> SIRState:
        cfg = self.config
        n = cfg.particles_max
        # A beacon heard from a wide prior is multimodal in range-only data; a particle cloud
        # that size cannot cover it, so start from the range-only initializer's fit.
        guess = range_initial_guess(recording) if cfg.use_range_initializer else None
        layout = self.state_layout(recording)
        particles = sample_prior(recording, n, rng, guess, layout)
        velocity = (models.body_velocity(recording.odometry, recording.timestamps)
                    if layout.offset_slice is not None else None)
        watch = (ChangeWatch(tuple(() for _ in range(recording.n_cameras)))
                 if cfg.change_detection else None)
        state = SIRState(particles, np.full(n, -math.log(n)), layout, ess=float(n),
                         velocity=velocity, watch=watch)
        return self._update(state, 0, recording, rng,
                            self._frame_log_likelihood(state, particles, 0, recording))

    def step(self, state: SIRState, k: int, recording: Recording,
             rng: np.random.Generator) -> SIRState:
        cfg = self.config
        layout = state.layout
        walk = None
        if cfg.static_noise == "random-walk" and layout.dim > 3:
            # the calibration states take no walk: their spread is the prior's, kept by
            # resampling
            walk = walk_std(layout, cfg)
        ll: FloatArray | None
        if layout.scale_slice is None and not self._fault_likelihood(state, recording):
            particles, ll = predict_and_weigh(state.particles, k, recording, walk, rng,
                                              cfg.kernel, cfg.threads)
        else:
            particles = predict_particles(state.particles, recording.odometry[k],
                                          recording.odometry_noise, layout, walk, rng,
                                          cfg.kernel, cfg.threads, scale=layout.scale_slice)
            ll = self._frame_log_likelihood(state, particles, k, recording)
        watch = state.watch
        ignored: frozenset[int] = frozenset()
        if watch is not None:
            moved_before = watch.changes
            particles, watch, ignored = self._watch_cameras(state, particles, k, recording, rng)
            if watch.changes != moved_before or ignored:
                ll = self._frame_log_likelihood(state, particles, k, recording, ignored)
        moved = SIRState(particles, state.log_weights, layout, ess=state.ess,
                         clouds=state.clouds, velocity=state.velocity, watch=watch)
        return self._update(moved, k, recording, rng, ll, ignored)

    def _fault_likelihood(self, state: SIRState, recording: Recording) -> bool:
        """Whether frames are scored by :func:`fault_frame_log_likelihood`: blobs to associate
        or clock offsets to apply."""
        rig = recording.cameras
        return rig is not None and (
            (self.config.associate and rig.blobs is not None)
            or state.layout.offset_slice is not None)

    def _frame_log_likelihood(self, state: SIRState, particles: FloatArray, k: int,
                              recording: Recording, ignored: frozenset[int] = frozenset()
                              ) -> FloatArray | None:
        """Frame k's log-likelihood ``(N,)`` of ``particles`` without the cameras
        ``ignored`` (None: nothing measured)."""
        cfg = self.config
        if self._fault_likelihood(state, recording):
            return fault_frame_log_likelihood(particles, k, recording, state.layout,
                                              state.velocity, cfg.associate,
                                              cfg.outlier_probability, ignored)
        return frame_log_likelihood(particles, k, recording, cfg.kernel, cfg.threads, ignored)

    def _watch_cameras(self, state: SIRState, particles: FloatArray, k: int,
                       recording: Recording, rng: np.random.Generator
                       ) -> tuple[FloatArray, ChangeWatch, frozenset[int]]:
        """Change detection at frame k on the predicted particles: each camera's measurement
        is an outlier when :func:`innovation_nis` exceeds ``change_chi2``; a camera with
        ``change_count`` of its last ``change_window`` measurements outliers is re-spread
        (:func:`respread_camera`) and its window restarts. Returns the particles, the new
        memory and the cameras whose outlier is left out of this frame's weighting: as an
        EKF's gate drops it, so that a moved camera does not pull the robot and the other
        cameras toward its new pose before it is re-spread."""
        cfg = self.config
        watch = state.watch
        assert watch is not None
        weights = normalized_weights(state.log_weights)
        recent = list(watch.recent)
        changes, outliers = watch.changes, watch.outliers
        ignored = set()
        for c, blobs in enumerate(camera_measurements(recording, k, cfg.associate)):
            if not blobs.shape[0]:
                continue
            nis = innovation_nis(particles, weights, k, c, blobs, recording, state.layout,
                                 state.velocity)
            outlier = nis > cfg.change_chi2
            outliers += int(outlier)
            flags = (*recent[c], outlier)[-cfg.change_window:]
            if sum(flags) >= cfg.change_count:
                particles = respread_camera(particles, state.layout, c,
                                            recording.prior.camera_cov[c], rng)
                changes += 1
                flags = ()
            elif outlier:
                ignored.add(c)
            recent[c] = flags
        return particles, ChangeWatch(tuple(recent), changes, outliers), frozenset(ignored)

    def snapshot(self, state: SIRState) -> Snapshot:
        layout = state.layout
        w = normalized_weights(state.log_weights)
        angles = layout.angle_indices
        if self.config.kernel == "numba":
            from slacbench.estimators import _sir_kernels as kernels

            dim = state.particles.shape[1]
            mean, full_cov = kernels.weighted_moments(np.ascontiguousarray(state.particles), w,
                                                      angle_mask(layout, dim),
                                                      block_ends(layout),
                                                      self.config.threads)

            def block_cov(sl: slice) -> FloatArray:
                return np.array(full_cov[sl, sl])
        else:
            mean = weighted_mean(state.particles, w, angles)
            dev = deviations(state.particles, mean, angles)

            def block_cov(sl: slice) -> FloatArray:
                return weighted_covariance(dev[:, sl], w)

        n, m, g = layout.n_cameras, layout.n_beacons, layout.range_calibration_groups
        cameras = cameras_cov = beacons = beacons_cov = calibration = None
        if n:
            cameras = mean[layout.cameras].reshape(n, layout.camera_dim)
            cameras_cov = np.stack([block_cov(layout.camera(j)) for j in range(n)])
        if m:
            beacons = mean[layout.beacons].reshape(m, 2)
            beacons_cov = np.stack([block_cov(layout.beacon(j)) for j in range(m)])
        if g:
            calibration = mean[layout.range_calibrations].reshape(g, 2)
        diagnostics = {"particles": float(state.particles.shape[0]), "ess": state.ess,
                       "resampled": float(state.resampled),
                       "tempering_stages": float(state.stages)}
        if state.watch is not None:
            diagnostics["camera_changes"] = float(state.watch.changes)
            diagnostics["camera_outliers"] = float(state.watch.outliers)
        scale = offsets = None
        if layout.scale_slice is not None:
            scale = np.array(mean[layout.scale_slice])
        if layout.offset_slice is not None:
            offsets = np.array(mean[layout.offset_slice])
        return Snapshot(
            robot=mean[:3], robot_cov=block_cov(layout.robot), cameras=cameras,
            cameras_cov=cameras_cov, beacons=beacons, beacons_cov=beacons_cov,
            range_calibration=calibration, odometry_scale=scale, camera_time_offset=offsets,
            diagnostics=diagnostics)

    def finalize(self, state: SIRState, estimate: Estimate, recording: Recording) -> Estimate:
        """Adds the kept particle clouds (``cloud_updates``) to the diagnostics."""
        if not self.config.cloud_updates:
            return estimate
        kept = sorted(state.clouds)
        diagnostics = dict(estimate.diagnostics)
        diagnostics["cloud_updates"] = np.array(kept, dtype=float)
        diagnostics["clouds"] = (np.stack([state.clouds[u] for u in kept]) if kept
                                 else np.zeros((0, self.config.cloud_size,
                                                self.state_layout(recording).dim)))
        return dataclasses.replace(estimate, diagnostics=diagnostics)

    # -- one measurement update --------------------------------------------------------------

    def _update(self, state: SIRState, k: int, recording: Recording, rng: np.random.Generator,
                ll: FloatArray | None, ignored: frozenset[int] = frozenset()) -> SIRState:
        """Weight by frame k's log-likelihood ``ll`` ``(N,)`` of the state's particles (None:
        no measurement; the cameras ``ignored`` left out), tempered if needed; resample when
        the ESS is low; keep a cloud if asked."""
        cfg = self.config
        particles, log_w = state.particles, state.log_weights
        n = particles.shape[0]

        def loglik(p: FloatArray) -> FloatArray | None:
            return self._frame_log_likelihood(state, p, k, recording, ignored)

        stages = 0
        resampled = False
        ess = float(n)
        if ll is None:
            _, ess = normalize_log_weights(log_w)
        else:
            remaining = 1.0
            while True:
                stages += 1
                beta = remaining
                if cfg.tempering_ess > 0 and stages < cfg.max_tempering_stages:
                    beta = _tempering_step(log_w, ll, remaining,
                                           cfg.tempering_ess * particles.shape[0])
                log_w, ess = normalize_log_weights(log_w + beta * ll)
                remaining -= beta
                if remaining <= 1e-12:
                    break
                # An intermediate stage: resample and move, then re-weigh the moved particles
                # with the likelihood still to apply.
                particles, log_w = self._resample(particles, log_w, state.layout, rng,
                                                  adapt=True)
                resampled = True
                ll = loglik(particles)
                assert ll is not None
            if ess < cfg.resample_threshold * particles.shape[0] or cfg.resample_threshold >= 1.0:
                particles, log_w = self._resample(particles, log_w, state.layout, rng,
                                                  adapt=True)
                resampled = True
        clouds = state.clouds
        # a run shorter than an asked-for update keeps its last update instead (Fig. 7's "end")
        last_instead = k == recording.n_frames - 1 and any(
            u >= recording.n_frames for u in cfg.cloud_updates)
        if k in cfg.cloud_updates or last_instead:
            clouds = dict(clouds)
            clouds[k] = _cloud(particles, log_w, cfg.cloud_size, k)
        return SIRState(particles, log_w, state.layout, ess=ess, resampled=resampled,
                        stages=stages, clouds=clouds, velocity=state.velocity, watch=state.watch)

    def _resample(self, particles: FloatArray, log_w: FloatArray, layout: models.StateLayout,
                  rng: np.random.Generator, adapt: bool) -> tuple[FloatArray, FloatArray]:
        """Resample (to a KLD-chosen count if ``adapt``), then apply the configured moves."""
        cfg = self.config
        n = particles.shape[0]
        w = normalized_weights(log_w)
        resample = get_resampler(cfg.resampler)
        if adapt and cfg.particles_min < cfg.particles_max:
            candidates = resample(w, cfg.particles_max, rng)
            # Candidates in random order so every prefix is a fair sample of the posterior.
            candidates = candidates[rng.permutation(candidates.shape[0])]
            # bins over the joint SLAC state only: the calibration states do not raise the count
            bins = state_bins(particles[candidates, :layout.slac_dim], layout, cfg.kld_bin_xy,
                              math.radians(cfg.kld_bin_yaw_deg))
            m = kld_count(bins, cfg.particles_min, cfg.particles_max, cfg.kld_epsilon,
                          cfg.kld_delta)
            idx = np.sort(candidates[:m])
        else:
            idx = resample(w, n, rng)
        if cfg.kernel == "numba":
            from slacbench.estimators import _sir_kernels as kernels

            new = kernels.gather(particles, idx, cfg.threads)
        else:
            new = particles[idx]
        if cfg.static_noise == "shrinkage" and new.shape[1] > 3:
            new = _shrink_static(new, layout, cfg.shrinkage_discount, rng,
                                 first_column=0 if cfg.shrinkage_scope == "joint" else 3)
        if cfg.robot_roughening > 0:
            new = _roughen_robot(new, cfg.robot_roughening, rng)
        m_new = new.shape[0]
        return new, np.full(m_new, -math.log(m_new))


def _tempering_step(log_w: FloatArray, ll: FloatArray, remaining: float, target: float) -> float:
    """Largest beta <= remaining with ESS(log_w + beta ll) >= target (bisection)."""
    if log_effective_sample_size(log_w + remaining * ll) >= target:
        return remaining
    lo, hi = 0.0, remaining
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if log_effective_sample_size(log_w + mid * ll) >= target:
            lo = mid
        else:
            hi = mid
    # A zero step would stall; the smallest useful step is a small fraction of the rest.
    return max(lo, 1e-3 * remaining)


def _shrink_static(particles: FloatArray, layout: models.StateLayout, discount: float,
                   rng: np.random.Generator, first_column: int = 3) -> FloatArray:
    """Liu-West move on columns ``first_column..D-1`` (3: the static sensor columns and the
    fault columns; 0: the whole state) of equally weighted particles ``(N, D)``:
    ``theta <- a theta + (1 - a) mean + sqrt(1 - a^2) L e``, L the Cholesky factor of their
    covariance; the spread is kept, the particles are made distinct."""
    a = (3.0 * discount - 1.0) / (2.0 * discount)
    cols = slice(first_column, particles.shape[1])
    theta = particles[:, cols]
    n = theta.shape[0]
    w = np.full(n, 1.0 / n)
    angles = tuple(j - first_column for j in layout.angle_indices if j >= first_column)
    mean = weighted_mean(theta, w, angles)
    dev = deviations(theta, mean, angles)
    cov = weighted_covariance(dev, w)
    d = cov.shape[0]
    scale = np.sqrt(np.maximum(np.diag(cov), 0.0))
    scale = np.where(scale > 0, scale, 1.0)
    # Cholesky of the correlation matrix plus a tiny ridge: the covariance can be singular
    # right after a collapse to a few parents.
    corr = cov / np.outer(scale, scale)
    chol = np.linalg.cholesky(corr + 1e-9 * np.eye(d)) * scale[:, None]
    h = math.sqrt(max(0.0, 1.0 - a * a))
    moved = mean + a * dev + h * np.einsum("nj,ij->ni", rng.standard_normal((n, d)), chol)
    out = particles.copy()
    out[:, cols] = moved
    return wrap_state(out, layout)


def _roughen_robot(particles: FloatArray, fraction: float, rng: np.random.Generator) -> FloatArray:
    """Add Gaussian jitter to the robot columns of equally weighted particles ``(N, D)``:
    std = fraction x their std (the yaw's about its circular mean)."""
    robot = particles[:, :3]
    n = robot.shape[0]
    _, cov = weighted_moments(robot, np.full(n, 1.0 / n), (2,))
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    out = particles.copy()
    out[:, :3] = robot + rng.standard_normal(robot.shape) * (fraction * std)
    out[:, 2] = models.wrap_angle(out[:, 2])
    return out


def _cloud(particles: FloatArray, log_w: FloatArray, size: int, k: int) -> FloatArray:
    """A weighted subsample ``(size, D)`` for plotting; drawn with its own generator seeded by
    the update index so asking for clouds never changes the filter's random stream."""
    idx = RESAMPLERS["systematic"](normalized_weights(log_w), size, np.random.default_rng(k))
    return particles[idx].copy()

