"""Simulator of the paper's intelligent space: a robot driving among fixed wall cameras.

Everything random comes from one seed, split into independent streams (path, odometry,
detections, priors) so that, e.g., changing the pixel noise leaves the trajectory unchanged.
All measurement generation calls the shared model in :mod:`slacbench.core.models`: the planar
camera (eq. 4-6), or for a 6-DOF scenario (:attr:`CamerasConfig.six_dof`) every camera through
the 6-DOF model with its lens, drawing from the same streams in the same order.
"""

from __future__ import annotations

import functools
import math
from array import array
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import (
    CameraIntrinsics,
    LensIntrinsics,
    OdometryNoise,
    predict_range,
    project,
    project6,
    relative_increments,
    sample_motion,
    se2_compose,
    wrap_angle,
)
from slacbench.core.recording import (
    BlobDetections,
    CameraRig,
    GroundTruth,
    Prior,
    RangeMeasurements,
    Recording,
)
from slacbench.datasets.faults import (
    bumped_cameras,
    camera_track,
    cylinder_silhouette_area,
    fault_streams,
    kidnap_pose,
    person_paths,
    person_presence,
    positions_at,
    slip_odometry,
    stamp_times,
    wheel_factors,
)
from slacbench.datasets.laser import simulate_laser
from slacbench.datasets.scenario import Box, RobotConfig, RoomConfig, Scenario, ScenarioError

#: Integration sub-steps per frame for the path follower (finer than the 5 Hz frames).
_SUBSTEPS = 10


def scenario_waypoints(robot: RobotConfig, room: RoomConfig,
                       rng: np.random.Generator) -> NDArray[np.float64]:
    """Waypoints ``(W, 2)`` (m) the robot drives through, cycled until the duration ends."""
    m = robot.margin
    x0, x1, y0, y1 = m, room.width - m, m, room.depth - m
    if x1 <= x0 or y1 <= y0:
        raise ScenarioError("[room] is too small for the path margin")
    if robot.path == "loop":
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    if robot.path == "lawnmower":
        lanes = np.arange(y0, y1 + 1e-9, robot.lane_spacing)
        pts = []
        for i, y in enumerate(lanes):
            row = [[x0, y], [x1, y]] if i % 2 == 0 else [[x1, y], [x0, y]]
            pts.extend(row)
        back = pts[::-1][1:-1]  # drive the lanes back so the cycle closes without a jump
        return np.array(pts + back)
    if robot.path == "waypoints":
        n = max(4, int(robot.duration * robot.speed / 2.0))
        return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
    return np.array(robot.waypoints, dtype=float)


def simulate_trajectory(robot: RobotConfig, room: RoomConfig, rng: np.random.Generator,
                        what: str = "") -> NDArray[np.float64]:
    """True robot poses ``(T, 3)`` at the frame rate: a unicycle at constant speed steering
    toward the next waypoint with a bounded turn rate (rad/s). Raises ScenarioError when the
    drive takes the robot's body out of the room or into a box (:func:`drive_exit`); what: a
    note for that message (e.g. the seed of a random path)."""
    poses, track = drive_path(robot, room, rng)
    refuse_exit(robot, room, drive_exit(track, robot, room), what)
    return poses


