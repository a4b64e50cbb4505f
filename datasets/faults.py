"""Faults of a real deployment, drawn for the simulator: people walking through the room, a
bumped camera, camera clocks that disagree with the odometry's, wheels that lie, a kidnapped
robot.

Each fault draws from its own child stream of the run's seed (:func:`fault_streams`, children
6 and up), so a scenario without fault sections draws exactly what it drew before and gives a
bit-identical recording. The sections are read by :mod:`slacbench.datasets.scenario`; the
simulator applies what these functions return.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import (
    euler_from_rotation,
    rotation_from_euler,
    so3_exp,
    wrap_angle,
)
from slacbench.datasets.scenario import (
    BUMP_AXES,
    KNOCK_ROTATION_DEG,
    KNOCK_TRANSLATION_M,
    BumpConfig,
    ClocksConfig,
    KidnapConfig,
    PeopleConfig,
    RoomConfig,
    ScenarioError,
    WheelsConfig,
)

#: Index of each fault's child stream of ``SeedSequence(seed)``; 0-5 are the simulator's.
STREAM_INDEX = {"people": 6, "bump": 7, "clocks": 8, "wheels": 9, "kidnap": 10}
_N_STREAMS = 12
#: Tries at drawing a free point before the room is declared too full.
_MAX_TRIES = 1000


def fault_streams(seed: int) -> dict[str, np.random.Generator]:
    """One generator per fault, from children 6.. of the seed (the earlier children stay the
    simulator's, so adding faults leaves every existing recording unchanged)."""
    children = np.random.SeedSequence(seed).spawn(_N_STREAMS)
    return {name: np.random.default_rng(children[i]) for name, i in STREAM_INDEX.items()}


def free_point(room: RoomConfig, clearance: float, rng: np.random.Generator
               ) -> NDArray[np.float64]:
    """A point ``(2,)`` (m) in the room at least ``clearance`` m from every wall and box."""
    for _ in range(_MAX_TRIES):
        p = rng.uniform([clearance, clearance],
                        [room.width - clearance, room.depth - clearance])
        if not any(b.x0 - clearance < p[0] < b.x1 + clearance
                   and b.y0 - clearance < p[1] < b.y1 + clearance for b in room.furniture):
            return p
    raise ScenarioError(f"[room] has no free point {clearance:g} m clear of its walls and "
                        f"furniture")


def _segment_clear(room: RoomConfig, a: NDArray[np.float64], b: NDArray[np.float64],
                   clearance: float) -> bool:
    """Whether the straight walk a -> b stays ``clearance`` m clear of every box (sampled
    every 5 cm, finer than any body radius)."""
    if not room.furniture:
        return True
    steps = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / 0.05)) + 1)
    pts = a + np.linspace(0.0, 1.0, steps)[:, None] * (b - a)
    for box in room.furniture:
        inside = ((pts[:, 0] > box.x0 - clearance) & (pts[:, 0] < box.x1 + clearance)
                  & (pts[:, 1] > box.y0 - clearance) & (pts[:, 1] < box.y1 + clearance))
        if inside.any():
            return False
    return True


def person_paths(people: PeopleConfig, room: RoomConfig, n_frames: int, rate: float,
                 rng: np.random.Generator) -> NDArray[np.float64]:
    """Each person's floor position at every frame ``(P, T, 2)`` (m): a constant speed (m/s)
    from ``speed +- speed_spread``, walking straight between random free waypoints whose
    connecting walks clear the furniture by the person's radius."""
    out = np.empty((people.count, n_frames, 2))
    dt = 1.0 / rate
    for p in range(people.count):
        speed = rng.uniform(people.speed - people.speed_spread,
                            people.speed + people.speed_spread)
        here = free_point(room, people.radius, rng)
        goal = _next_waypoint(room, here, people.radius, rng)
        for k in range(n_frames):
            out[p, k] = here
            left = speed * dt
            while left > 0:
                gap = float(np.linalg.norm(goal - here))
                if gap > left:
                    here = here + (goal - here) * (left / gap)
                    break
                here, left = goal, left - gap
                goal = _next_waypoint(room, here, people.radius, rng)
    return out


