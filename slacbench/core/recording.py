"""The immutable recording every estimator reads: odometry, sensor measurements, priors, truth.

A recording has T frames at increasing timestamps. Frame k carries the odometry increment from
frame k-1 to k (row 0 is zero) and the measurements taken at frame k. Sensor kinds sit side by
side and each is optional: pixel detections from environmental cameras, ranges to beacons, and
laser scans for map-based localization.

Arrays are stored read-only; constructing a recording validates shapes, finiteness, time
order and physical sense (camera heights above the detected point positive, detections inside
their image, covariances positive definite, ranges and laser readings within what a sensor can
report) and raises :class:`RecordingError` with a one-line message naming the field.

Cameras are planar (the paper's model: ``[x, y, yaw]`` at a known height above the detected
point, pinhole intrinsics) or 6-DOF (``[x, y, z, roll, pitch, yaw]`` with z above the floor,
OpenCV lenses with distortion, the detected point at a known height above the floor; see
:mod:`slacbench.core.models`). :attr:`CameraRig.camera_dim` says which; the priors, the truth and
:attr:`Recording.layout` follow it. Planar recordings are stored as format version 1, 6-DOF ones
as version 2 (an older reader then refuses them by their version, not by a missing key).
"""

from __future__ import annotations

import json
import math
import zipfile
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slacbench.core.errors import InputError
from slacbench.core.models import CameraIntrinsics, LensIntrinsics, OdometryNoise, StateLayout
from slacbench.core.occupancy import OccupancyGrid
from slacbench.core.output import FolderKind, check_apart, check_folder, staged_folder, write_file, write_text

#: On-disk format of a recording without 6-DOF cameras (every planar recording).
FORMAT_VERSION = 1
#: On-disk format of a recording with 6-DOF cameras: version 1 plus ``camera_dof`` and lenses.
FORMAT_VERSION_6DOF = 2
#: Camera block sizes: the planar camera ``[x, y, yaw]``, the 6-DOF one ``[x, y, z, roll,
#: pitch, yaw]``.
CAMERA_DIMS = (3, 6)
#: Round-off (rad) allowed past +-90 deg of pitch, for a straight-down camera whose Euler
#: angles come out of a rotation matrix.
PITCH_TOLERANCE_RAD = 1e-9


class RecordingError(InputError):
    """A recording (or a file that should hold one) is malformed."""


def _frozen(a: Any, dtype: Any = float) -> NDArray[Any]:
    arr = np.array(a, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr


def _check_shape(name: str, arr: NDArray[Any], shape: tuple[int | None, ...]) -> None:
    ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape, strict=True))
    if not ok:
        want = "x".join("?" if s is None else str(s) for s in shape)
        got = "x".join(str(d) for d in arr.shape)
        raise RecordingError(f"{name} must have shape {want}, got {got}")


def _check_finite(name: str, arr: NDArray[Any]) -> None:
    if not np.all(np.isfinite(arr)):
        raise RecordingError(f"{name} contains NaN or infinite values")


def _check_cov(name: str, cov: NDArray[Any]) -> None:
    """One ``(d, d)`` covariance or a stack ``(n, d, d)``; the message names the first bad one."""
    _check_finite(name, cov)
    stack = cov.reshape((-1, *cov.shape[-2:]))
    which = (lambda i: f" {i}") if cov.ndim > 2 else (lambda i: "")
    asym = np.flatnonzero(~np.all(np.isclose(stack, np.swapaxes(stack, -1, -2), rtol=0.0,
                                             atol=1e-12), axis=(1, 2)))
    if asym.size:
        raise RecordingError(f"{name}{which(asym[0])} must be symmetric")
    low = np.linalg.eigvalsh(stack).min(axis=1)
    bad = np.flatnonzero(low <= 0)
    if bad.size:
        raise RecordingError(f"{name}{which(bad[0])} must be positive definite (smallest "
                             f"eigenvalue {low[bad[0]]:.3g})")