def drive_path(robot: RobotConfig, room: RoomConfig, rng: np.random.Generator,
               n_frames: int | None = None
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The drive of :func:`simulate_trajectory` unchecked: its poses ``(T, 3)`` at the frame
    rate and the robot's centre after every integration sub-step ``(1 + (T - 1) * S, 2)`` m
    (S = :data:`_SUBSTEPS`; the robot moves straight within a sub-step), over the first
    ``n_frames`` frames (None: all of them)."""
    goals = [(float(x), float(y)) for x, y in scenario_waypoints(robot, room, rng)]
    x, y = goals[0]
    start = (x, y, math.atan2(goals[1][1] - y, goals[1][0] - x))
    track = array("d")
    poses = _drive(robot, goals, start, 1, robot.n_frames if n_frames is None else n_frames,
                   track)[0]
    return poses, np.frombuffer(track, dtype=float).reshape(-1, 2)


def _drive(robot: RobotConfig, goals: list[tuple[float, float]],
           start: tuple[float, float, float], target: int, n_frames: int,
           track: array[float] | None = None) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The path follower from ``start`` (m, m, rad) toward ``goals[target]`` and on: poses
    ``(n_frames, 3)`` and the waypoint index it steers for at each frame ``(n_frames,)``;
    ``track`` (when given) gets x, y of the start and of every sub-step appended."""
    dt = 1.0 / robot.rate / _SUBSTEPS
    step = robot.speed * dt
    # The heading error shrinks by gain * dt a sub-step: at gain * dt > 1 (frame rates below
    # 0.2 Hz) the controller would overshoot and swing; there it turns to the goal at once.
    gain = min(2.0, 1.0 / dt)
    x, y, heading = start
    # Python floats, not numpy scalars, in this loop of T x _SUBSTEPS steps: same arithmetic
    # (the wrap is models.wrap_angle's formula), many times faster.
    out = np.empty((n_frames, 3))
    targets = np.empty(n_frames, dtype=np.int64)
    out[0], targets[0] = (x, y, heading), target
    if track is not None:
        track.extend((x, y))
    reach = max(0.3, robot.speed / robot.max_turn_rate * 0.6)
    for k in range(1, n_frames):
        for _ in range(_SUBSTEPS):
            gx, gy = goals[target % len(goals)]
            if math.hypot(gx - x, gy - y) < reach:
                target += 1
                gx, gy = goals[target % len(goals)]
            want = math.atan2(gy - y, gx - x)
            err = (want - heading + math.pi) % (2.0 * math.pi) - math.pi
            omega = min(max(gain * err, -robot.max_turn_rate), robot.max_turn_rate)
            x, y, heading = (x + step * math.cos(heading), y + step * math.sin(heading),
                             (heading + omega * dt + math.pi) % (2.0 * math.pi) - math.pi)
            if track is not None:
                track.extend((x, y))
        out[k], targets[k] = (x, y, heading), target
    return out, targets


#: Spacing (m) of the points a drive is checked at: a sub-step longer than this is split.
_CHECK_SPACING = 0.02
#: Points checked against the boxes at a time (bounds the temporary arrays).
_CHECK_CHUNK = 200_000


@dataclass(frozen=True)
class DriveExit:
    """Where a drive first takes the robot's body out of the free space: time (s), the robot's
    centre x, y (m), and the box it enters (its index in ``room.furniture``; None: it leaves
    the room through a wall)."""

    time_s: float
    x: float
    y: float
    box: int | None


def clearance(points: NDArray[np.float64], room: RoomConfig) -> NDArray[np.float64]:
    """Distance (m) from each point ``(T, 2)`` (m) to the nearest box of ``room.furniture`` or
    outer wall, ``(T,)``; negative inside a box or outside the room."""
    return _clearance(points, room)[0]


def _clearance(points: NDArray[np.float64], room: RoomConfig
               ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """:func:`clearance` and what is nearest each point: a box's index, or -1 for a wall."""
    x, y = points[:, 0], points[:, 1]
    nearest = np.minimum.reduce([x, room.width - x, y, room.depth - y])
    which = np.full(x.shape, -1, dtype=np.int64)
    for i, b in enumerate(room.furniture):
        dx = np.maximum.reduce([b.x0 - x, np.zeros_like(x), x - b.x1])
        dy = np.maximum.reduce([b.y0 - y, np.zeros_like(y), y - b.y1])
        inside = (dx == 0) & (dy == 0)
        depth_in = np.minimum.reduce([x - b.x0, b.x1 - x, y - b.y0, b.y1 - y])
        gap = np.where(inside, -depth_in, np.hypot(dx, dy))
        closer = gap < nearest
        nearest = np.where(closer, gap, nearest)
        which = np.where(closer, i, which)
    return nearest, which


def drive_exit(track: NDArray[np.float64], robot: RobotConfig, room: RoomConfig,
               t0: float = 0.0) -> DriveExit | None:
    """The first place the robot's body (a disc of ``robot.radius`` m) leaves the room or
    enters a box along ``track`` (:func:`drive_path`'s sub-step centres, the first at ``t0``
    s), or None when it stays in the free space all along. Sub-steps longer than
    :data:`_CHECK_SPACING` are split, so a fast robot cannot step over a thin wall."""
    dt = 1.0 / robot.rate / _SUBSTEPS
    split = max(1, math.ceil(robot.speed * dt / _CHECK_SPACING))
    rows_per_chunk = max(1, _CHECK_CHUNK // split)
    for lo in range(0, max(track.shape[0] - 1, 1), rows_per_chunk):
        part = track[lo:lo + rows_per_chunk + 1]
        if split > 1 and part.shape[0] > 1:
            frac = np.arange(split)[None, :, None] / split
            points = (part[:-1, None] + frac * (part[1:, None] - part[:-1, None])).reshape(-1, 2)
            points = np.vstack([points, part[-1:]])
        else:
            points = part
        gap, which = _clearance(points, room)
        bad = np.flatnonzero(gap < robot.radius - 1e-9)
        if bad.size:
            j = int(bad[0])
            box = int(which[j])
            return DriveExit(t0 + (lo + j / split) * dt, float(points[j, 0]),
                             float(points[j, 1]), None if box < 0 else box)
    return None


def refuse_exit(robot: RobotConfig, room: RoomConfig, exit_: DriveExit | None,
                what: str = "") -> None:
    """Raise the one-line ScenarioError of a drive that leaves the free space, naming where and
    the [robot] keys that shape the drive."""
    if exit_ is None:
        return
    where = f"({exit_.x:.2f}, {exit_.y:.2f}) m at {exit_.time_s:.1f} s"
    if exit_.box is None:
        hit = f"leaves the {room.width:g} x {room.depth:g} m room at {where}"
    else:
        b = room.furniture[exit_.box]
        hit = (f"runs into [room] furniture[{exit_.box}] (x {b.x0:g}..{b.x1:g}, y "
               f"{b.y0:g}..{b.y1:g} m) at {where}")
    keys = "waypoints" if robot.path == "custom" else "margin"
    raise ScenarioError(
        f"[robot] the {robot.path} drive{what} {hit} (robot radius {robot.radius:g} m): at speed "
        f"{robot.speed:g} m/s and max_turn_rate {robot.max_turn_rate:g} rad/s it turns on a "
        f"{robot.speed / robot.max_turn_rate:.2g} m radius; lower [robot] speed, raise "
        f"max_turn_rate, or keep the path ({keys}) farther from walls and boxes")


#: Frames of a seed-free drive checked when its scenario is built (:func:`planned_drive_exit`);
#: a longer drive's remaining frames are checked when it is simulated.
PLANNED_CHECK_FRAMES = 5000


@functools.lru_cache(maxsize=64)
def planned_drive_exit(robot: RobotConfig, room: RoomConfig) -> DriveExit | None:
    """:func:`drive_exit` of a drive that draws nothing from the seed (every path but
    ``waypoints``), over its first :data:`PLANNED_CHECK_FRAMES` frames; cached per drive."""
    n = min(robot.n_frames, PLANNED_CHECK_FRAMES)
    return drive_exit(drive_path(robot, room, np.random.default_rng(0), n)[1], robot, room)


def kidnapped_trajectory(scenario: Scenario, rng_path: np.random.Generator,
                         rng_kidnap: np.random.Generator, what: str = ""
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True poses ``(T, 3)`` of a robot carried at ``[kidnap] time_s`` to the kidnap pose
    (:func:`~slacbench.datasets.faults.kidnap_pose`), from where it drives on toward the
    waypoint it was steering for, and the increments its wheels turned through ``(T, 3)``:
    the true ones, but at the kidnap frame the step it drove before being lifted. Both legs
    of the drive are checked as :func:`simulate_trajectory`'s is (the carry is no drive)."""
    robot, room = scenario.robot, scenario.room
    goals = [(float(x), float(y)) for x, y in scenario_waypoints(robot, room, rng_path)]
    x, y = goals[0]
    start = (x, y, math.atan2(goals[1][1] - y, goals[1][0] - x))
    before, after_track = array("d"), array("d")
    path, targets = _drive(robot, goals, start, 1, robot.n_frames, before)
    k0 = min(int(math.ceil(float(scenario.kidnap.time_s or 0.0) * robot.rate - 1e-9)),
             robot.n_frames - 1)
    # the first leg up to the lift: the wheels drove on to frame k0
    leg = np.frombuffer(before, dtype=float).reshape(-1, 2)[:k0 * _SUBSTEPS + 1]
    refuse_exit(robot, room, drive_exit(leg, robot, room), what)
    put = kidnap_pose(scenario.kidnap, room, robot.radius, rng_kidnap)
    after, _ = _drive(robot, goals, (float(put[0]), float(put[1]), float(put[2])),
                      int(targets[k0]), robot.n_frames - k0, after_track)
    refuse_exit(robot, room, drive_exit(np.frombuffer(after_track, dtype=float).reshape(-1, 2),
                                        robot, room, k0 / robot.rate),
                f"{what} after the kidnap")
    truth = np.concatenate([path[:k0], after])
    driven = relative_increments(truth)
    driven[k0] = relative_increments(path)[k0]
    return truth, driven


def odometry_noise_of(scenario: Scenario) -> OdometryNoise:
    """The odometry noise model the scenario's robot has (and estimators assume)."""
    o = scenario.odometry
    return OdometryNoise(kind="increment", trans_floor=o.trans_floor, trans_per_m=o.trans_per_m,
                         rot_floor=o.rot_floor, rot_per_rad=o.rot_per_rad, rot_per_m=o.rot_per_m)


def camera_intrinsics_of(scenario: Scenario) -> CameraIntrinsics:
    """The shared pinhole intrinsics of a planar scenario's cameras (px)."""
    c = scenario.cameras
    return CameraIntrinsics(f=c.focal_x, skew=c.skew, cx=c.cx, cy=c.cy, width=c.width,
                            height=c.height)


def is_6dof(scenario: Scenario) -> bool:
    """Whether the scenario's cameras are simulated through the 6-DOF model (the rule of
    :attr:`~slacbench.datasets.scenario.CamerasConfig.six_dof`)."""
    return scenario.cameras.six_dof


def camera_lenses(scenario: Scenario) -> tuple[LensIntrinsics, ...]:
    """Each camera's lens: its mount's lens keys over the shared ``[cameras]`` values."""
    return tuple(scenario.cameras.lens(k) for k in range(len(scenario.cameras.mounts)))


def image_sizes(scenario: Scenario) -> list[tuple[int, int]]:
    """Each camera's image ``(width, height)`` (px): its lens's in a 6-DOF scenario, else the
    shared one."""
    if is_6dof(scenario):
        return [(lens.width, lens.height) for lens in camera_lenses(scenario)]
    return [(scenario.cameras.width, scenario.cameras.height)] * len(scenario.cameras.mounts)


def true_cameras(scenario: Scenario) -> NDArray[np.float64]:
    """True planar camera extrinsics ``(n, 3)`` (m, m, rad): x, y and yaw of every mount."""
    return np.array([[m.x, m.y, math.radians(m.yaw_deg)] for m in scenario.cameras.mounts],
                    dtype=float).reshape(-1, 3)


def true_cameras6(scenario: Scenario) -> NDArray[np.float64]:
    """True 6-DOF camera poses ``(n, 6)`` ``[x, y, z, roll, pitch, yaw]`` (m, rad); a planar
    mount is a level camera at its mount_height."""
    return np.array([m.pose6 for m in scenario.cameras.mounts], dtype=float).reshape(-1, 6)


def true_camera_params(scenario: Scenario) -> NDArray[np.float64]:
    """The true cameras in the recording's parameter vector: :func:`true_cameras6` for a 6-DOF
    scenario, :func:`true_cameras` for a planar one."""
    return true_cameras6(scenario) if is_6dof(scenario) else true_cameras(scenario)


def camera_heights(scenario: Scenario) -> NDArray[np.float64]:
    """Height of each camera above the robot's detected point ``(n,)`` (m)."""
    return np.array([m.mount_height - scenario.robot.detected_point_height
                     for m in scenario.cameras.mounts])


def pixel_covariances(sigma: float, n: int) -> NDArray[np.float64]:
    """Isotropic pixel noise covariances ``(n, 2, 2)`` (px^2) of std ``sigma`` (px), one per camera."""
    return np.broadcast_to(np.eye(2) * float(sigma) ** 2, (n, 2, 2)).copy()


def camera_rig_of(scenario: Scenario, detections: NDArray[np.float64],
                  detected: NDArray[np.bool_], blobs: BlobDetections | None = None) -> CameraRig:
    """The scenario's cameras (intrinsics and heights, or for a 6-DOF scenario lenses and the
    detected point's height; ``pixel_sigma``) carrying ``detections`` ``(T, n, 2)`` px (NaN
    where none), the mask ``detected`` ``(T, n)`` and, where known, every blob found."""
    n = len(scenario.cameras.mounts)
    if is_6dof(scenario):
        return CameraRig(camera_dim=6, lenses=camera_lenses(scenario),
                         point_height=scenario.robot.detected_point_height,
                         pixel_cov=pixel_covariances(scenario.cameras.pixel_sigma, n),
                         detections=detections, detected=detected, blobs=blobs)
    return CameraRig(intrinsics=(camera_intrinsics_of(scenario),) * n, heights=camera_heights(scenario),
                     pixel_cov=pixel_covariances(scenario.cameras.pixel_sigma, n),
                     detections=detections, detected=detected, blobs=blobs)


def prior_sigmas(scenario: Scenario) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Standard deviations of the robot's start pose ``(3,)`` (m, m, rad) and of each camera's
    pose, from the scenario's ``[prior]``: ``(3,)`` over [x, y, yaw] for planar cameras, ``(6,)``
    over [x, y, z, roll, pitch, yaw] (m, rad) for a 6-DOF scenario."""
    p = scenario.prior
    robot_std = np.array([p.robot_sigma_xy, p.robot_sigma_xy, math.radians(p.robot_sigma_yaw_deg)])
    yaw = math.radians(p.camera_sigma_yaw_deg)
    if is_6dof(scenario):
        tilt = math.radians(p.camera_sigma_tilt_deg)
        return robot_std, np.array([p.camera_sigma_xy, p.camera_sigma_xy, p.camera_sigma_z,
                                    tilt, tilt, yaw])
    return robot_std, np.array([p.camera_sigma_xy, p.camera_sigma_xy, yaw])


def scenario_prior(scenario: Scenario, robot_mean: NDArray[np.float64],
                   camera_mean: NDArray[np.float64], **beacons: NDArray[np.float64]) -> Prior:
    """The prior with the scenario's sigmas (:func:`prior_sigmas`) about ``robot_mean`` ``(3,)``
    and ``camera_mean`` ``(n, d)`` (m, rad; d = 3, or 6 for a 6-DOF scenario), a diagonal
    covariance per camera; ``beacons``: the beacon and range-calibration fields of
    :class:`~slacbench.core.recording.Prior`."""
    robot_std, cam_std = prior_sigmas(scenario)
    n, d = camera_mean.shape[0], cam_std.size
    p = scenario.prior
    return Prior(robot_mean=robot_mean, robot_cov=np.diag(robot_std**2), camera_mean=camera_mean,
                 camera_cov=np.broadcast_to(np.diag(cam_std**2), (n, d, d)).copy(),
                 odometry_scale_std=np.array([p.odometry_scale_sigma,
                                              p.odometry_rotation_scale_sigma]),
                 camera_time_offset_std=p.time_offset_sigma_s, **beacons)


def hand_measured(cameras: NDArray[np.float64], std: NDArray[np.float64],
                  rng: np.random.Generator) -> NDArray[np.float64]:
    """Hand-measured cameras: the true ``cameras`` ``(n, d)`` plus independent Gaussian errors
    of ``std`` ``(d,)`` per parameter (m, rad), angles wrapped; d = 3 ``[x, y, yaw]`` or 6
    ``[x, y, z, roll, pitch, yaw]``, whose pitch is kept within [-90, 90] deg."""
    n, d = cameras.shape
    measured = cameras + rng.normal(0.0, 1.0, size=(n, d)) * std
    measured[:, d - 1] = wrap_angle(measured[:, d - 1])  # yaw, last in both vectors
    if d == 6:
        measured[:, 3] = wrap_angle(measured[:, 3])
        # A protractor never reads past straight down: a pitch beyond 90 deg would be another
        # pose's Euler angles (rolled and yawed by 180 deg), not a measurement near this one.
        measured[:, 4] = np.clip(measured[:, 4], -0.5 * math.pi, 0.5 * math.pi)
    return measured


def noisy_odometry(truth: NDArray[np.float64], scenario: Scenario, rng: np.random.Generator,
                   driven: NDArray[np.float64] | None = None,
                   rng_slip: np.random.Generator | None = None) -> NDArray[np.float64]:
    """Measured increments ``(T, 3)``: true increments (or ``driven`` ``(T, 3)``, what the
    wheels turned through when that is not the truth's) plus noise, the translation scaled by
    the wheel-scale error and the rotation divided by 1 + the wheelbase error, then, with
    ``[wheels]`` slips, ``rng_slip``'s slip events."""
    true_u = relative_increments(truth) if driven is None else driven
    noise = odometry_noise_of(scenario)
    measured = np.zeros_like(true_u)
    scale, turn = wheel_factors(scenario.wheels, wheel_scale_error(scenario))
    for k in range(1, truth.shape[0]):
        u = true_u[k]
        # Composing onto the origin makes the sampled pose equal to the noisy increment.
        noisy = sample_motion(np.zeros((1, 3)), u, noise, rng)[0]
        measured[k] = [noisy[0] * scale, noisy[1] * scale, noisy[2] * turn]
    if scenario.wheels.slip_rate_per_min > 0:
        if rng_slip is None:
            raise ValueError("slip events need their generator (rng_slip)")
        measured = slip_odometry(measured, scenario.wheels, scenario.robot.rate, rng_slip)[0]
    return measured


def wheel_scale_error(scenario: Scenario) -> float:
    """The translation's scale error (fraction), from ``[wheels]`` or ``[odometry]``."""
    return scenario.wheels.scale_error or scenario.odometry.wheel_scale_error


def ideal_pixels(truth: NDArray[np.float64], scenario: Scenario
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Noise-free pixels ``(T, n, 2)`` (px) of the robot's detected point in every camera and
    whether it is in view ``(T, n)`` (in front of the camera, inside its image), through the
    planar model or, for a 6-DOF scenario, the 6-DOF one with each camera's lens."""
    if is_6dof(scenario):
        pixels, _, in_view = project6(truth, true_cameras6(scenario), camera_lenses(scenario),
                                      scenario.robot.detected_point_height)
        return pixels, in_view
    cams, heights, intr = true_cameras(scenario), camera_heights(scenario), camera_intrinsics_of(scenario)
    pixels = np.empty((truth.shape[0], cams.shape[0], 2))
    in_view = np.empty((truth.shape[0], cams.shape[0]), dtype=bool)
    for k in range(cams.shape[0]):
        pixels[:, k], _, in_view[:, k] = project(truth, cams[k], intr, heights[k])
    return pixels, in_view


def point_pixels(points: NDArray[np.float64], poses: NDArray[np.float64], k: int, z: float,
                 scenario: Scenario
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Camera ``k``'s image of floor positions ``points`` ``(T, 2)`` (m) raised ``z`` m above
    the floor, the camera at ``poses`` ``(T, d)`` (m, rad; d = 3 planar, 6): pixels ``(T, 2)``
    px, depth ``(T,)`` m and in view ``(T,)``, through the planar or the 6-DOF model."""
    if is_6dof(scenario):
        px, depth, vis = project6(points, poses[:, None], camera_lenses(scenario)[k], z)
        return px[:, 0], depth[:, 0], vis[:, 0]
    height = scenario.cameras.mounts[k].mount_height - z
    return project(points, poses, camera_intrinsics_of(scenario), height)


def tracked_pixels(seen: NDArray[np.float64], track: NDArray[np.float64], scenario: Scenario
                   ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Noise-free pixels ``(T, n, 2)`` (px) and in-view mask ``(T, n)`` of the robot's detected
    point at the floor positions each camera saw it at, ``seen`` ``(T, n, 2)`` (m), through
    the cameras' poses at each frame, ``track`` ``(T, n, d)`` (m, rad; d = 3 planar, 6)."""
    n_frames, n = seen.shape[:2]
    pixels = np.empty((n_frames, n, 2))
    in_view = np.empty((n_frames, n), dtype=bool)
    for k in range(n):
        pixels[:, k], _, in_view[:, k] = point_pixels(
            seen[:, k], track[:, k], k, scenario.robot.detected_point_height, scenario)
    return pixels, in_view


def _focal(scenario: Scenario, k: int) -> float:
    """Camera k's mean focal length (px), for the image size of a body."""
    if is_6dof(scenario):
        lens = camera_lenses(scenario)[k]
        return 0.5 * (lens.fx + lens.fy)
    return scenario.cameras.focal_x


def body_area(points: NDArray[np.float64], poses: NDArray[np.float64], k: int, radius: float,
              height: float, scenario: Scenario) -> NDArray[np.float64]:
    """Image area ``(T,)`` px^2 in camera k (poses ``(T, d)``) of upright cylinders of
    ``radius`` and ``height`` m standing at ``points`` ``(T, 2)`` m
    (:func:`~slacbench.datasets.faults.cylinder_silhouette_area`)."""
    base = point_pixels(points, poses, k, 0.0, scenario)[0]
    top = point_pixels(points, poses, k, height, scenario)[0]
    depth = point_pixels(points, poses, k, 0.5 * height, scenario)[1]
    return cylinder_silhouette_area(base, top, np.maximum(depth, 1e-3), radius,
                                    _focal(scenario, k))


def sight_crossed(camera_xy: NDArray[np.float64], camera_z: NDArray[np.float64] | float,
                  points: NDArray[np.float64], point_z: float, person: NDArray[np.float64],
                  radius: float, height: float) -> NDArray[np.bool_]:
    """Whether a person (upright cylinder at ``person`` ``(T, 2)`` m, ``radius`` and
    ``height`` m) stands on the sight line from the camera (``camera_xy`` ``(T, 2)`` m,
    ``camera_z`` m up) to ``points`` ``(T, 2)`` at ``point_z`` m: between them, the person's
    axis within their radius of the line, and the line below the person's head there
    ``(T,)``."""
    d = points - camera_xy
    length2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    s = np.einsum("ij,ij->i", person - camera_xy, d) / length2
    closest = camera_xy + s[:, None] * d
    near = np.linalg.norm(person - closest, axis=1) < radius
    line_z = camera_z + s * (point_z - camera_z)
    return near & (s > 0.0) & (s < 1.0) & (line_z < height)


def crowd_blobs(scenario: Scenario, det: NDArray[np.float64], detected: NDArray[np.bool_],
                seen: NDArray[np.float64], track: NDArray[np.float64],
                people: NDArray[np.float64], away: NDArray[np.bool_], lost: NDArray[np.bool_],
                rng: np.random.Generator
                ) -> tuple[NDArray[np.float64], NDArray[np.bool_], BlobDetections,
                           NDArray[np.bool_]]:
    """Every blob ideal detection finds among the robot and the people: the robot's
    detections ``det`` ``(T, n, 2)`` px (``detected`` ``(T, n)``), seen at ``seen``
    ``(T, n, 2)`` m by cameras at ``track`` ``(T, n, d)``, lose the frames a person hides the
    robot in; each person at ``people`` ``(P, T, n, 2)`` m (where each camera saw them) and not
    ``away`` ``(P, T)`` (out of the room) is a
    blob at their centroid (half their height, pixel noise added) where in view, not behind
    furniture and the camera frame not ``lost`` ``(T, n)`` (dropped). Areas are the bodies'
    silhouettes. Returns the detections the paper's front end takes (each camera frame's
    largest blob) ``(T, n, 2)``, ``(T, n)``, every blob, and which camera frames hold the
    robot's own blob ``(T, n)``."""
    cfg, robot = scenario.people, scenario.robot
    n_frames, n = detected.shape
    sizes = image_sizes(scenario)
    per_cam: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64],
                        NDArray[np.float64]]] = []
    robot_seen = np.zeros((n_frames, n), dtype=bool)
    for k in range(n):
        poses = track[:, k]
        cam_xy = poses[:, :2]
        cam_z = poses[:, 2] if poses.shape[1] == 6 else scenario.cameras.mounts[k].mount_height
        hidden = np.zeros(n_frames, dtype=bool)
        for p in range(cfg.count):
            hidden |= ~away[p] & sight_crossed(cam_xy, cam_z, seen[:, k],
                                               robot.detected_point_height, people[p, :, k],
                                               cfg.radius, cfg.height)
        robot_ok = detected[:, k] & ~hidden
        robot_seen[:, k] = robot_ok
        frames = [np.flatnonzero(robot_ok)]
        pixels = [det[robot_ok, k]]
        areas = [body_area(seen[robot_ok, k], poses[robot_ok], k, robot.radius,
                           robot.body_height, scenario)]
        width, height = sizes[k]
        for p in range(cfg.count):
            px, _, vis = point_pixels(people[p, :, k], poses, k, 0.5 * cfg.height, scenario)
            noisy = px + rng.normal(0.0, scenario.cameras.pixel_sigma, size=px.shape)
            inside = ((noisy[:, 0] >= 0) & (noisy[:, 0] < width)
                      & (noisy[:, 1] >= 0) & (noisy[:, 1] < height))
            ok = vis & inside & ~_blocked_along(people[p, :, k], poses,
                                               scenario.cameras.mounts[k].mount_height,
                                               scenario, 0.5 * cfg.height)
            ok &= ~lost[:, k] & ~away[p]
            frames.append(np.flatnonzero(ok))
            pixels.append(noisy[ok])
            areas.append(body_area(people[p, ok, k], poses[ok], k, cfg.radius, cfg.height,
                                   scenario))
        per_cam.append((np.concatenate(frames), np.full(sum(f.size for f in frames), k),
                        np.concatenate(pixels).reshape(-1, 2), np.concatenate(areas)))
    frame = np.concatenate([c[0] for c in per_cam]).astype(np.int64)
    camera = np.concatenate([c[1] for c in per_cam]).astype(np.int64)
    pixel = np.concatenate([c[2] for c in per_cam]).reshape(-1, 2)
    area = np.concatenate([c[3] for c in per_cam])
    order = np.lexsort((camera, frame))
    blobs = BlobDetections(frame=frame[order], camera=camera[order], pixel=pixel[order],
                           area=area[order])
    largest = np.full((n_frames, n), -np.inf)
    taken = np.full((n_frames, n, 2), np.nan)
    for i in range(blobs.size):
        f, c = blobs.frame[i], blobs.camera[i]
        if blobs.area[i] > largest[f, c]:
            largest[f, c], taken[f, c] = blobs.area[i], blobs.pixel[i]
    return taken, np.isfinite(largest), blobs, robot_seen


def false_detection_rate(rec_detections: NDArray[np.float64], detected: NDArray[np.bool_],
                         robot_pixels: NDArray[np.float64]) -> float:
    """Fraction of detected camera frames whose detection ``(T, n, 2)`` px is not the robot's
    own (not equal to ``robot_pixels`` ``(T, n, 2)``, the robot's blob, NaN where it has none)."""
    same = np.all(rec_detections == robot_pixels, axis=-1)
    total = int(detected.sum())
    return float((detected & ~same).sum() / total) if total else 0.0


def simulate_detections(
    truth: NDArray[np.float64], scenario: Scenario, rng: np.random.Generator,
    seen: NDArray[np.float64] | None = None, track: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Ideal detections with pixel noise, misses, outliers and furniture occlusion:
    ``(T, n, 2)`` px, ``(T, n)``. With faults, ``seen`` ``(T, n, 2)`` (m) is where each camera
    saw the robot (its own clock's instant) and ``track`` ``(T, n, d)`` each camera's pose at
    each frame (a bumped camera moves); both default to the truth and the fixed mounts."""
    c = scenario.cameras
    if seen is None and track is None:
        pixels, in_view = ideal_pixels(truth, scenario)
    else:
        n_cams = len(c.mounts)
        if seen is None:
            seen = np.repeat(truth[:, None, :2], n_cams, axis=1)
        if track is None:
            track = np.broadcast_to(true_camera_params(scenario)[None],
                                    (truth.shape[0], *true_camera_params(scenario).shape))
        pixels, in_view = tracked_pixels(seen, track, scenario)
    sizes = image_sizes(scenario)
    n_frames, n = truth.shape[0], len(c.mounts)
    det = np.full((n_frames, n, 2), np.nan)
    ok_all = np.zeros((n_frames, n), dtype=bool)
    for k, mount in enumerate(c.mounts):
        width, height = sizes[k]
        px = pixels[:, k]
        noisy = px + rng.normal(0.0, c.pixel_sigma, size=px.shape)
        inside = ((noisy[:, 0] >= 0) & (noisy[:, 0] < width)
                  & (noisy[:, 1] >= 0) & (noisy[:, 1] < height))
        miss = np.asarray(rng.random(n_frames) < c.miss_probability)
        outlier = np.asarray(rng.random(n_frames) < c.outlier_probability)
        wild = np.column_stack([rng.uniform(0, width, n_frames),
                                rng.uniform(0, height, n_frames)])
        noisy = np.where(outlier[:, None], wild, noisy)
        if track is None:
            hidden = sight_blocked(truth[:, :2], np.array([mount.x, mount.y]),
                                   mount.mount_height, scenario.robot.detected_point_height,
                                   scenario.room.furniture)
        else:
            hidden = _blocked_along(seen[:, k] if seen is not None else truth[:, :2],
                                    track[:, k], mount.mount_height, scenario)
        ok = in_view[:, k] & inside & ~miss & ~hidden
        det[ok, k] = noisy[ok]
        ok_all[:, k] = ok
    return det, ok_all


def _blocked_along(points: NDArray[np.float64], poses: NDArray[np.float64], mount_height: float,
                   scenario: Scenario, point_height: float | None = None) -> NDArray[np.bool_]:
    """:func:`sight_blocked` for a camera whose pose ``(T, d)`` may change (a bump), one
    stretch of constant pose at a time; a 6-DOF camera's height is its pose's z. The point is
    the robot's detected point unless ``point_height`` (m) is given."""
    z = scenario.robot.detected_point_height if point_height is None else point_height
    hidden = np.zeros(points.shape[0], dtype=bool)
    change = np.flatnonzero(np.any(np.diff(poses, axis=0) != 0, axis=1)) + 1
    for lo, hi in zip(np.r_[0, change], np.r_[change, points.shape[0]], strict=True):
        height = float(poses[lo, 2]) if poses.shape[1] == 6 else mount_height
        hidden[lo:hi] = sight_blocked(points[lo:hi], poses[lo], height, z,
                                      scenario.room.furniture)
    return hidden


def sight_blocked(points: NDArray[np.float64], camera: NDArray[np.float64], mount_height: float,
                  point_height: float, boxes: tuple[Box, ...]) -> NDArray[np.bool_]:
    """Which of the points ``(T, 2)`` (m) at ``point_height`` m above the floor a camera at
    ``camera`` (m; its first two entries, x and y, are used: a planar ``(3,)`` or 6-DOF ``(6,)``
    pose or a position ``(2,)``), ``mount_height`` m up, cannot see because a box (furniture,
    or a full-height interior wall) rises above the sight line: ``(T,)``.

    Exact for the segment: a box hides the point when the stretch of the sight line over its
    footprint (the slab interval) overlaps the stretch that runs below its top, before the
    point is reached. Sampling the line instead would let it pass through a thin wall.
    """
    if not boxes:
        return np.zeros(points.shape[0], dtype=bool)
    lo = np.array([[b.x0, b.y0] for b in boxes])  # (B, 2)
    hi = np.array([[b.x1, b.y1] for b in boxes])
    tops = np.array([b.height for b in boxes])  # (B,)
    start = np.asarray(camera[:2], dtype=float)
    d = points[:, :2] - start  # (T, 2): the sight line is start + s d, s in [0, 1]
    enter = np.zeros((points.shape[0], len(boxes)))
    leave = np.ones((points.shape[0], len(boxes)))
    for axis in (0, 1):
        da = d[:, axis:axis + 1]  # (T, 1)
        flat = np.abs(da) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (lo[None, :, axis] - start[axis]) / da
            tb = (hi[None, :, axis] - start[axis]) / da
        between = (lo[:, axis] < start[axis]) & (start[axis] < hi[:, axis])  # (B,)
        # A line parallel to this axis is over the box all along or never.
        near = np.where(flat, np.where(between, -np.inf, np.inf), np.minimum(ta, tb))
        far = np.where(flat, np.where(between, np.inf, -np.inf), np.maximum(ta, tb))
        enter = np.maximum(enter, near)
        leave = np.minimum(leave, far)
    # The sight line falls linearly from the mount to the point.
    below = (mount_height - tops) / (mount_height - point_height)  # (B,): past it, under the top
    return np.asarray((np.maximum(enter, below[None, :]) < leave).any(axis=1))


def simulate_ranges(truth: NDArray[np.float64], scenario: Scenario,
                    rng: np.random.Generator) -> RangeMeasurements:
    """Ranges to the scenario's beacons through the shared range model, frame by frame."""
    b = scenario.beacons
    pos = np.array(b.positions, dtype=float).reshape(-1, 2)
    frames, ids, values = [], [], []
    for j in range(pos.shape[0]):
        true_range = predict_range(truth, pos[j])
        heard = (rng.random(truth.shape[0]) < b.rate) & (true_range <= b.max_range)
        measured = (b.scale * true_range + b.offset
                    + rng.normal(0.0, b.sigma, truth.shape[0]))
        idx = np.flatnonzero(heard)
        frames.append(idx)
        ids.append(np.full(idx.size, j))
        values.append(measured[idx])
    frame = np.concatenate(frames)
    order = np.argsort(frame, kind="stable")
    return RangeMeasurements(
        frame=frame[order], beacon=np.concatenate(ids)[order],
        value=np.concatenate(values)[order], sigma=b.sigma,
        beacon_ids=tuple(f"B{j}" for j in range(pos.shape[0])),
        calibration_groups=b.calibration_groups)


def _beacon_prior(scenario: Scenario, rng: np.random.Generator) -> dict[str, NDArray[np.float64]]:
    b = scenario.beacons
    pos = np.array(b.positions, dtype=float).reshape(-1, 2)
    m = pos.shape[0]
    g = b.calibration_groups
    cal_std = np.array([b.scale_prior_sigma, b.offset_prior_sigma])
    return {
        "beacon_mean": pos + rng.normal(0.0, b.prior_sigma, pos.shape),
        "beacon_cov": np.broadcast_to(np.eye(2) * b.prior_sigma**2, (m, 2, 2)).copy(),
        # The prior is centred on an ideal radio (scale 1, offset 0), not on the truth.
        "range_calibration_mean": np.tile([1.0, 0.0], (g, 1)),
        "range_calibration_cov": np.broadcast_to(np.diag(cal_std**2), (g, 2, 2)).copy(),
    }


def simulate(scenario: Scenario, seed: int) -> Recording:
    """One recording of the scenario; the same seed gives the same recording."""
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)]
    rng_path, rng_odo, rng_det, rng_prior = streams
    faults = fault_streams(seed)
    # A random path is the seed's own: say which seed drove into a wall.
    what = f" of seed {seed}" if scenario.robot.path == "waypoints" else ""
    if scenario.kidnap.enabled:
        truth, driven = kidnapped_trajectory(scenario, rng_path, faults["kidnap"], what)
    else:
        truth, driven = simulate_trajectory(scenario.robot, scenario.room, rng_path, what), None
    odometry = noisy_odometry(truth, scenario, rng_odo, driven, faults["wheels"])
    n_frames = truth.shape[0]
    timestamps = np.arange(n_frames) / scenario.robot.rate

    robot_std, cam_std = prior_sigmas(scenario)
    cams = true_camera_params(scenario)
    n, d = cams.shape
    robot_prior = se2_compose(truth[0], rng_prior.normal(0.0, robot_std))
    cam_prior = hand_measured(cams, cam_std, rng_prior)
    # The sixth child stream is the beacons' (children are fixed by index, so adding streams
    # leaves every earlier stream, and so every earlier recording, unchanged).
    rng_beacons = np.random.default_rng(np.random.SeedSequence(seed).spawn(6)[5])
    ranges = None
    beacon_prior: dict[str, NDArray[np.float64]] = {}
    beacon_truth = None
    if scenario.beacons.positions:
        ranges = simulate_ranges(truth, scenario, rng_beacons)
        beacon_prior = _beacon_prior(scenario, rng_beacons)
        beacon_truth = np.array(scenario.beacons.positions, dtype=float)
    cal_truth = None
    if scenario.beacons.positions and scenario.beacons.calibration_groups:
        cal_truth = np.tile([scenario.beacons.scale, scenario.beacons.offset],
                            (scenario.beacons.calibration_groups, 1))
    prior = scenario_prior(scenario, robot_prior, cam_prior.reshape(n, d), **beacon_prior)

    rig = None
    track = offsets = robot_seen = None
    if n:
        seen = lost = times = None
        if scenario.bump.enabled:
            bump_time = (scenario.bump.time_s if scenario.bump.time_s is not None
                         else 0.5 * scenario.robot.duration)
            track = camera_track(cams.reshape(n, d),
                                 bumped_cameras(cams.reshape(n, d), scenario.bump, faults["bump"]),
                                 timestamps, bump_time)
        if scenario.clocks.enabled:
            times, dropped, offsets = stamp_times(timestamps, scenario.clocks, n, faults["clocks"])
            seen, recorded = positions_at(truth, timestamps, times)
            lost = dropped | ~recorded
        det, detected = simulate_detections(truth, scenario, rng_det, seen, track)
        if lost is not None:
            det, detected = np.where(lost[..., None], np.nan, det), detected & ~lost
        blobs = None
        if scenario.people.enabled:
            rng_people = faults["people"]
            paths = person_paths(scenario.people, scenario.room, n_frames, scenario.robot.rate,
                                 rng_people)
            when = np.repeat(timestamps[:, None], n, 1) if times is None else times
            crowd = np.stack([positions_at(path, timestamps, when)[0] for path in paths])
            away = ~person_presence(scenario.people, n_frames, scenario.robot.rate, rng_people)
            det, detected, blobs, robot_seen = crowd_blobs(
                scenario, det, detected,
                np.repeat(truth[:, None, :2], n, axis=1) if seen is None else seen,
                np.repeat(cams.reshape(1, n, d), n_frames, axis=0) if track is None else track,
                crowd, away, np.zeros((n_frames, n), dtype=bool) if lost is None else lost,
                rng_people)
        rig = camera_rig_of(scenario, det, detected, blobs)
    # The fifth child stream is the laser's, independent of all the others.
    laser, occupancy = simulate_laser(
        scenario, truth, np.random.default_rng(np.random.SeedSequence(seed).spawn(5)[4]))
    return Recording(
        name=scenario.name, timestamps=timestamps, odometry=odometry,
        odometry_noise=odometry_noise_of(scenario), prior=prior, cameras=rig, ranges=ranges,
        laser=laser, occupancy=occupancy,
        ground_truth=GroundTruth(
            robot=truth, cameras=cams.reshape(n, d) if track is None else track[-1],
            beacons=beacon_truth, range_calibration=cal_truth, camera_track=track,
            camera_time_offset=offsets,
            odometry_scale=(wheel_factors(scenario.wheels, wheel_scale_error(scenario))
                            if scenario.wheels.enabled or wheel_scale_error(scenario) else None),
            robot_seen=robot_seen),
        metadata=(("source", "simulated"), ("scenario", scenario.name), ("seed", str(seed)),
                  ("room_width", str(scenario.room.width)),
                  ("room_depth", str(scenario.room.depth))))
