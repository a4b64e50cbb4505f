"""Centroid bias of image-derived detections against the ideal projection, and its correction.

The centroid of a silhouette is not the projection of the robot's reference point:
:func:`centroid_residuals` measures the difference against the ideal (noise-free) projection
(the planar model's or, for 6-DOF cameras, :func:`~slacbench.core.models.project6` through
the lens); :class:`CentroidBiasModel` fits the correction the data supports (see its
docstring), and :class:`SilhouetteCorrection` removes the geometric bias of 6-DOF cameras
that see the robot from above, computed from the robot's body.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import (
    MIN_DEPTH,
    LensIntrinsics,
    backproject6,
    camera6_rotations,
    project,
    project6,
    project6_jacobians,
)
from slacbench.core.recording import CameraRig, Recording
from slacbench.datasets.detector import DetectionError, DetectionTrack


@dataclass(frozen=True)
class CentroidResiduals:
    """Image-derived minus ideal (noise-free) projection, one row per detection.

    camera ``(M,)`` int, frame ``(M,)`` int, depth ``(M,)`` m (true, along the optical axis),
    residual ``(M, 2)`` px (du, dv), measured ``(M, 2)`` px, ideal ``(M, 2)`` px.
    """

    camera: NDArray[np.int64]
    frame: NDArray[np.int64]
    depth: NDArray[np.float64]
    residual: NDArray[np.float64]
    measured: NDArray[np.float64]
    ideal: NDArray[np.float64]


def centroid_residuals(recording: Recording, track: DetectionTrack,
                       margin: float = 20.0) -> CentroidResiduals:
    """Compare detections with the ideal projection of the true robot point.

    Only frames where the ideal point is inside the image by ``margin`` px count (at the edge
    the silhouette is cut and the centroid moves inward by construction).
    """
    if recording.cameras is None or recording.ground_truth is None or (
            recording.ground_truth.robot is None or recording.ground_truth.cameras is None):
        raise DetectionError("residuals need a recording with cameras and ground truth")
    rig, gt = recording.cameras, recording.ground_truth
    assert gt.robot is not None and gt.cameras is not None
    if rig.camera_dim == 6:
        assert rig.point_height is not None
        px6, depth6, _ = project6(gt.robot, gt.cameras, rig.lenses, rig.point_height)
    rows: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64],
                     NDArray[np.float64], NDArray[np.float64]]] = []
    for k in range(rig.n):
        if rig.camera_dim == 6:
            px, depth = px6[:, k], depth6[:, k]
            width, height = rig.lenses[k].width, rig.lenses[k].height
        else:
            intr = rig.intrinsics[k]
            px, depth, _ = project(gt.robot, gt.cameras[k], intr, rig.heights[k])
            width, height = intr.width, intr.height
        inside = ((depth > 0.3) & (px[:, 0] >= margin) & (px[:, 0] < width - margin)
                  & (px[:, 1] >= margin) & (px[:, 1] < height - margin))
        ok = inside & track.detected[:, k]
        idx = np.flatnonzero(ok)
        rows.append((np.full(idx.size, k, dtype=np.int64), idx.astype(np.int64), depth[idx],
                     track.pixels[idx, k], px[idx]))
    cam = np.concatenate([r[0] for r in rows])
    frm = np.concatenate([r[1] for r in rows])
    dep = np.concatenate([r[2] for r in rows])
    meas = np.concatenate([r[3] for r in rows]).reshape(-1, 2)
    ideal = np.concatenate([r[4] for r in rows]).reshape(-1, 2)
    return CentroidResiduals(camera=cam, frame=frm, depth=dep, residual=meas - ideal,
                             measured=meas, ideal=ideal)


BiasKind = Literal["height", "depth"]


@dataclass(frozen=True)
class CentroidBiasModel:
    """A correction of image-derived centroids, fitted on simulated runs with ground truth.

    The silhouette centroid lies below the projection of the robot's reference point (the
    nearer, lower part of the body covers more pixels), by an amount that grows as the robot
    comes closer. Two corrections, per camera k:

    - ``kind="height"``: an effective height offset ``delta_k`` (m): the centroid behaves like
      the projection of a point ``delta_k`` lower, i.e. ``v - cy = f (h_k + delta_k) / Z``.
      Applied by adding ``delta_k`` to the rig's camera heights; detections stay as measured.
      ``coefficients[k] = (delta_k,)``.
    - ``kind="depth"``: a row bias polynomial in the inverse depth the measured row implies,
      ``s = (v - cy) / (f h_k)`` (1/m): ``dv = c0 + c1 s + c2 s^2`` (px), subtracted from v.
      ``coefficients[k] = (c0, c1, c2)``. Planar cameras only (it reads the planar model's
      rows).

    6-DOF cameras see the robot from any angle, a ceiling camera from above (its top disc and
    the side facing it). The silhouette is symmetric about the plane through the camera and
    the robot's axis, so to first order its centroid is the image of a point on that axis:
    ``kind="height"`` is the offset of that point, ``delta`` m below the rig's detected point
    (fitted on ``project6``'s derivative in the point's height). A 6-DOF rig has one detected
    point, so the model is one offset shared by all cameras (``pooled``), applied by lowering
    the rig's ``point_height`` by ``delta``.
    """

    kind: BiasKind
    coefficients: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        if self.kind not in ("height", "depth"):
            raise DetectionError(f"bias model kind must be 'height' or 'depth', not {self.kind!r}")
        width = 1 if self.kind == "height" else 3
        coeffs = tuple(tuple(float(c) for c in row) for row in self.coefficients)
        if any(len(row) != width or not all(math.isfinite(c) for c in row) for row in coeffs):
            raise DetectionError(f"a {self.kind!r} bias model needs {width} finite coefficient(s) "
                                 "per camera")
        object.__setattr__(self, "coefficients", coeffs)

    @classmethod
    def fit(cls, runs: Iterable[tuple[Recording, CentroidResiduals]], kind: BiasKind,
            pooled: bool = False) -> CentroidBiasModel:
        """Least-squares fit over one or more (recording, residuals) pairs of one camera rig.

        pooled: one set of coefficients fitted on all cameras together and shared by them (the
        bias is a property of the robot's body and the camera's height, not of the camera's
        index; per-camera fits also learn the particular drive each camera saw).
        """
        pairs = list(runs)
        if not pairs:
            raise DetectionError("fitting a bias model needs at least one run")
        rig = pairs[0][0].cameras
        if rig is None:
            raise DetectionError("the recording has no cameras")
        if rig.camera_dim == 6:
            return cls._fit6(pairs, kind, pooled)
        groups = [list(range(rig.n))] if pooled else [[k] for k in range(rig.n)]
        coeffs: list[tuple[float, ...]] = [()] * rig.n
        for group in groups:
            dv_parts, g_parts, s_parts = [], [], []
            for k in group:
                f, cy, h = rig.intrinsics[k].f, rig.intrinsics[k].cy, float(rig.heights[k])
                for _, res in pairs:
                    sel = res.camera == k
                    dv_parts.append(res.residual[sel, 1])
                    g_parts.append(f / res.depth[sel])
                    s_parts.append((res.measured[sel, 1] - cy) / (f * h))
            dv = np.concatenate(dv_parts)
            if dv.size < 3:
                raise DetectionError(f"camera(s) {group} have too few detections to fit a bias model")
            if kind == "height":
                g = np.concatenate(g_parts)
                row: tuple[float, ...] = (float(g @ dv / (g @ g)),)
            else:
                s = np.concatenate(s_parts)
                design = np.column_stack([np.ones_like(s), s, s**2])
                sol = np.linalg.lstsq(design, dv, rcond=None)[0]
                row = (float(sol[0]), float(sol[1]), float(sol[2]))
            for k in group:
                coeffs[k] = row
        return cls(kind=kind, coefficients=tuple(coeffs))

    @classmethod
    def _fit6(cls, pairs: list[tuple[Recording, CentroidResiduals]], kind: BiasKind,
              pooled: bool) -> CentroidBiasModel:
        """The pooled point-height offset of 6-DOF cameras (see the class docstring)."""
        if kind != "height":
            raise DetectionError("the depth bias model reads the planar camera model's rows; "
                                 "6-DOF cameras take kind='height'")
        if not pooled:
            raise DetectionError("a 6-DOF rig has one detected point height: fit its height "
                                 "bias model pooled")
        numerator = denominator = 0.0
        count = 0
        for recording, res in pairs:
            g = point_height_gradient(recording, res)
            numerator += float(np.sum(g * res.residual))
            denominator += float(np.sum(g * g))
            count += res.camera.size
        if count < 3 or denominator <= 0:
            raise DetectionError("the cameras have too few detections to fit a bias model")
        # Lowering the point by delta moves its image by -g delta: measured = ideal - g delta.
        delta = -numerator / denominator
        rig = pairs[0][0].cameras
        assert rig is not None
        return cls(kind=kind, coefficients=((delta,),) * rig.n)

    def apply(self, recording: Recording) -> Recording:
        """The recording with corrected camera heights (``height``) or detections (``depth``)."""
        rig = recording.cameras
        if rig is None:
            raise DetectionError("the recording has no cameras")
        if rig.n != len(self.coefficients):
            raise DetectionError(f"bias model has {len(self.coefficients)} cameras, recording {rig.n}")
        if rig.camera_dim == 6:
            return replace(recording, cameras=self._apply6(rig))
        if self.kind == "height":
            heights = np.asarray(rig.heights) + np.array([c[0] for c in self.coefficients])
            return replace(recording, cameras=replace(rig, heights=heights))
        det = np.array(rig.detections)
        for k, (c0, c1, c2) in enumerate(self.coefficients):
            f, cy = rig.intrinsics[k].f, rig.intrinsics[k].cy
            s = (det[:, k, 1] - cy) / (f * float(rig.heights[k]))
            det[:, k, 1] -= c0 + c1 * s + c2 * s**2
        return replace(recording, cameras=replace(rig, detections=det))

    def _apply6(self, rig: CameraRig) -> CameraRig:
        offsets = {c[0] for c in self.coefficients}
        if self.kind != "height" or len(offsets) != 1:
            raise DetectionError("a 6-DOF rig has one detected point height: its bias model is "
                                 "one height offset shared by every camera")
        assert rig.point_height is not None
        lowered = rig.point_height - offsets.pop()
        if lowered < 0:
            raise DetectionError(f"the height offset lowers the detected point below the floor "
                                 f"({lowered:g} m)")
        return replace(rig, point_height=lowered)


def point_height_gradient(recording: Recording, residuals: CentroidResiduals) -> NDArray[np.float64]:
    """``d pixel / d point_height`` ``(M, 2)`` px/m at each residual's true robot pose and camera
    (6-DOF recordings). Raising the point by dz images it as lowering the camera by dz: the
    camera's tangent translation ``v = R^T (0, 0, -dz)``, through ``project6_jacobians``."""
    rig, gt = recording.cameras, recording.ground_truth
    assert rig is not None and rig.point_height is not None
    assert gt is not None and gt.robot is not None and gt.cameras is not None
    out = np.zeros((residuals.camera.size, 2))
    for k in np.unique(residuals.camera):
        sel = residuals.camera == k
        _, j_camera = project6_jacobians(gt.robot[residuals.frame[sel]], gt.cameras[k],
                                         rig.lenses[k], rig.point_height)
        down = -camera6_rotations(gt.cameras[k])[2]  # R^T (0, 0, -1): the world's down, in the body
        out[sel] = j_camera[:, 0, :, 3:] @ down
    return out