def _check_number(name: str, value: Any) -> float:
    """A real scalar (not a bool, string or array); returns it as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise RecordingError(f"{name} must be a number, got {value!r}")
    return float(value)


#: How far (px) past the image border a detection may lie: half a pixel. Centroids are computed
#: with pixel centres at integers (OpenCV's moments: 0..w-1) or at half-integers (0.5..w-0.5);
#: either way a point seen in the image lies within [-0.5, w + 0.5]. The simulator marks a
#: detection only when both the true and the noisy pixel are inside [0, w) x [0, h).
IMAGE_MARGIN_PX = 0.5
#: Largest image side (px) a camera of a recording may have, the limit a scenario's cameras
#: have too: a width or height above it is a typo, not a sensor.
MAX_IMAGE_SIDE = 65536
#: Largest robot speed (m/s) an odometry increment may imply over its frame's interval: more
#: than any wheeled robot drives, so only a corrupt increment or clock goes past it.
MAX_ODOMETRY_SPEED = 100.0

#: A range is a distance: it reads below zero only by its noise, and never by this many sigmas.
NEGATIVE_RANGE_SIGMAS = 5.0


def _frames_between(frame: NDArray[np.int64], start: int, stop: int) -> slice:
    """The slice of a frame-sorted index array ``(M,)`` holding frames ``start..stop-1``."""
    lo, hi = np.searchsorted(frame, [start, stop])
    return slice(int(lo), int(hi))


@dataclass(frozen=True)
class BlobDetections:
    """Every foreground blob the cameras' detectors found, not only the one taken as the robot.

    People walking through a room make blobs of their own, some larger than the robot's; an
    estimator that associates data chooses among them. frame: ``(M,)`` int frame index
    (non-decreasing); camera: ``(M,)`` int camera index; pixel: ``(M, 2)`` px blob centroid;
    area: ``(M,)`` px^2, positive. :attr:`CameraRig.detections` keeps one detection per camera
    and frame (the largest blob), so an estimator that does not associate reads that.
    """

    frame: NDArray[np.int64]
    camera: NDArray[np.int64]
    pixel: NDArray[np.float64]
    area: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name, dt in (("frame", np.int64), ("camera", np.int64), ("pixel", float),
                         ("area", float)):
            object.__setattr__(self, name, _frozen(getattr(self, name), dt))
        m = self.frame.shape[0]
        for name in ("frame", "camera", "area"):
            _check_shape(f"blob {name}", getattr(self, name), (m,))
        _check_shape("blob pixel", self.pixel, (m, 2))
        _check_finite("blob pixel", self.pixel)
        _check_finite("blob area", self.area)
        if m and np.any(np.diff(self.frame) < 0):
            raise RecordingError("blobs must be sorted by frame")
        if m and self.frame.min() < 0:
            raise RecordingError(f"blob frame index must not be negative, got {self.frame.min()}")
        if m and self.camera.min() < 0:
            raise RecordingError(f"blob camera index must not be negative, got {self.camera.min()}")
        small = np.flatnonzero(self.area <= 0)
        if small.size:
            i = int(small[0])
            raise RecordingError(f"blob area (px^2) must be positive: blob {i} has {self.area[i]:g}")

    @property
    def size(self) -> int:
        return int(self.frame.shape[0])

    def at_frame(self, k: int) -> slice:
        """Slice of the blobs of frame k (every camera)."""
        return _frames_between(self.frame, k, k + 1)

    def window(self, start: int, stop: int) -> BlobDetections:
        """The blobs of frames ``start..stop-1``, renumbered from 0."""
        sl = _frames_between(self.frame, start, stop)
        return BlobDetections(frame=self.frame[sl] - start, camera=self.camera[sl],
                              pixel=self.pixel[sl], area=self.area[sl])


@dataclass(frozen=True, kw_only=True)
class CameraRig:
    """Fixed environmental cameras and their per-frame detections of the robot.

    camera_dim: 3 for planar cameras (the paper's), 6 for 6-DOF ones. Planar cameras:
    intrinsics, one per camera; heights ``(n,)`` camera height above the robot's detected point
    (m). 6-DOF cameras: lenses, one per camera (pinhole and OpenCV distortion); point_height, the
    robot's detected point's height above the floor (m); intrinsics and heights stay empty (a
    6-DOF camera's height is part of its pose). Both: pixel_cov ``(n, 2, 2)`` px^2, the Σ of
    eq. 16 assumed by estimators; detections ``(T, n, 2)`` px (NaN where not detected);
    detected ``(T, n)`` bool.
    """

    intrinsics: tuple[CameraIntrinsics, ...] = ()
    heights: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    pixel_cov: NDArray[np.float64]
    detections: NDArray[np.float64]
    detected: NDArray[np.bool_]
    camera_dim: int = 3
    lenses: tuple[LensIntrinsics, ...] = ()
    point_height: float | None = None
    blobs: BlobDetections | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "intrinsics", tuple(self.intrinsics))
        object.__setattr__(self, "lenses", tuple(self.lenses))
        object.__setattr__(self, "heights", _frozen(self.heights))
        object.__setattr__(self, "pixel_cov", _frozen(self.pixel_cov))
        object.__setattr__(self, "detected", _frozen(self.detected, bool))
        det = np.array(self.detections, dtype=float, copy=True)
        if isinstance(self.camera_dim, bool) or self.camera_dim not in CAMERA_DIMS:
            raise RecordingError(f"camera_dim must be 3 (planar cameras) or 6 (6-DOF cameras), "
                                 f"got {self.camera_dim!r}")
        if self.camera_dim == 3:
            self._check_planar()
        else:
            self._check_6dof()
        n = self.n
        _check_shape("pixel covariance", self.pixel_cov, (n, 2, 2))
        _check_cov("pixel covariance", self.pixel_cov)
        _check_shape("detections", det, (None, n, 2))
        _check_shape("detection mask", self.detected, (det.shape[0], n))
        if not np.all(np.isfinite(det[self.detected])):
            raise RecordingError("detections contain NaN or infinite values where marked detected")
        det[~self.detected] = np.nan
        images = self.lenses if self.camera_dim == 6 else self.intrinsics
        _check_images(images)
        _check_in_image(det, self.detected, images)
        det.setflags(write=False)
        object.__setattr__(self, "detections", det)
        if self.blobs is not None:
            self._check_blobs(det.shape[0], images)

    def _check_blobs(self, n_frames: int, images: Sequence[CameraIntrinsics | LensIntrinsics]
                     ) -> None:
        b = self.blobs
        if not isinstance(b, BlobDetections):
            raise RecordingError(f"blobs must be BlobDetections, got {type(b).__name__}")
        if not b.size:
            return
        if b.frame.max() >= n_frames:
            raise RecordingError(f"blob frame index {b.frame.max()} is past the last of "
                                 f"{n_frames} frames")
        if b.camera.max() >= self.n:
            raise RecordingError(f"blob camera index {b.camera.max()} is past the last of "
                                 f"{self.n} cameras")
        if images:
            size = np.array([[i.width, i.height] for i in images], dtype=float)[b.camera]
            m = IMAGE_MARGIN_PX
            outside = np.flatnonzero(np.any((b.pixel < -m) | (b.pixel > size + m), axis=1))
            if outside.size:
                i = int(outside[0])
                raise RecordingError(f"blob {i} (camera {b.camera[i]}, frame {b.frame[i]}) at "
                                     f"({b.pixel[i, 0]:g}, {b.pixel[i, 1]:g}) px lies outside "
                                     f"its camera's image")

    def _check_planar(self) -> None:
        if self.lenses or self.point_height is not None:
            raise RecordingError("lenses and point_height describe 6-DOF cameras; a planar rig "
                                 "(camera_dim 3) takes intrinsics and heights")
        for k, intr in enumerate(self.intrinsics):
            if not isinstance(intr, CameraIntrinsics):
                raise RecordingError(f"camera {k} intrinsics must be CameraIntrinsics, got "
                                     f"{type(intr).__name__}")
        _check_shape("camera heights", self.heights, (len(self.intrinsics),))
        _check_finite("camera heights", self.heights)
        low = np.flatnonzero(self.heights <= 0)
        if low.size:
            k = int(low[0])
            raise RecordingError(f"camera heights (m above the robot's detected point) must be "
                                 f"positive: camera {k} has {self.heights[k]:g}")

    def _check_6dof(self) -> None:
        if self.intrinsics or self.heights.size:
            raise RecordingError("a 6-DOF rig (camera_dim 6) takes its cameras' intrinsics from "
                                 "lenses and their heights from their poses: intrinsics and "
                                 "heights must be empty")
        for k, lens in enumerate(self.lenses):
            if not isinstance(lens, LensIntrinsics):
                raise RecordingError(f"camera {k} lens must be LensIntrinsics, got "
                                     f"{type(lens).__name__}")
        if self.point_height is None:
            raise RecordingError("a 6-DOF rig (camera_dim 6) needs point_height, the robot's "
                                 "detected point's height above the floor (m)")
        height = _check_number("point_height", self.point_height)
        if not (math.isfinite(height) and height >= 0):
            raise RecordingError(f"point_height (m above the floor of the robot's detected "
                                 f"point) must be finite and not negative, got "
                                 f"{self.point_height!r}")
        object.__setattr__(self, "point_height", height)

    @property
    def n(self) -> int:
        return len(self.lenses) if self.camera_dim == 6 else len(self.intrinsics)

    def frame_blobs(self, k: int) -> tuple[NDArray[np.float64], ...]:
        """Every blob of each camera at frame k: n arrays ``(B_c, 2)`` px. Without a blob table,
        the camera's detection (one blob) where it detected the robot, else none."""
        if self.blobs is None:
            return tuple(self.detections[k, c][None] if self.detected[k, c] else np.zeros((0, 2))
                         for c in range(self.n))
        sl = self.blobs.at_frame(k)
        cams, pixels = self.blobs.camera[sl], self.blobs.pixel[sl]
        return tuple(pixels[cams == c] for c in range(self.n))


def _check_images(images: Sequence[CameraIntrinsics | LensIntrinsics]) -> None:
    """Refuse an image no camera has: a side above :data:`MAX_IMAGE_SIDE` or a principal point
    outside the image (``0 <= cx <= width``, ``0 <= cy <= height``)."""
    for k, i in enumerate(images):
        for side in ("width", "height"):
            if getattr(i, side) > MAX_IMAGE_SIDE:
                raise RecordingError(f"camera {k} image {side} {getattr(i, side)} px is above "
                                     f"{MAX_IMAGE_SIDE} px")
        for name, c, extent in (("cx", i.cx, i.width), ("cy", i.cy, i.height)):
            if not 0.0 <= c <= extent:
                raise RecordingError(f"camera {k} {name} {c:g} px puts the principal point "
                                     f"outside its {i.width}x{i.height} image")


def _check_in_image(det: NDArray[np.float64], detected: NDArray[np.bool_],
                    intrinsics: Sequence[CameraIntrinsics | LensIntrinsics]) -> None:
    """Refuse a pixel ``(T, n, 2)`` marked detected that lies outside its camera's image (a
    camera cannot see past its sensor; see :data:`IMAGE_MARGIN_PX`)."""
    if not intrinsics:
        return
    size = np.array([[i.width, i.height] for i in intrinsics], dtype=float)
    m = IMAGE_MARGIN_PX
    outside = detected & np.any((det < -m) | (det > size + m), axis=2)
    if outside.any():
        frame, k = (int(v) for v in np.argwhere(outside)[0])
        u, v = det[frame, k]
        w, h = intrinsics[k].width, intrinsics[k].height
        raise RecordingError(f"detections: camera {k} frame {frame} at ({u:g}, {v:g}) px is marked "
                             f"detected but lies outside its {w}x{h} image")


def _check_odometry(odometry: NDArray[np.float64], timestamps: NDArray[np.float64]) -> None:
    """Refuse increments ``(T, 3)`` no odometry reports: a row 0 that is not zero (it moves
    the robot before the first frame, and every estimator ignores it), a turn of more than a
    full turn in one frame, or a step faster than :data:`MAX_ODOMETRY_SPEED`."""
    if np.any(odometry[0] != 0.0):
        raise RecordingError(f"odometry row 0 must be zero (the increment into the first frame), "
                             f"got {odometry[0].tolist()}")
    turn = np.flatnonzero(np.abs(odometry[:, 2]) > 2.0 * math.pi)
    if turn.size:
        k = int(turn[0])
        raise RecordingError(f"odometry frame {k} turns {odometry[k, 2]:g} rad, more than a full "
                             f"turn in one frame")
    with np.errstate(over="ignore"):
        speed = np.hypot(odometry[1:, 0], odometry[1:, 1]) / np.diff(timestamps)
    fast = np.flatnonzero(speed > MAX_ODOMETRY_SPEED)
    if fast.size:
        k = int(fast[0]) + 1
        raise RecordingError(f"odometry frame {k} moves {np.hypot(*odometry[k, :2]):g} m in "
                             f"{timestamps[k] - timestamps[k - 1]:g} s, faster than "
                             f"{MAX_ODOMETRY_SPEED:g} m/s")


def _check_camera6_poses(name: str, poses: NDArray[np.float64]) -> None:
    """Refuse 6-DOF camera poses ``(n, 6)`` ``[x, y, z, roll, pitch, yaw]`` (m, rad; finite)
    that no mounted camera has: a centre not above the floor, a pitch past +-90 deg."""
    low = np.flatnonzero(poses[:, 2] <= 0)
    if low.size:
        k = int(low[0])
        raise RecordingError(f"{name}: camera {k} has z = {poses[k, 2]:g} m; a camera's height "
                             f"above the floor must be positive")
    steep = np.flatnonzero(np.abs(poses[:, 4]) > 0.5 * math.pi + PITCH_TOLERANCE_RAD)
    if steep.size:
        k = int(steep[0])
        raise RecordingError(f"{name}: camera {k} has pitch {math.degrees(poses[k, 4]):g} deg; "
                             f"pitch must lie within [-90, 90] deg (a camera pitched further is "
                             f"the one rolled and yawed by 180 deg)")


@dataclass(frozen=True)
class RangeMeasurements:
    """Ranges from the robot's antenna to beacons, each attached to the frame it was taken at.

    frame: ``(M,)`` int frame index (non-decreasing); beacon: ``(M,)`` int beacon index;
    value: ``(M,)`` measured range (m); sigma: std of the range noise (m) assumed by estimators;
    beacon_ids: the beacons' names in the source data; antenna: ``(2,)`` antenna offset in the
    robot frame (m); calibration_groups: 0 (ranges taken as exact up to noise), 1 (one unknown
    scale/offset for all beacons) or the number of beacons (one each).
    """

    frame: NDArray[np.int64]
    beacon: NDArray[np.int64]
    value: NDArray[np.float64]
    sigma: float
    beacon_ids: tuple[str, ...]
    antenna: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    calibration_groups: int = 1

    def __post_init__(self) -> None:
        for name, dt in (("frame", np.int64), ("beacon", np.int64), ("value", float)):
            object.__setattr__(self, name, _frozen(getattr(self, name), dt))
        object.__setattr__(self, "antenna", _frozen(self.antenna))
        object.__setattr__(self, "beacon_ids", tuple(str(b) for b in self.beacon_ids))
        m = self.frame.shape[0]
        for name in ("frame", "beacon", "value"):
            _check_shape(f"range {name}", getattr(self, name), (m,))
        _check_finite("range values", self.value)
        sigma = _check_number("range sigma", self.sigma)
        if not (math.isfinite(sigma) and sigma > 0):
            raise RecordingError(f"range sigma must be positive (m), got {self.sigma!r}")
        if m and self.value.min() < -NEGATIVE_RANGE_SIGMAS * sigma:
            i = int(np.argmin(self.value))
            raise RecordingError(f"range values are distances (m) and cannot be negative beyond "
                                 f"their noise: measurement {i} reads {self.value[i]:g} "
                                 f"(sigma {sigma:g})")
        if m and np.any(np.diff(self.frame) < 0):
            raise RecordingError("range measurements must be sorted by frame")
        if m and (self.beacon.min() < 0 or self.beacon.max() >= len(self.beacon_ids)):
            raise RecordingError("range beacon index out of range")
        if len(set(self.beacon_ids)) != len(self.beacon_ids):
            raise RecordingError(f"beacon_ids must be distinct, got {list(self.beacon_ids)}")
        _check_shape("range antenna", self.antenna, (2,))
        _check_finite("range antenna", self.antenna)
        if (isinstance(self.calibration_groups, bool)
                or self.calibration_groups not in (0, 1, len(self.beacon_ids))):
            raise RecordingError("calibration_groups must be 0, 1 or the number of beacons, got "
                                 f"{self.calibration_groups!r}")

    @property
    def n_beacons(self) -> int:
        return len(self.beacon_ids)

    def at_frame(self, k: int) -> slice:
        """Slice of the measurements taken at frame k."""
        return _frames_between(self.frame, k, k + 1)


@dataclass(frozen=True)
class LaserScans:
    """Planar laser scans, one per frame: ranges ``(T, B)`` m at beam angles ``(B,)`` rad in the
    robot frame; readings at max_range mean no return. mount: ``(3,)`` laser pose in the robot
    frame."""

    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    max_range: float
    mount: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles", _frozen(self.angles))
        object.__setattr__(self, "ranges", _frozen(self.ranges))
        object.__setattr__(self, "mount", _frozen(self.mount))
        _check_shape("laser angles", self.angles, (None,))
        _check_finite("laser angles", self.angles)
        _check_shape("laser ranges", self.ranges, (None, self.angles.shape[0]))
        _check_finite("laser ranges", self.ranges)
        _check_shape("laser mount", self.mount, (3,))
        _check_finite("laser mount", self.mount)
        limit = _check_number("laser max_range", self.max_range)
        if not (math.isfinite(limit) and limit > 0):
            raise RecordingError(f"laser max_range must be positive (m), got {self.max_range!r}")
        outside = (self.ranges < 0) | (self.ranges > limit)
        if outside.any():
            frame, beam = (int(v) for v in np.argwhere(outside)[0])
            raise RecordingError(f"laser ranges must lie in [0, max_range {limit:g}] m: frame "
                                 f"{frame} beam {beam} reads {self.ranges[frame, beam]:g}")


@dataclass(frozen=True)
class Prior:
    """Prior knowledge at the start: robot pose and hand-measured sensor positions.

    robot_mean ``(3,)``, robot_cov ``(3, 3)``; camera_mean ``(n, d)``, camera_cov ``(n, d, d)``
    with d = 3 for planar cameras ``[x, y, yaw]`` and d = 6 for 6-DOF ones ``[x, y, z, roll,
    pitch, yaw]`` (m, rad; the covariance over those same parameters, one block per camera);
    beacon_mean ``(m, 2)``, beacon_cov ``(m, 2, 2)``; range_calibration_mean ``(g, 2)`` and
    range_calibration_cov ``(g, 2, 2)`` for g calibration groups (scale, offset m).
    odometry_scale_std ``(2,)``: 1-sigma of the wheels' scale on translation and rotation
    (fraction; the prior mean is 1, a calibrated odometry); camera_time_offset_std (s): 1-sigma
    of each camera's clock offset (prior mean 0). An estimator that calibrates the wheels or
    the clocks takes its prior from these, and the bound the same.
    """

    robot_mean: NDArray[np.float64]
    robot_cov: NDArray[np.float64]
    camera_mean: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    camera_cov: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3, 3)))
    beacon_mean: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    beacon_cov: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2, 2)))
    range_calibration_mean: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    range_calibration_cov: NDArray[np.float64] = field(
        default_factory=lambda: np.zeros((0, 2, 2)))
    odometry_scale_std: NDArray[np.float64] = field(
        default_factory=lambda: np.array([0.05, 0.05]))
    camera_time_offset_std: float = 0.1

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "camera_time_offset_std":
                object.__setattr__(self, f.name, _frozen(getattr(self, f.name)))
        _check_shape("prior odometry_scale_std", self.odometry_scale_std, (2,))
        if not np.all(np.isfinite(self.odometry_scale_std) & (self.odometry_scale_std > 0)):
            raise RecordingError(f"prior odometry_scale_std must be positive, got "
                                 f"{self.odometry_scale_std.tolist()}")
        offset_std = np.asarray(self.camera_time_offset_std, dtype=float)
        if offset_std.shape != () or not (np.isfinite(offset_std) and offset_std > 0):
            raise RecordingError(f"prior camera_time_offset_std must be one positive number (s), "
                                 f"got {self.camera_time_offset_std!r}")
        object.__setattr__(self, "camera_time_offset_std", float(offset_std))
        _check_shape("prior robot mean", self.robot_mean, (3,))
        _check_shape("prior robot covariance", self.robot_cov, (3, 3))
        _check_finite("prior robot mean", self.robot_mean)
        _check_cov("prior robot covariance", self.robot_cov)
        cam = self.camera_mean
        if cam.ndim == 2 and cam.shape[1] not in CAMERA_DIMS:
            raise RecordingError(f"prior camera mean must have shape ?x3 (planar cameras) or ?x6 "
                                 f"(6-DOF cameras), got {'x'.join(map(str, cam.shape))}")
        cam_dim = cam.shape[1] if cam.ndim == 2 else 3
        for mean, cov, d, label in (
            (self.camera_mean, self.camera_cov, cam_dim, "camera"),
            (self.beacon_mean, self.beacon_cov, 2, "beacon"),
            (self.range_calibration_mean, self.range_calibration_cov, 2, "range calibration"),
        ):
            _check_shape(f"prior {label} mean", mean, (None, d))
            _check_shape(f"prior {label} covariance", cov, (mean.shape[0], d, d))
            _check_finite(f"prior {label} mean", mean)
            if mean.shape[0]:
                _check_cov(f"prior {label} covariance", cov)
        if cam_dim == 6:
            _check_camera6_poses("prior camera mean", cam)