def person_presence(people: PeopleConfig, n_frames: int, rate: float,
                    rng: np.random.Generator) -> NDArray[np.bool_]:
    """Whether each person is in the room at each frame ``(P, T)``: visits of
    ``visit_s`` s, each taken with probability ``presence``."""
    span = max(1, int(round(people.visit_s * rate)))
    n_visits = -(-n_frames // span)
    taken = rng.random((people.count, n_visits)) < people.presence
    return np.repeat(taken, span, axis=1)[:, :n_frames]


def _next_waypoint(room: RoomConfig, here: NDArray[np.float64], clearance: float,
                   rng: np.random.Generator) -> NDArray[np.float64]:
    for _ in range(_MAX_TRIES):
        goal = free_point(room, clearance, rng)
        if float(np.linalg.norm(goal - here)) > 0.5 and _segment_clear(room, here, goal,
                                                                       clearance):
            return goal
    raise ScenarioError("[people] cannot find a walk clear of the furniture; the room is too "
                        "full for their radius")


def cylinder_silhouette_area(base_px: NDArray[np.float64], top_px: NDArray[np.float64],
                             depth: NDArray[np.float64], radius: float,
                             focal: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Image area (px^2) of an upright cylinder: its axis's image from ``base_px`` to
    ``top_px`` (``(..., 2)`` px, the projections of its bottom and top centres) swept by its
    diameter's image ``2 radius focal / depth`` (px; radius m, depth m along the optical axis
    at its centre, focal px), plus the ends' disc, as a capsule: exact for a camera looking
    horizontally or straight down at a thin cylinder, within the ends' foreshortening between.
    Returns ``(...)`` px^2, at least the disc's area."""
    half_width = radius * np.asarray(focal, dtype=float) / np.asarray(depth, dtype=float)
    length = np.linalg.norm(np.asarray(top_px) - np.asarray(base_px), axis=-1)
    return np.asarray(2.0 * half_width * length + math.pi * half_width**2)


def bump_step(bump: BumpConfig, camera_dim: int, rng: np.random.Generator
              ) -> NDArray[np.float64]:
    """The bump as per-axis steps ``(6,)`` ``[dx, dy, dz (m), droll, dpitch, dyaw (rad)]`` for
    explicit steps, or for a random bump ``(6,)`` ``[translation (m, 3), rotation vector (rad,
    3)]`` (a planar camera: translation in the floor plane and rotation about the vertical).
    """
    if bump.explicit:
        steps = np.array([getattr(bump, k) or 0.0 for k in BUMP_AXES])
        steps[3:] = np.radians(steps[3:])
        return steps
    size_m = KNOCK_TRANSLATION_M if bump.knock else bump.translation_m
    size_rad = math.radians(KNOCK_ROTATION_DEG if bump.knock else bump.rotation_deg)
    if camera_dim == 3:
        heading = rng.uniform(-math.pi, math.pi)
        turn = size_rad * rng.choice([-1.0, 1.0])
        return np.array([size_m * math.cos(heading), size_m * math.sin(heading), 0.0,
                         0.0, 0.0, turn])
    direction = rng.normal(size=3)
    axis = rng.normal(size=3)
    return np.concatenate([size_m * direction / np.linalg.norm(direction),
                           size_rad * axis / np.linalg.norm(axis)])


def bumped_cameras(cameras: NDArray[np.float64], bump: BumpConfig, rng: np.random.Generator
                   ) -> NDArray[np.float64]:
    """The cameras ``(n, d)`` (d = 3 planar ``[x, y, yaw]``, 6 ``[x, y, z, roll, pitch, yaw]``;
    m, rad) after the bump: only camera ``bump.camera`` moves. A random 6-DOF bump moves the
    camera by its translation in the room frame and turns it by its rotation vector in the
    room frame about its own centre."""
    d = cameras.shape[1]
    step = bump_step(bump, d, rng)
    after = cameras.copy()
    k = bump.camera
    if d == 3:
        after[k] = cameras[k] + step[[0, 1, 5]]
        after[k, 2] = wrap_angle(after[k, 2])
    elif bump.explicit:
        after[k] = cameras[k] + step
        after[k, 3:] = wrap_angle(after[k, 3:])
    else:
        rot = so3_exp(step[3:]) @ rotation_from_euler(cameras[k, 3:])
        after[k, :3] = cameras[k, :3] + step[:3]
        after[k, 3:] = euler_from_rotation(rot)
    return after


def camera_track(before: NDArray[np.float64], after: NDArray[np.float64],
                 timestamps: NDArray[np.float64], time_s: float) -> NDArray[np.float64]:
    """Every camera's pose at every frame ``(T, n, d)``: ``before`` ``(n, d)`` until
    ``time_s`` (s, odometry clock), ``after`` from the first frame at or past it."""
    moved = timestamps >= time_s
    return np.where(moved[:, None, None], after[None], before[None])


def stamp_times(timestamps: NDArray[np.float64], clocks: ClocksConfig, n: int,
                rng: np.random.Generator
                ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """When each camera really took the frame filed under each stamp: ``(T, n)`` s in the
    odometry's clock, ``timestamps[k] - offset + jitter``; which camera frames are dropped
    ``(T, n)``; and the offsets ``(n,)`` s (camera clock minus odometry clock)."""
    offsets = np.array(clocks.offsets(n), dtype=float)
    jitter = rng.normal(0.0, clocks.jitter_s, size=(timestamps.size, n))
    dropped = rng.random((timestamps.size, n)) < clocks.drop_probability
    return timestamps[:, None] - offsets[None, :] + jitter, dropped, offsets


def positions_at(truth: NDArray[np.float64], timestamps: NDArray[np.float64],
                 times: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The robot's floor position ``(..., 2)`` (m) at ``times`` (``(...)`` s), linearly
    interpolated between the true poses ``(T, 3)`` at ``timestamps`` ``(T,)``, and whether each
    time lies within the recording (outside it the camera saw a robot not recorded)."""
    flat = times.ravel()
    xy = np.column_stack([np.interp(flat, timestamps, truth[:, j]) for j in (0, 1)])
    inside = (flat >= timestamps[0]) & (flat <= timestamps[-1])
    return xy.reshape(*times.shape, 2), inside.reshape(times.shape)


def wheel_factors(wheels: WheelsConfig, scale_error: float) -> NDArray[np.float64]:
    """The systematic odometry scale ``(2,)``: measured over true translation and rotation."""
    return np.array([1.0 + scale_error, 1.0 / (1.0 + wheels.wheelbase_error)])


def slip_odometry(measured: NDArray[np.float64], wheels: WheelsConfig, rate: float,
                  rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Odometry increments ``(T, 3)`` (m, m, rad) with slip events: Poisson at
    ``slip_rate_per_min``, each ``slip_duration_s`` long, in which translation reads a
    uniform fraction of what it would and rotation gains Gaussian noise. Returns the
    increments and which frames slipped ``(T,)``."""
    n_frames = measured.shape[0]
    slipping = np.zeros(n_frames, dtype=bool)
    out = measured.copy()
    duration = n_frames / rate
    n_events = int(rng.poisson(wheels.slip_rate_per_min * duration / 60.0))
    span = max(1, int(round(wheels.slip_duration_s * rate)))
    sigma = math.radians(wheels.slip_rotation_sigma_deg)
    for start in np.sort(rng.integers(1, max(2, n_frames), size=n_events)):
        frames = np.arange(start, min(start + span, n_frames))
        fraction = rng.uniform(wheels.slip_translation_min, wheels.slip_translation_max)
        out[frames, :2] *= fraction
        out[frames, 2] += rng.normal(0.0, sigma, size=frames.size)
        slipping[frames] = True
    return out, slipping


def kidnap_pose(kidnap: KidnapConfig, room: RoomConfig, clearance: float,
                rng: np.random.Generator) -> NDArray[np.float64]:
    """Where the robot is put down ``(3,)`` (m, m, rad): the section's pose, or a random free
    pose ``clearance`` m clear of walls and furniture with a uniform heading."""
    if kidnap.x is not None and kidnap.y is not None and kidnap.yaw_deg is not None:
        return np.array([kidnap.x, kidnap.y, math.radians(kidnap.yaw_deg)])
    xy = free_point(room, clearance, rng)
    return np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])


__all__ = ["STREAM_INDEX", "bump_step", "bumped_cameras", "camera_track",
           "cylinder_silhouette_area", "fault_streams", "free_point", "kidnap_pose",
           "person_paths", "person_presence", "positions_at", "slip_odometry", "stamp_times", "wheel_factors"]