#: Fixed-point steps of the silhouette correction; each shrinks the error of the floor point
#: the bias is evaluated at some tenfold (0.1 px left after two at the steepest camera).
_SILHOUETTE_STEPS = 3


@dataclass(frozen=True)
class SilhouetteCorrection:
    """Moves 6-DOF detections from the silhouette's centroid to the detected point's image.

    A camera that sees the robot from above sees its top disc and the side facing it, and
    through a distorting lens the blob is no longer symmetric about the point: its centroid
    lies up to 11 px from the projection of the detected point (``ceiling-4cam``'s steepest
    camera), by an amount that changes with where the robot stands in the image. The bias is
    geometry, not noise: it is the centroid of the image of the robot's body, a vertical
    cylinder of ``radius`` and ``body_height`` (m) standing on the floor, less the image of the
    detected point. :meth:`apply` subtracts it from every detection, evaluated through the
    hand-measured camera poses (the prior; the bias changes little over their error) at the
    floor point the detection itself backprojects to (a fixed point: :data:`_SILHOUETTE_STEPS`
    times, each from the last corrected pixel). The silhouette is the convex hull of the
    images of the body's top and bottom rings (``sides`` points each), whose area centroid is
    exact for the pinhole image and within a few tenths of a pixel of the rendered body's
    through the lens.

    Furniture that hides part of the body moves the blob's centroid onto what stays visible
    (by up to 17 px, ``mixed-6cam``'s low wall cameras looking across a table); such a blob is
    smaller than the body's image. Given the blobs' areas, :meth:`apply` drops a detection
    whose blob covers less than ``min_visible`` of the silhouette's area, relative to the
    camera's median ratio of the two: through the true pose whole blobs measure 1.0-1.1 of it
    (MOG2's closing adds a rim), but through a hand-measured pose the whole image is scaled by
    the pose's error in distance (by up to 1.4 in ``ceiling-4cam``), nearly alike for every
    detection of the camera, while the camera sees the body whole in most frames.
    """

    radius: float
    body_height: float
    sides: int = 48
    min_visible: float = 0.7

    def __post_init__(self) -> None:
        for name in ("radius", "body_height"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise DetectionError(f"silhouette {name} must be a positive number (m), got {value!r}")
        if isinstance(self.sides, bool) or not isinstance(self.sides, int) or self.sides < 8:
            raise DetectionError(f"silhouette sides must be an integer of at least 8, got {self.sides!r}")
        if not (isinstance(self.min_visible, int | float) and 0.0 <= self.min_visible < 1.0):
            raise DetectionError(f"silhouette min_visible must be in [0, 1), got {self.min_visible!r}")

    def silhouette(self, floor_points: NDArray[np.float64], camera: NDArray[np.float64],
                   lens: LensIntrinsics, point_height: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The body's image with the robot standing at ``floor_points`` ``(M, 2)`` (m), seen by
        one camera ``(6,)`` through ``lens``: its centroid minus the detected point's image
        ``(M, 2)`` px (the bias) and its area ``(M,)`` px^2; NaN where part of the body is
        behind the camera."""
        points = np.asarray(floor_points, dtype=float).reshape(-1, 2)
        m = points.shape[0]
        angle = np.linspace(0.0, 2.0 * np.pi, self.sides, endpoint=False)
        ring = points[:, None, :] + self.radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        poses = np.concatenate([ring.reshape(-1, 2), np.zeros((m * self.sides, 1))], axis=1)
        rims = []
        in_front = np.ones(m, dtype=bool)
        for height in (0.0, self.body_height):
            px, depth, _ = project6(poses, camera, lens, height)
            rims.append(px[:, 0].reshape(m, self.sides, 2))
            in_front &= np.all(depth[:, 0].reshape(m, self.sides) > MIN_DEPTH, axis=1)
        outline = np.concatenate(rims, axis=1).astype(np.float32)
        point, _, _ = project6(np.concatenate([points, np.zeros((m, 1))], axis=1), camera, lens,
                               point_height)
        centroid = np.full((m, 2), np.nan)
        area = np.full(m, np.nan)
        for i in np.flatnonzero(in_front):
            moments = cv2.moments(cv2.convexHull(outline[i]))
            if moments["m00"] > 0:
                centroid[i] = (moments["m10"] / moments["m00"], moments["m01"] / moments["m00"])
                area[i] = moments["m00"]
        return centroid - point[:, 0], area

    def apply(self, recording: Recording, area: NDArray[np.float64] | None = None) -> Recording:
        """The recording with every 6-DOF detection corrected (see the class docstring).

        area: each detection's blob area ``(T, n)`` px (:attr:`DetectionTrack.area`); where
        given, a blob under ``min_visible`` of the silhouette's area (relative to the camera's
        median) is dropped. A detection the
        correction moves outside its image, or whose ray misses the floor, is dropped too.
        """
        rig = recording.cameras
        if rig is None:
            raise DetectionError("the recording has no cameras")
        if rig.camera_dim != 6:
            raise DetectionError("the silhouette correction is for 6-DOF cameras; planar ones "
                                 "take CentroidBiasModel")
        assert rig.point_height is not None
        if area is not None and np.shape(area) != rig.detected.shape:
            raise DetectionError(f"blob areas {np.shape(area)} do not match the detections "
                                 f"{rig.detected.shape}")
        cameras = np.asarray(recording.prior.camera_mean)
        detections = np.array(rig.detections)
        detected = np.array(rig.detected)
        for k, lens in enumerate(rig.lenses):
            rows = np.flatnonzero(detected[:, k])
            if not rows.size:
                continue
            measured = detections[rows, k]
            corrected = measured
            for _ in range(_SILHOUETTE_STEPS):
                floor, _ = backproject6(corrected[:, None, :], cameras[k][None], lens,
                                        rig.point_height)
                bias, expected = self.silhouette(floor[:, 0], cameras[k], lens, rig.point_height)
                corrected = measured - bias
            keep = (np.all(np.isfinite(corrected), axis=1)
                    & np.all((corrected >= 0) & (corrected <= [lens.width - 1, lens.height - 1]),
                             axis=1))
            if area is not None:
                with np.errstate(invalid="ignore", divide="ignore"):
                    visible = np.asarray(area, dtype=float)[rows, k] / expected
                scale = np.nanmedian(visible) if np.isfinite(visible).any() else 1.0
                keep &= visible >= self.min_visible * scale
            detections[rows[keep], k] = corrected[keep]
            detections[rows[~keep], k] = np.nan
            detected[rows[~keep], k] = False
        return replace(recording, cameras=replace(rig, detections=detections, detected=detected))