@dataclass(frozen=True)
class GroundTruth:
    """True values where known: robot ``(T, 3)``, cameras ``(n, 3)`` (planar) or ``(n, 6)``
    (6-DOF, as in :class:`Prior`), beacons ``(m, 2)``, range calibration ``(g, 2)``. Any may be
    absent (None).

    Where the world was not still: camera_track ``(T, n, d)``, every camera's pose at every
    frame (a bumped camera jumps; ``cameras`` is then its last row, where the final estimate
    should be); camera_time_offset ``(n,)`` s, each camera's clock minus the odometry's (a
    detection filed under frame k by its camera's stamp shows the robot as it was at odometry
    time ``timestamps[k] - offset``); odometry_scale ``(2,)``, measured over true odometry
    translation and rotation (1, 1 for exact wheels); robot_seen ``(T, n)`` bool, which camera
    frames imaged the robot itself, where that differs from what was detected (people in view:
    a camera may detect a person while the robot is hidden or out of its view).
    """

    robot: NDArray[np.float64] | None = None
    cameras: NDArray[np.float64] | None = None
    beacons: NDArray[np.float64] | None = None
    range_calibration: NDArray[np.float64] | None = None
    camera_track: NDArray[np.float64] | None = None
    camera_time_offset: NDArray[np.float64] | None = None
    odometry_scale: NDArray[np.float64] | None = None
    robot_seen: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        if self.robot_seen is not None:
            object.__setattr__(self, "robot_seen", _frozen(self.robot_seen, bool))
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and f.name != "robot_seen":
                arr = _frozen(v)
                _check_finite(f"ground-truth {f.name}", arr)
                object.__setattr__(self, f.name, arr)
        if self.cameras is not None and self.cameras.ndim == 2 and self.cameras.shape[1] == 6:
            _check_camera6_poses("ground-truth cameras", self.cameras)


@dataclass(frozen=True)
class Recording:
    """One run of the robot through an instrumented space. See the module docstring.

    timestamps: ``(T,)`` s, strictly increasing; odometry: ``(T, 3)`` increments in the robot
    frame (m, m, rad), row 0 zero; odometry_noise: the noise model estimators should assume;
    occupancy: the map of the environment (for map-based localization), if known.
    """

    name: str
    timestamps: NDArray[np.float64]
    odometry: NDArray[np.float64]
    odometry_noise: OdometryNoise
    prior: Prior
    cameras: CameraRig | None = None
    ranges: RangeMeasurements | None = None
    laser: LaserScans | None = None
    ground_truth: GroundTruth | None = None
    metadata: tuple[tuple[str, str], ...] = ()
    occupancy: OccupancyGrid | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "timestamps", _frozen(self.timestamps))
        object.__setattr__(self, "odometry", _frozen(self.odometry))
        object.__setattr__(self, "metadata", tuple((str(k), str(v)) for k, v in self.metadata))
        if not isinstance(self.name, str):
            raise RecordingError(f"recording name must be a string, got {self.name!r}")
        if not isinstance(self.odometry_noise, OdometryNoise):
            raise RecordingError("odometry_noise must be an OdometryNoise, got "
                                 f"{type(self.odometry_noise).__name__}")
        t = self.timestamps
        _check_shape("timestamps", t, (None,))
        n_frames = t.shape[0]
        if n_frames < 2:
            raise RecordingError("a recording needs at least two frames")
        _check_finite("timestamps", t)
        if np.any(np.diff(t) <= 0):
            raise RecordingError("timestamps must be strictly increasing")
        _check_shape("odometry", self.odometry, (n_frames, 3))
        _check_finite("odometry", self.odometry)
        _check_odometry(self.odometry, t)
        n_cam = self.cameras.n if self.cameras is not None else 0
        cam_dim = self.camera_dim
        if self.cameras is not None and self.cameras.detections.shape[0] != n_frames:
            raise RecordingError("detections must have one row per frame")
        if self.prior.camera_mean.shape[0] != n_cam:
            raise RecordingError(f"prior has {self.prior.camera_mean.shape[0]} cameras, rig {n_cam}")
        if self.prior.camera_mean.shape[1] != cam_dim:
            raise RecordingError(f"prior camera mean has {self.prior.camera_mean.shape[1]} "
                                 f"parameters per camera, the rig's cameras {cam_dim} (planar: "
                                 f"x, y, yaw; 6-DOF: x, y, z, roll, pitch, yaw)")
        n_b = self.ranges.n_beacons if self.ranges is not None else 0
        if self.prior.beacon_mean.shape[0] != n_b:
            raise RecordingError(f"prior has {self.prior.beacon_mean.shape[0]} beacons, data {n_b}")
        groups = self.ranges.calibration_groups if self.ranges is not None else 0
        if self.prior.range_calibration_mean.shape[0] != groups:
            raise RecordingError("prior range calibration does not match calibration_groups")
        if self.ranges is not None and self.ranges.frame.size and (
            self.ranges.frame.min() < 0 or self.ranges.frame.max() >= n_frames
        ):
            raise RecordingError("range frame index out of range")
        if self.laser is not None and self.laser.ranges.shape[0] != n_frames:
            raise RecordingError("laser scans must have one row per frame")
        gt = self.ground_truth
        if gt is not None:
            if gt.robot is not None:
                _check_shape("ground-truth robot", gt.robot, (n_frames, 3))
            if gt.cameras is not None:
                _check_shape("ground-truth cameras", gt.cameras, (n_cam, cam_dim))
            if gt.beacons is not None:
                _check_shape("ground-truth beacons", gt.beacons, (n_b, 2))
            if gt.range_calibration is not None:
                _check_shape("ground-truth range_calibration", gt.range_calibration, (groups, 2))
            if gt.camera_track is not None:
                _check_shape("ground-truth camera_track", gt.camera_track,
                             (n_frames, n_cam, cam_dim))
                if gt.cameras is None or not np.array_equal(gt.cameras, gt.camera_track[-1]):
                    raise RecordingError("ground-truth cameras must equal the last row of "
                                         "camera_track (the poses the final estimate should "
                                         "reach)")
            if gt.camera_time_offset is not None:
                _check_shape("ground-truth camera_time_offset", gt.camera_time_offset, (n_cam,))
            if gt.robot_seen is not None:
                _check_shape("ground-truth robot_seen", gt.robot_seen, (n_frames, n_cam))
            if gt.odometry_scale is not None:
                _check_shape("ground-truth odometry_scale", gt.odometry_scale, (2,))
                if np.any(gt.odometry_scale <= 0):
                    raise RecordingError(f"ground-truth odometry_scale must be positive, got "
                                         f"{gt.odometry_scale.tolist()}")

    # -- convenience -------------------------------------------------------------------------

    @property
    def n_frames(self) -> int:
        return int(self.timestamps.shape[0])

    @property
    def n_cameras(self) -> int:
        return self.cameras.n if self.cameras is not None else 0

    @property
    def camera_dim(self) -> int:
        """Parameters per camera: 3 (planar ``[x, y, yaw]``, also without cameras) or 6
        (``[x, y, z, roll, pitch, yaw]``)."""
        return self.cameras.camera_dim if self.cameras is not None else 3

    @property
    def n_beacons(self) -> int:
        return self.ranges.n_beacons if self.ranges is not None else 0

    @property
    def layout(self) -> StateLayout:
        """The joint SLAC state this recording calls for."""
        groups = self.ranges.calibration_groups if self.ranges is not None else 0
        return StateLayout(self.n_cameras, self.n_beacons, groups, camera_dim=self.camera_dim)

    def window(self, start: int, stop: int) -> Recording:
        """Frames ``start..stop-1`` as a new recording.

        For start > 0 the robot prior mean moves to the true pose at ``start`` when ground
        truth exists (the covariance is kept), as if the window were a recording of its own.
        """
        if not 0 <= start < stop <= self.n_frames or stop - start < 2:
            raise RecordingError(f"bad window {start}:{stop} of {self.n_frames} frames")
        sl = slice(start, stop)
        odo = np.array(self.odometry[sl])
        odo[0] = 0.0
        cams = None
        if self.cameras is not None:
            blobs = self.cameras.blobs
            cams = replace(self.cameras, detections=self.cameras.detections[sl],
                           detected=self.cameras.detected[sl],
                           blobs=None if blobs is None else blobs.window(start, stop))
        ranges = None
        if self.ranges is not None:
            rs = _frames_between(self.ranges.frame, start, stop)
            ranges = replace(self.ranges, frame=self.ranges.frame[rs] - start,
                             beacon=self.ranges.beacon[rs], value=self.ranges.value[rs])
        laser = None if self.laser is None else replace(self.laser, ranges=self.laser.ranges[sl])
        gt = self.ground_truth
        prior = self.prior
        if gt is not None and gt.camera_track is not None:
            # The window ends where its cameras are.
            gt = replace(gt, camera_track=gt.camera_track[sl], cameras=gt.camera_track[stop - 1])
        if gt is not None and gt.robot_seen is not None:
            gt = replace(gt, robot_seen=gt.robot_seen[sl])
        if gt is not None and gt.robot is not None:
            robot_truth = gt.robot[sl]
            gt = replace(gt, robot=robot_truth)
            if start > 0:
                prior = replace(prior, robot_mean=robot_truth[0])
        return replace(self, timestamps=self.timestamps[sl], odometry=odo, cameras=cams,
                       ranges=ranges, laser=laser, ground_truth=gt, prior=prior)


# ----------------------------------------------------------------------------------------------
# Save / load: a directory with arrays.npz and recording.json
# ----------------------------------------------------------------------------------------------


def _json_fields(obj: Any) -> dict[str, Any]:
    """A frozen dataclass's fields as JSON values (numpy scalars as Python ones)."""
    return {f.name: v.item() if isinstance(v := getattr(obj, f.name), np.generic) else v
            for f in fields(obj)}


def _is_recording_folder(folder: Path) -> bool:
    try:
        meta = json.loads((folder / RECORDING_MARKER).read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return False
    return isinstance(meta, dict) and isinstance(meta.get("format_version"), int)


#: The file that marks a folder as a recording (its ``format_version`` says so).
RECORDING_MARKER = "recording.json"
#: Every name a recording folder holds (``arrays.tmp.npz``: an older save's temporary).
RECORDING_FILES = frozenset({RECORDING_MARKER, "arrays.npz", "arrays.tmp.npz"})
#: A recording folder: :func:`save_recording` replaces an empty folder or an earlier recording
#: holding nothing else, never another folder (:mod:`slacbench.core.output`).
RECORDING_FOLDER = FolderKind("recording", f"slacbench {RECORDING_MARKER}", _is_recording_folder,
                              RECORDING_FILES.__contains__)


def check_recording_folder(directory: str | Path,
                           inputs: Iterable[str | Path | None] = ()) -> Path:
    """``directory`` as an absolute path when :func:`save_recording` may write it (absent,
    empty or an earlier recording, and apart from ``inputs``); else :class:`OutputError`.
    Commands call it before the work that makes the recording."""
    out = check_folder(directory, RECORDING_FOLDER)
    check_apart(directory, inputs)
    return out


def save_recording(rec: Recording, directory: str | Path, *,
                   inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write ``recording.json`` (scalars, names, intrinsics) and ``arrays.npz`` into directory.

    Format version 1 for planar recordings; version 2 (:data:`FORMAT_VERSION_6DOF`) for 6-DOF
    cameras, which adds ``camera_dof`` (6), ``point_height`` (m) and lenses in ``cameras``
    (the fields of :class:`~slacbench.core.models.LensIntrinsics`) and has no camera heights.

    The folder is written whole (:func:`slacbench.core.output.staged_folder`): a fresh hidden
    folder beside it is swapped in, replacing only an absent or empty folder or an earlier
    recording (:data:`RECORDING_FOLDER`); any other folder, or one that is, holds or lies in
    one of ``inputs``, is an :class:`~slacbench.core.output.OutputError` and left untouched. A
    failed write (a full disk) is an :class:`OSError` naming the file and leaves the earlier
    recording, or nothing.
    """
    arrays: dict[str, NDArray[Any]] = {
        "timestamps": rec.timestamps, "odometry": rec.odometry,
    }
    six_dof = rec.camera_dim == 6
    meta: dict[str, Any] = {
        "format_version": FORMAT_VERSION_6DOF if six_dof else FORMAT_VERSION,
        "name": rec.name,
        "odometry_noise": _json_fields(rec.odometry_noise),
        "metadata": dict(rec.metadata),
    }
    for f in fields(rec.prior):
        arrays[f"prior.{f.name}"] = getattr(rec.prior, f.name)
    if rec.cameras is not None and six_dof:
        meta["camera_dof"] = 6
        meta["point_height"] = rec.cameras.point_height
        meta["cameras"] = [_json_fields(lens) for lens in rec.cameras.lenses]
    elif rec.cameras is not None:
        meta["cameras"] = [_json_fields(intr) for intr in rec.cameras.intrinsics]
        arrays["cameras.heights"] = rec.cameras.heights
    if rec.cameras is not None:
        arrays["cameras.pixel_cov"] = rec.cameras.pixel_cov
        arrays["cameras.detections"] = rec.cameras.detections
        arrays["cameras.detected"] = rec.cameras.detected
        if rec.cameras.blobs is not None:
            b = rec.cameras.blobs
            arrays.update({"cameras.blobs.frame": b.frame, "cameras.blobs.camera": b.camera,
                           "cameras.blobs.pixel": b.pixel, "cameras.blobs.area": b.area})
    if rec.ranges is not None:
        r = rec.ranges
        meta["ranges"] = {"sigma": r.sigma, "beacon_ids": list(r.beacon_ids),
                          "calibration_groups": r.calibration_groups}
        arrays.update({"ranges.frame": r.frame, "ranges.beacon": r.beacon,
                       "ranges.value": r.value, "ranges.antenna": r.antenna})
    if rec.laser is not None:
        meta["laser"] = {"max_range": rec.laser.max_range}
        arrays.update({"laser.angles": rec.laser.angles, "laser.ranges": rec.laser.ranges,
                       "laser.mount": rec.laser.mount})
    if rec.occupancy is not None:
        meta["occupancy"] = {"resolution": rec.occupancy.resolution,
                             "origin": [float(v) for v in rec.occupancy.origin]}
        arrays["occupancy.cells"] = rec.occupancy.cells
    if rec.ground_truth is not None:
        for f in fields(rec.ground_truth):
            v = getattr(rec.ground_truth, f.name)
            if v is not None:
                arrays[f"truth.{f.name}"] = v
    text = json.dumps(meta, indent=2) + "\n"
    with staged_folder(directory, RECORDING_FOLDER, inputs) as tmp:
        write_file(tmp / "arrays.npz", lambda path: _savez(path, arrays))
        write_text(tmp / RECORDING_MARKER, text)
    return Path(directory)


def _savez(path: Path, arrays: dict[str, NDArray[Any]]) -> None:
    with open(path, "wb") as fh:  # a file object: numpy appends no ".npz" to the name
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]


#: dtype kinds each stored array may have (numpy's ``dtype.kind``); any other array is real.
_ARRAY_KINDS = {"cameras.detected": "b", "ranges.frame": "iu", "ranges.beacon": "iu",
                "occupancy.cells": "iu", "cameras.blobs.frame": "iu",
                "cameras.blobs.camera": "iu", "truth.robot_seen": "b"}
_REAL_KINDS = "fiu"


class _Stored:
    """The parsed ``recording.json`` and ``arrays.npz`` of one directory, read with one-line
    errors that name the key and what was wrong with it."""

    def __init__(self, directory: Path, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]):
        self.where = directory
        self.meta = meta
        self.arrays = arrays
        self.read: set[str] = set()

    def array(self, key: str) -> NDArray[Any]:
        if key not in self.arrays:
            raise RecordingError(f"{self.where}/arrays.npz lacks the array {key!r}")
        self.read.add(key)
        arr = self.arrays[key]
        kinds = _ARRAY_KINDS.get(key, _REAL_KINDS)
        if arr.dtype.kind not in kinds:
            want = {"b": "boolean", "iu": "integer"}.get(kinds, "real numbers")
            raise RecordingError(f"{self.where}/arrays.npz: {key!r} must hold {want}, "
                                 f"got dtype {arr.dtype}")
        return arr

    def value(self, table: dict[str, Any], key: str, where: str) -> Any:
        if key not in table:
            raise RecordingError(f"{self.where}/recording.json lacks {where}{key!r}")
        return table[key]

    def table(self, table: dict[str, Any], key: str, where: str = "") -> dict[str, Any]:
        v = self.value(table, key, where)
        if not isinstance(v, dict):
            raise RecordingError(f"{self.where}/recording.json: {where}{key!r} must be an object, "
                                 f"got {type(v).__name__}")
        return v

    def number(self, table: dict[str, Any], key: str, where: str = "") -> float:
        v = self.value(table, key, where)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise RecordingError(f"{self.where}/recording.json: {where}{key!r} must be a number, "
                                 f"got {v!r}")
        return float(v)

    def integer(self, table: dict[str, Any], key: str, where: str = "") -> int:
        v = self.value(table, key, where)
        if isinstance(v, bool) or not isinstance(v, int):
            raise RecordingError(f"{self.where}/recording.json: {where}{key!r} must be an integer, "
                                 f"got {v!r}")
        return v

    def known_keys(self, table: dict[str, Any], keys: Iterable[str], where: str) -> None:
        """Refuse a key of the JSON object ``table`` that is none of ``keys``."""
        unknown = sorted(set(table) - set(keys))
        if unknown:
            raise RecordingError(f"{self.where}/recording.json: unknown key(s) in {where}: "
                                 f"{', '.join(map(repr, unknown))}")

    def check_all_read(self) -> None:
        """Refuse an array no field of the recording read (one of a section the JSON lacks,
        or of no section at all): it would be dropped without a word."""
        unread = sorted(set(self.arrays) - self.read)
        if unread:
            raise RecordingError(f"{self.where}/arrays.npz: array(s) {', '.join(map(repr, unread))} "
                                 f"belong to no field of the recording")

    def strings(self, table: dict[str, Any], key: str, where: str = "") -> list[str]:
        v = self.value(table, key, where)
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            raise RecordingError(f"{self.where}/recording.json: {where}{key!r} must be a list of "
                                 f"strings, got {v!r}")
        return v

    def dataclass_fields(self, cls: Any, table: Any, where: str) -> dict[str, Any]:
        """Keyword arguments of the frozen dataclass ``cls`` (numeric fields and ``kind``) from
        the JSON object ``table``: every field present, no other key."""
        if not isinstance(table, dict):
            raise RecordingError(f"{self.where}/recording.json: {where} must be an object, got "
                                 f"{type(table).__name__}")
        names = {f.name: str(f.type) for f in fields(cls)}
        self.known_keys(table, names, where)
        kw: dict[str, Any] = {}
        for name, kind in names.items():
            if kind == "int":
                kw[name] = self.integer(table, name, f"{where}.")
            elif kind == "float":
                kw[name] = self.number(table, name, f"{where}.")
            else:
                kw[name] = self.value(table, name, f"{where}.")
        return kw


def _read_stored(d: Path) -> _Stored:
    meta_path, arr_path = d / "recording.json", d / "arrays.npz"
    if not meta_path.is_file() or not arr_path.is_file():
        raise RecordingError(f"{d} is not a recording directory (needs recording.json, arrays.npz)")
    try:
        meta = json.loads(meta_path.read_text())
        loaded = np.load(arr_path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise RecordingError(f"cannot read recording {d}: arrays.npz is not an npz archive")
        with loaded as npz:
            arrays = {k: npz[k] for k in npz.files}
    except RecordingError:
        raise
    except (OSError, ValueError, EOFError, RecursionError, zipfile.BadZipFile,
            zlib.error) as exc:
        raise RecordingError(f"cannot read recording {d}: {type(exc).__name__}: {exc}") from None
    if not isinstance(meta, dict):
        raise RecordingError(f"{d}/recording.json must hold a JSON object, got "
                             f"{type(meta).__name__}")
    return _Stored(d, meta, arrays)


#: The keys of ``recording.json`` by format version: any other is refused, not ignored.
_RECORDING_KEYS = {
    FORMAT_VERSION: ("format_version", "name", "odometry_noise", "metadata", "cameras", "ranges",
                     "laser", "occupancy"),
    FORMAT_VERSION_6DOF: ("format_version", "name", "odometry_noise", "metadata", "cameras",
                          "camera_dof", "point_height", "ranges", "laser", "occupancy"),
}

#: Prior fields a recording may lack (written before they existed): their defaults apply.
_LATER_PRIOR_FIELDS = ("odometry_scale_std", "camera_time_offset_std")


def load_recording(directory: str | Path) -> Recording:
    """Read a recording written by :func:`save_recording`; malformed input -> RecordingError."""
    d = Path(directory)
    s = _read_stored(d)
    meta = s.meta
    version = meta.get("format_version")
    if type(version) is not int or version not in (FORMAT_VERSION, FORMAT_VERSION_6DOF):
        raise RecordingError(f"unsupported recording format {version!r}")
    try:
        noise_kw = s.dataclass_fields(OdometryNoise, s.table(meta, "odometry_noise"),
                                      "odometry_noise")
        alphas = noise_kw["alphas"]
        if (not isinstance(alphas, list) or len(alphas) != 4
                or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in alphas)):
            raise RecordingError(f"{d}/recording.json: odometry_noise.alphas must be four numbers, "
                                 f"got {alphas!r}")
        noise_kw["alphas"] = tuple(float(a) for a in alphas)
        # Recordings written before the wheel and clock priors existed keep their defaults.
        prior_arrays: dict[str, Any] = {
            f.name: s.array(f"prior.{f.name}") for f in fields(Prior)
            if f.name not in _LATER_PRIOR_FIELDS or f"prior.{f.name}" in s.arrays}
        prior = Prior(**prior_arrays)
        cams = None
        if "cameras" in meta:
            if not isinstance(meta["cameras"], list):
                raise RecordingError(f"{d}/recording.json: 'cameras' must be a list, got "
                                     f"{type(meta['cameras']).__name__}")
            cams = _load_rig(s, camera_dof=3 if version == FORMAT_VERSION
                             else s.integer(meta, "camera_dof"))
        ranges = None
        if "ranges" in meta:
            rm = s.table(meta, "ranges")
            s.known_keys(rm, ("sigma", "beacon_ids", "calibration_groups"), "ranges")
            ranges = RangeMeasurements(
                frame=s.array("ranges.frame"), beacon=s.array("ranges.beacon"),
                value=s.array("ranges.value"), sigma=s.number(rm, "sigma", "ranges."),
                beacon_ids=tuple(s.strings(rm, "beacon_ids", "ranges.")),
                antenna=s.array("ranges.antenna"),
                calibration_groups=s.integer(rm, "calibration_groups", "ranges."))
        laser = None
        if "laser" in meta:
            s.known_keys(s.table(meta, "laser"), ("max_range",), "laser")
            laser = LaserScans(angles=s.array("laser.angles"), ranges=s.array("laser.ranges"),
                               max_range=s.number(s.table(meta, "laser"), "max_range", "laser."),
                               mount=s.array("laser.mount"))
        occupancy = None
        if "occupancy" in meta:
            om = s.table(meta, "occupancy")
            s.known_keys(om, ("resolution", "origin"), "occupancy")
            origin = s.value(om, "origin", "occupancy.")
            if (not isinstance(origin, list)
                    or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)):
                raise RecordingError(f"{d}/recording.json: occupancy.origin must be a list of "
                                     f"numbers, got {origin!r}")
            occupancy = OccupancyGrid(cells=s.array("occupancy.cells"),
                                      resolution=s.number(om, "resolution", "occupancy."),
                                      origin=np.array(origin, dtype=float))
        truth_keys = [f.name for f in fields(GroundTruth) if f"truth.{f.name}" in s.arrays]
        gt = (GroundTruth(**{k: s.array(f"truth.{k}") for k in truth_keys})
              if truth_keys else None)
        metadata = meta.get("metadata", {})
        if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
            raise RecordingError(f"{d}/recording.json: 'metadata' must be an object of strings, "
                                 f"got {metadata!r}")
        name = s.value(meta, "name", "")
        if not isinstance(name, str):
            raise RecordingError(f"{d}/recording.json: 'name' must be a string, got {name!r}")
        rec = Recording(
            name=name, timestamps=s.array("timestamps"), odometry=s.array("odometry"),
            odometry_noise=OdometryNoise(**noise_kw), prior=prior, cameras=cams, ranges=ranges,
            laser=laser, ground_truth=gt, metadata=tuple(metadata.items()), occupancy=occupancy)
        s.known_keys(meta, _RECORDING_KEYS[version], "the top level")
        s.check_all_read()
        return rec
    except RecordingError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        # The model's own InputErrors (intrinsics, odometry noise, map) are ValueErrors.
        raise RecordingError(f"malformed recording {d}: {exc}") from None


def _load_rig(s: _Stored, camera_dof: int) -> CameraRig:
    """The camera rig of a stored recording whose ``cameras`` is a list: planar cameras'
    intrinsics and heights, or (``camera_dof`` 6) lenses and the detected point's height."""
    tables = s.meta["cameras"]
    pixel_cov, detections = s.array("cameras.pixel_cov"), s.array("cameras.detections")
    detected = s.array("cameras.detected")
    blobs = None
    if "cameras.blobs.frame" in s.arrays:
        blobs = BlobDetections(**{k: s.array(f"cameras.blobs.{k}")
                                  for k in ("frame", "camera", "pixel", "area")})
    if camera_dof == 3:
        return CameraRig(
            intrinsics=tuple(CameraIntrinsics(**s.dataclass_fields(
                CameraIntrinsics, c, f"cameras[{k}]")) for k, c in enumerate(tables)),
            heights=s.array("cameras.heights"), pixel_cov=pixel_cov, detections=detections,
            detected=detected, blobs=blobs)
    if camera_dof == 6:
        return CameraRig(
            camera_dim=6, point_height=s.number(s.meta, "point_height"),
            lenses=tuple(LensIntrinsics(**s.dataclass_fields(LensIntrinsics, c, f"cameras[{k}]"))
                         for k, c in enumerate(tables)),
            pixel_cov=pixel_cov, detections=detections, detected=detected, blobs=blobs)
    raise RecordingError(f"{s.where}/recording.json: 'camera_dof' must be 3 or 6, got "
                         f"{camera_dof!r}")


# ----------------------------------------------------------------------------------------------
# TUM trajectory export
# ----------------------------------------------------------------------------------------------


def write_tum(path: str | Path, timestamps: NDArray[Any], poses: NDArray[Any]) -> None:
    """Write planar poses ``(T, 3)`` as TUM lines ``timestamp tx ty tz qx qy qz qw`` (z = 0)."""
    t = np.asarray(timestamps, dtype=float)
    p = np.asarray(poses, dtype=float)
    half = 0.5 * p[:, 2]
    rows = np.column_stack([t, p[:, 0], p[:, 1], np.zeros_like(t), np.zeros_like(t),
                            np.zeros_like(t), np.sin(half), np.cos(half)])
    np.savetxt(path, rows, fmt="%.9f")


def read_tum(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Read a TUM file back into timestamps ``(T,)`` and planar poses ``(T, 3)``."""
    try:
        rows = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as exc:
        raise RecordingError(f"cannot read TUM file {path}: {exc}") from None
    if rows.shape[1] != 8:
        raise RecordingError(f"TUM file {path} must have 8 columns, has {rows.shape[1]}")
    qz, qw = rows[:, 6], rows[:, 7]
    yaw = 2.0 * np.arctan2(qz, qw)
    poses = np.column_stack([rows[:, 1], rows[:, 2], (yaw + np.pi) % (2 * np.pi) - np.pi])
    return rows[:, 0], poses
