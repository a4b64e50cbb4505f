"""Scenario configs: frozen dataclasses read from TOML files in ``datasets/scenarios/``.

A scenario names a room, the robot's path, odometry and camera noise, camera mounts and how
roughly the cameras were hand-measured. ``load_scenario(name_or_path)`` accepts a built-in
name (``paper-3cam``) or the path of a user's own TOML file.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from slacbench.core.config import Config, build_section
from slacbench.core.errors import InputError
from slacbench.core.models import LensIntrinsics
from slacbench.core.resources import check_memory
from slacbench.core.settings import Settings, field_specs, setting
from slacbench.core.tomlfile import read_toml

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

class ScenarioError(InputError):
    """A scenario file is missing, malformed or has an invalid value."""


class SectionSettings(Settings):
    """A config section whose fields are declared once (:func:`~slacbench.core.settings.setting`:
    type, unit, default, bounds, doc). A value that breaks its declaration raises the class's
    ``settings_error`` in one line naming the section (its ``toml_table``: ``[robot] speed must
    be in (0, 10], got 20.0``), said as :func:`_breach` says it; :meth:`_check` holds the rules
    between fields."""

    settings_error: ClassVar[type[InputError]] = ScenarioError

    def _reworded(self, message: str) -> str:
        return _breach(self, message)


def _breach(config: Any, message: str) -> str:
    """The settings framework's ``message`` for a field's value out of its bounds, said as this
    project's scenario errors say it: ``z must be positive (m), got -1``, ``pitch_deg 95 deg
    must lie within [-90, 90] deg``. A value of the wrong type or not finite keeps the message."""
    name = message.split(" ", 1)[0]
    spec = next((s for s in field_specs(type(config)) if s.name == name), None)
    value = getattr(config, name, None)
    if (spec is None or spec.sequence or isinstance(value, bool)
            or not isinstance(value, int | float) or not -1e308 < value < 1e308
            or (spec.kind == "int" and not float(value).is_integer())):
        return message  # not a finite number of the field's type
    d = spec.setting
    unit = f" {d.unit}" if d.unit not in ("", "1") else ""
    if d.low == 0 and d.high is None:
        sign = "be positive" if d.low_open else "not be negative"
        return f"{name} must {sign}{f' ({d.unit})' if unit else ''}, got {value:g}"
    if d.low == 0 and d.low_open and d.high is not None:
        most = "below" if d.high_open else "at most"
        return f"{name} {value:g}{unit} must be positive and {most} {d.high:g}{unit}"
    if d.low is not None and d.high is not None:
        return f"{name} {value:g}{unit} must lie within {d.requirement()[3:]}{unit}"
    return f"{name} {value:g}{unit} must be {d.requirement()}{unit}"


#: How far (m) past a wall a mount or a box may sit and still count as on it (round-off).
_ON_WALL = 1e-9


@dataclass(frozen=True)
class Box(SectionSettings):
    """An axis-aligned obstacle (furniture) on the floor: corners in m, and its height (m)."""

    toml_table: ClassVar[str] = "room.furniture"

    x0: float = setting(unit="m", doc="west edge")
    y0: float = setting(unit="m", doc="south edge")
    x1: float = setting(unit="m", doc="east edge (> x0)")
    y1: float = setting(unit="m", doc="north edge (> y0)")
    height: float = setting(0.75, unit="m", low=0, low_open=True, doc="height above the floor")

    def _check(self) -> None:
        if not (self.x1 > self.x0 and self.y1 > self.y0):
            raise ScenarioError("furniture box needs x1 > x0 and y1 > y0")


@dataclass(frozen=True)
class RoomConfig(SectionSettings):
    """Rectangular room ``[0, width] x [0, depth]`` (m) with optional furniture."""

    toml_table: ClassVar[str] = "room"

    width: float = setting(8.0, unit="m", low=0, low_open=True, doc="extent along x")
    depth: float = setting(6.0, unit="m", low=0, low_open=True, doc="extent along y")
    wall_height: float = setting(2.5, unit="m", low=0, low_open=True,
                                 doc="height of the walls (and ceiling)")
    furniture: tuple[Box, ...] = setting((), doc="boxes on the floor: tables {x0, y0, x1, y1, "
                                                 "height}")

    def _check(self) -> None:
        object.__setattr__(self, "furniture", tuple(self.furniture))
        for i, b in enumerate(self.furniture):
            if not isinstance(b, Box):
                raise ScenarioError(f"[room] furniture[{i}] must be a box, got {b!r}")
            if not (b.x0 >= -_ON_WALL and b.y0 >= -_ON_WALL and b.x1 <= self.width + _ON_WALL
                    and b.y1 <= self.depth + _ON_WALL):
                raise ScenarioError(
                    f"[room] furniture[{i}] spans x {b.x0:g}..{b.x1:g}, y {b.y0:g}..{b.y1:g} m: "
                    f"outside the {self.width:g} x {self.depth:g} m room")
            if b.height > self.wall_height:
                raise ScenarioError(f"[room] furniture[{i}] height {b.height:g} m is above the "
                                    f"walls ({self.wall_height:g} m)")


#: Fastest robot drive accepted (m/s): 36 km/h, beyond any robot that drives among room
#: cameras (a Pioneer 3-DX tops out at 1.2 m/s, a Clearpath Jackal at 2 m/s).
MAX_ROBOT_SPEED = 10.0
#: Fastest turn accepted (rad/s): one turn a second (a Pioneer 3-DX turns at most 300 deg/s).
MAX_TURN_RATE = 2.0 * math.pi
#: Highest frame rate accepted (Hz): cameras and wheel odometry of a harness this size run at
#: 5-100 Hz; a kilohertz already means a million frames in 17 minutes.
MAX_FRAME_RATE = 1000.0
#: The robot's path types.
ALL_PATHS = ("loop", "lawnmower", "waypoints", "custom")
#: The [robot] keys that shape only some paths, and the paths they shape.
PATH_KEYS: dict[str, tuple[str, ...]] = {
    "margin": ("loop", "lawnmower", "waypoints"),
    "lane_spacing": ("lawnmower",),
    "waypoints": ("custom",),
}


@dataclass(frozen=True)
class RobotConfig(SectionSettings):
    """The robot's drive: path kind, speed (m/s), duration (s), frame rate (Hz).

    path: ``loop`` (laps of a rounded rectangle inset by ``margin`` m), ``lawnmower`` (lanes
    ``lane_spacing`` m apart), ``waypoints`` (random points, drawn from the seed) or ``custom``
    (the ``waypoints`` list, in m). detected_point_height: height of the point the cameras
    detect (the blob centroid) above the floor (m). A key of another path than ``path``
    (:data:`PATH_KEYS`) is refused unless it keeps its default.
    """

    toml_table: ClassVar[str] = "robot"

    path: str = setting("loop", choices=ALL_PATHS, doc="the drive's shape")
    speed: float = setting(0.4, unit="m/s", low=0, low_open=True, high=MAX_ROBOT_SPEED,
                           doc="constant driving speed")
    duration: float = setting(60.0, unit="s", low=0, low_open=True, doc="length of the drive")
    rate: float = setting(5.0, unit="Hz", low=0, low_open=True, high=MAX_FRAME_RATE,
                          doc="frame rate of odometry and cameras")
    margin: float = setting(1.5, unit="m", low=0,
                            doc="distance of the path from the walls (loop, lawnmower, waypoints)")
    lane_spacing: float = setting(1.0, unit="m", low=0, low_open=True,
                                  doc="distance between lawnmower lanes")
    max_turn_rate: float = setting(0.8, unit="rad/s", low=0, low_open=True, high=MAX_TURN_RATE,
                                   doc="fastest turn of the path follower")
    waypoints: tuple[tuple[float, float], ...] = setting(
        (), unit="m", doc="the custom path's points, [x, y] pairs")
    radius: float = setting(0.25, unit="m", low=0, low_open=True, doc="the robot's body radius")
    body_height: float = setting(0.5, unit="m", low=0, low_open=True, doc="the body's height")
    detected_point_height: float = setting(
        0.25, unit="m", doc="height of the point cameras detect (0..body_height)")

    def _check(self) -> None:
        if not 0.0 <= self.detected_point_height <= self.body_height:
            raise ScenarioError(f"[robot] detected_point_height {self.detected_point_height:g} m "
                                f"must be on the robot's body (0..body_height "
                                f"{self.body_height:g} m)")
        if not all(math.isfinite(v) for p in self.waypoints for v in p):
            raise ScenarioError("[robot] waypoints must be finite")
        object.__setattr__(self, "waypoints", tuple(self.waypoints))
        self._check_path_keys()
        if self.path == "custom" and len(self.waypoints) < 2:
            raise ScenarioError("a custom path needs at least two waypoints")
        if self.path != "custom" and self.margin < self.radius:
            raise ScenarioError(f"[robot] margin {self.margin:g} m puts the {self.path} path's "
                                f"waypoints closer to the walls than the robot's radius "
                                f"({self.radius:g} m)")

    def _check_path_keys(self) -> None:
        """Refuse a key the path ignores (a lawnmower's lane_spacing on a loop): it would be
        dropped without a word. Keys at their default are taken as not given."""
        for f in fields(self):
            paths = PATH_KEYS.get(f.name)
            if paths and self.path not in paths and getattr(self, f.name) != f.default:
                raise ScenarioError(f"[robot] key {f.name} applies to path type "
                                    f"{' or '.join(paths)}, not {self.path}")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration * self.rate)) + 1


@dataclass(frozen=True)
class OdometryConfig(SectionSettings):
    """True odometry noise of the simulated robot (std grows with motion, see OdometryNoise),
    plus a systematic wheel-scale error (fraction; 0.02 = odometry reads 2 % long)."""

    toml_table: ClassVar[str] = "odometry"

    trans_floor: float = setting(0.002, unit="m", low=0, low_open=True,
                                 doc="translation std of a step of no motion")
    trans_per_m: float = setting(0.05, unit="m/m", low=0, doc="translation std per m driven")
    rot_floor: float = setting(0.002, unit="rad", low=0, low_open=True,
                               doc="rotation std of a step of no motion")
    rot_per_rad: float = setting(0.05, unit="rad/rad", low=0, doc="rotation std per rad turned")
    rot_per_m: float = setting(0.02, unit="rad/m", low=0, doc="rotation std per m driven")
    wheel_scale_error: float = setting(0.0, unit="1", low=-0.5, high=0.5, low_open=True,
                                       high_open=True,
                                       doc="systematic translation scale error (0.02: 2 % long)")


#: Height (m above the floor) of a planar mount that gives no ``mount_height``.
DEFAULT_MOUNT_HEIGHT = 1.2
#: A mount's keys of the 6-DOF pose; ``yaw_deg`` is shared with the planar camera.
POSE6_KEYS = ("z", "roll_deg", "pitch_deg")
#: A mount's own lens keys, each overriding the shared ``[cameras]`` value for that camera.
LENS_KEYS = ("f", "fx", "fy", "cx", "cy", "width", "height", "k1", "k2", "p1", "p2", "k3")
_BOTH_HEIGHTS = ("[cameras.mounts] give z (a 6-DOF camera's height) or mount_height (a planar "
                 "camera's), not both")
#: Largest image side accepted (px): the largest camera sensors are about 14,000 px wide.
MAX_IMAGE_SIDE = 65536


def _distortion(doc: str, default: float | None) -> Any:
    """An OpenCV distortion coefficient; its bound (and that the lens does not fold back) is
    the lens's own check (LensIntrinsics)."""
    return setting(default, unit="1", doc=doc)


@dataclass(frozen=True)
class CameraMount(SectionSettings):
    """One camera: its pose in the room and, optionally, its own lens.

    Planar (the paper's camera, looking horizontally): x, y (m), yaw_deg and mount_height (m
    above the floor). 6-DOF: x, y, z (m, z above the floor, in place of mount_height), roll_deg,
    pitch_deg and yaw_deg (deg; ``R = Rz(yaw) Ry(pitch) Rx(roll)``, positive pitch looks down,
    pitch within [-90, 90]); an omitted roll or pitch is 0. Lens keys (``f`` sets fx and fy;
    fx, fy, cx, cy px; width, height px; k1 k2 p1 p2 k3 OpenCV's distortion) override the
    shared ``[cameras]`` value for this camera; None: not given. A mount that gives z or
    roll/pitch or any lens key makes its scenario 6-DOF (:attr:`CamerasConfig.six_dof`). A
    mount with z carries that height in mount_height too, so every reader of mount_height
    (placement checks, sight lines) sees the camera's height.
    """

    toml_table: ClassVar[str] = "cameras.mounts"

    x: float = setting(unit="m", doc="position on the floor plan")
    y: float = setting(unit="m", doc="position on the floor plan")
    yaw_deg: float = setting(unit="deg", low=-360, high=360,
                             doc="heading of the optical axis, from x toward y")
    mount_height: float = setting(DEFAULT_MOUNT_HEIGHT, unit="m", low=0, low_open=True,
                                  doc="planar camera: height above the floor (not with z)")
    z: float | None = setting(None, unit="m", low=0, low_open=True,
                              doc="6-DOF camera: height of its centre above the floor")
    roll_deg: float | None = setting(None, unit="deg", low=-180, high=180,
                                     doc="turn of the image about the optical axis")
    pitch_deg: float | None = setting(None, unit="deg", low=-90, high=90,
                                      doc="tilt of the optical axis, positive looking down")
    # The lens keys' bounds are the lens's own (LensIntrinsics), checked with the shared ones.
    f: float | None = setting(None, unit="px", doc="both focal lengths (> 0)")
    fx: float | None = setting(None, unit="px", doc="horizontal focal length (> 0)")
    fy: float | None = setting(None, unit="px", doc="vertical focal length (> 0)")
    cx: float | None = setting(None, unit="px", doc="principal point, inside the image")
    cy: float | None = setting(None, unit="px", doc="principal point, inside the image")
    width: int | None = setting(None, unit="px", low=1, high=MAX_IMAGE_SIDE, doc="image width")
    height: int | None = setting(None, unit="px", low=1, high=MAX_IMAGE_SIDE,
                                 doc="image height")
    k1: float | None = _distortion("radial distortion (r^2)", None)
    k2: float | None = _distortion("radial distortion (r^4)", None)
    p1: float | None = _distortion("tangential distortion", None)
    p2: float | None = _distortion("tangential distortion", None)
    k3: float | None = _distortion("radial distortion (r^6)", None)

    def _check(self) -> None:
        if self.z is not None:
            # The default stands for "not given"; a file giving both keys is refused when read.
            if self.mount_height not in (DEFAULT_MOUNT_HEIGHT, self.z):
                raise ScenarioError(_BOTH_HEIGHTS)
            object.__setattr__(self, "mount_height", self.z)
        if self.f is not None and (self.fx is not None or self.fy is not None):
            raise ScenarioError("[cameras.mounts] give f (both focal lengths) or fx and fy, "
                                "not both")

    @property
    def six_dof(self) -> bool:
        """Whether this mount gives a key the planar camera lacks (6-DOF pose or own lens)."""
        return any(getattr(self, name) is not None for name in POSE6_KEYS + LENS_KEYS)

    @property
    def pose6(self) -> tuple[float, float, float, float, float, float]:
        """The 6-DOF pose ``[x, y, z, roll, pitch, yaw]`` (m, rad); a planar mount is level at
        its mount_height."""
        return (self.x, self.y, self.mount_height, math.radians(self.roll_deg or 0.0),
                math.radians(self.pitch_deg or 0.0), math.radians(self.yaw_deg))


def check_pinhole(where: str, fx: float, fy: float, cx: float, cy: float, skew: float,
                  width: int, height: int, error: type[InputError] = ScenarioError) -> None:
    """Refuse a pinhole no camera has, in one line starting with ``where``: the principal
    point outside the image (``0 <= cx <= width``, ``0 <= cy <= height``) or a skew of a
    focal length or more (pixel axes under 45 deg apart). With a positive focal length and the
    principal point inside the image, the field of view is below 180 deg on every side."""
    for name, focal in (("fx", fx), ("fy", fy)):
        if not focal > 0:
            raise error(f"{where} {name} must be positive (px), got {focal:g}")
    for name, c, side, size in (("cx", cx, "width", width), ("cy", cy, "height", height)):
        if not 0.0 <= c <= size:
            raise error(f"{where} {name} {c:g} px puts the principal point outside the "
                                f"image (0..{side} {size} px)")
    if abs(skew) >= fx:
        raise error(f"{where} skew {skew:g} px is a focal length (fx {fx:g} px) or more: "
                            "no sensor's pixel axes are that far from square")


@dataclass(frozen=True)
class CamerasConfig(SectionSettings):
    """Shared intrinsics (px), detection noise (px), miss and outlier rates, and the mounts.

    fx, fy (px) default to f; k1 k2 p1 p2 k3 are OpenCV's distortion coefficients (0: none).
    A mount's own lens keys override these for that camera (:meth:`lens`).
    """

    toml_table: ClassVar[str] = "cameras"

    f: float = setting(400.0, unit="px", low=0, low_open=True, doc="focal length (fx and fy)")
    skew: float = setting(0.0, unit="px", doc="skew of the pixel axes (K[0, 1])")
    cx: float = setting(320.0, unit="px", doc="principal point, inside the image")
    cy: float = setting(240.0, unit="px", doc="principal point, inside the image")
    width: int = setting(640, unit="px", low=1, high=MAX_IMAGE_SIDE, doc="image width")
    height: int = setting(480, unit="px", low=1, high=MAX_IMAGE_SIDE, doc="image height")
    pixel_sigma: float = setting(2.0, unit="px", low=0, low_open=True,
                                 doc="std of a detection's pixel noise")
    miss_probability: float = setting(0.05, unit="1", low=0, high=1, high_open=True,
                                      doc="chance a camera frame misses the robot")
    outlier_probability: float = setting(0.0, unit="1", low=0, high=1, high_open=True,
                                         doc="chance a detection is anywhere in the image")
    mounts: tuple[CameraMount, ...] = setting((), doc="the cameras: tables of mount keys")
    fx: float | None = setting(None, unit="px", doc="horizontal focal length (default f; > 0)")
    fy: float | None = setting(None, unit="px", doc="vertical focal length (default f; > 0)")
    k1: float = _distortion("radial distortion (r^2)", 0.0)
    k2: float = _distortion("radial distortion (r^4)", 0.0)
    p1: float = _distortion("tangential distortion", 0.0)
    p2: float = _distortion("tangential distortion", 0.0)
    k3: float = _distortion("radial distortion (r^6)", 0.0)

    def _check(self) -> None:
        object.__setattr__(self, "mounts", tuple(self.mounts))
        for i, m in enumerate(self.mounts):
            if not isinstance(m, CameraMount):
                raise ScenarioError(f"[cameras] mounts[{i}] must be a camera mount, got {m!r}")
        for v in (self.focal_x, self.focal_y):
            if not v > 0:  # f's bound holds for fx and fy given in its place
                raise ScenarioError(f"[cameras] fx and fy must be positive (px), got {v:g}")
        shared = self.lens_values()
        check_pinhole("[cameras]", **{k: shared[k] for k in _PINHOLE})
        if self.pixel_sigma >= min(self.width, self.height):
            raise ScenarioError(f"[cameras] pixel_sigma {self.pixel_sigma:g} px is as large as "
                                f"the image ({self.width} x {self.height} px): no detector")
        for i in range(len(self.mounts)):
            own = self.lens_values(i)
            check_pinhole(f"[cameras] mounts[{i}]", **{k: own[k] for k in _PINHOLE})
        if self._beyond_planar:
            # LensIntrinsics refuses what no lens is (e.g. distortion that folds back).
            try:
                self.lens()
            except InputError as exc:
                raise ScenarioError(f"[cameras] {exc}") from None
            for i in range(len(self.mounts)):
                try:
                    self.lens(i)
                except InputError as exc:
                    raise ScenarioError(f"[cameras] mounts[{i}] {exc}") from None

    @property
    def six_dof(self) -> bool:
        """The 6-DOF rule: a scenario's cameras are 6-DOF when any mount gives z, roll_deg,
        pitch_deg or a lens key of its own, or the shared lens is one the planar camera lacks
        (fx != fy, or a distortion coefficient not zero); then every camera is simulated through
        the 6-DOF model, a planar mount as a level camera at its mount_height. A scenario
        without cameras is not 6-DOF."""
        return bool(self.mounts) and self._beyond_planar

    @property
    def _beyond_planar(self) -> bool:
        shared_planar = (self.focal_x == self.focal_y
                         and not any((self.k1, self.k2, self.p1, self.p2, self.k3)))
        return not shared_planar or any(m.six_dof for m in self.mounts)

    @property
    def focal_x(self) -> float:
        """The shared horizontal focal length (px): fx, or f when fx is not given."""
        return self.f if self.fx is None else self.fx

    @property
    def focal_y(self) -> float:
        """The shared vertical focal length (px): fy, or f when fy is not given."""
        return self.f if self.fy is None else self.fy

    def lens_values(self, k: int | None = None) -> dict[str, Any]:
        """The lens of camera ``k`` (its mount's lens keys over the shared values), or the
        shared lens when k is None, as :class:`LensIntrinsics`' keyword arguments."""
        shared: dict[str, Any] = {
            "fx": self.focal_x, "fy": self.focal_y, "cx": self.cx, "cy": self.cy,
            "skew": self.skew, "width": self.width, "height": self.height, "k1": self.k1,
            "k2": self.k2, "p1": self.p1, "p2": self.p2, "k3": self.k3}
        if k is not None:
            m = self.mounts[k]
            if m.f is not None:
                shared["fx"] = shared["fy"] = m.f
            for name in LENS_KEYS[1:]:  # f, first, was applied above
                if getattr(m, name) is not None:
                    shared[name] = getattr(m, name)
        return shared

    def lens(self, k: int | None = None) -> LensIntrinsics:
        """The lens of camera ``k`` (:meth:`lens_values`), or the shared lens when k is None.
        Raises InputError for a lens no camera has."""
        return _lens(**self.lens_values(k))


#: The lens values a pinhole check reads.
_PINHOLE = ("fx", "fy", "cx", "cy", "skew", "width", "height")


@functools.lru_cache(maxsize=1024)
def _lens(**values: Any) -> LensIntrinsics:
    """A validated lens, built once per set of values: its fold and folding checks cost about a
    millisecond, and every camera of a rig usually shares one lens."""
    return LensIntrinsics(**values)


@dataclass(frozen=True)
class PriorConfig(SectionSettings):
    """How well things are known beforehand (1-sigma): robot start (m, deg) and the
    hand-measured cameras (m, deg). camera_sigma_z (m, height) and camera_sigma_tilt_deg (roll
    and pitch, each) apply to 6-DOF cameras only. odometry_scale_sigma and
    odometry_rotation_scale_sigma (fractions): how far the wheels' scale on translation and on
    rotation may be from 1; time_offset_sigma_s (s): how far a camera's clock may be from the
    odometry's. Estimators that calibrate the wheels or the clocks start from these."""

    toml_table: ClassVar[str] = "prior"

    robot_sigma_xy: float = setting(0.05, unit="m", low=0, low_open=True,
                                    doc="the robot's start, x and y")
    robot_sigma_yaw_deg: float = setting(2.0, unit="deg", low=0, low_open=True, high=180,
                                         doc="the robot's start heading")
    camera_sigma_xy: float = setting(0.5, unit="m", low=0, low_open=True,
                                     doc="a hand-measured camera's x and y")
    camera_sigma_yaw_deg: float = setting(10.0, unit="deg", low=0, low_open=True, high=180,
                                          doc="a hand-measured camera's yaw")
    camera_sigma_z: float = setting(0.1, unit="m", low=0, low_open=True,
                                    doc="a 6-DOF camera's height")
    camera_sigma_tilt_deg: float = setting(5.0, unit="deg", low=0, low_open=True, high=180,
                                           doc="a 6-DOF camera's roll and pitch, each")
    odometry_scale_sigma: float = setting(0.05, unit="1", low=0, low_open=True,
                                          doc="the wheels' translation scale about 1")
    odometry_rotation_scale_sigma: float = setting(0.05, unit="1", low=0, low_open=True,
                                                   doc="the wheels' rotation scale about 1")
    time_offset_sigma_s: float = setting(0.1, unit="s", low=0, low_open=True,
                                         doc="a camera's clock against the odometry's")


@dataclass(frozen=True)
class BeaconsConfig(SectionSettings):
    """Range beacons at fixed positions (m) and the robot's ranging radio.

    Each frame, each beacon within ``max_range`` m answers with probability ``rate``; a
    measured range is ``scale * distance + offset + N(0, sigma^2)``. The beacons are
    surveyed to ``prior_sigma`` m (1-sigma); ``calibration_groups`` says what estimators
    calibrate: 0 nothing, 1 one (scale, offset) shared by all beacons, or one per beacon.
    """

    toml_table: ClassVar[str] = "beacons"

    positions: tuple[tuple[float, float], ...] = setting((), unit="m",
                                                          doc="the beacons, [x, y] pairs")
    sigma: float = setting(0.1, unit="m", low=0, low_open=True, doc="std of a range")
    scale: float = setting(1.0, unit="1", low=0, low_open=True, doc="the radio's range scale")
    offset: float = setting(0.0, unit="m", doc="the radio's range offset")
    rate: float = setting(0.5, unit="1", low=0, low_open=True, high=1,
                          doc="chance a beacon in range answers a frame")
    max_range: float = setting(30.0, unit="m", low=0, low_open=True, doc="farthest answer")
    prior_sigma: float = setting(1.0, unit="m", low=0, low_open=True,
                                 doc="how well the beacons are surveyed")
    calibration_groups: int = setting(1, doc="0, 1 or the number of beacons")
    scale_prior_sigma: float = setting(0.05, unit="1", low=0, low_open=True,
                                       doc="the scale's prior about 1")
    offset_prior_sigma: float = setting(0.2, unit="m", low=0, low_open=True,
                                        doc="the offset's prior about 0")

    def _check(self) -> None:
        if not all(math.isfinite(v) for p in self.positions for v in p):
            raise ScenarioError("[beacons] positions must be finite")
        if len(set(self.positions)) != len(self.positions):
            raise ScenarioError(f"[beacons] two beacons share one position: {list(self.positions)}")
        if self.calibration_groups not in (0, 1, len(self.positions)):
            raise ScenarioError("calibration_groups must be 0, 1 or the number of beacons")


#: Fastest person accepted (m/s): a sprinter's 10 m/s.
MAX_PERSON_SPEED = 10.0



#: The most people a scenario may hold (``[people] count``).
MAX_PEOPLE = 200
#: The longest step a bumped camera may take (m): a knock moves a camera by centimetres to
#: decimetres; metres is a camera taken down and mounted elsewhere.
MAX_BUMP_M = 5.0

@dataclass(frozen=True)
class PeopleConfig(SectionSettings):
    """Pedestrians walking through the room (off with count 0): ``count`` people, each at its
    own constant speed drawn from ``speed`` +- ``speed_spread`` (m/s, uniform), upright
    cylinders of ``radius`` m and ``height`` m, walking straight between random waypoints in
    the free room (drawn from the seed, clear of furniture by their radius). A person is in
    the room on visits of ``visit_s`` s, each taken with probability ``presence`` (1: always
    there); away, they are seen by no camera."""

    toml_table: ClassVar[str] = "people"

    # a crowd of 200 already fills a large hall; beyond it the per-person arrays run to GiB
    count: int = setting(0, low=0, high=MAX_PEOPLE, doc="people in the room (0: none)")
    speed: float = setting(1.0, unit="m/s", low=0, low_open=True, high=MAX_PERSON_SPEED,
                           doc="mean walking speed")
    speed_spread: float = setting(0.3, unit="m/s", low=0,
                                  doc="each person's speed is speed +- this (below speed)")
    radius: float = setting(0.25, unit="m", low=0, low_open=True, doc="a person's radius")
    height: float = setting(1.7, unit="m", low=0, low_open=True, doc="a person's height")
    presence: float = setting(1.0, unit="1", low=0, low_open=True, high=1,
                              doc="chance a person is in the room on a visit")
    visit_s: float = setting(10.0, unit="s", low=0, low_open=True, doc="length of a visit")

    def _check(self) -> None:
        if not self.speed_spread < self.speed:
            raise ScenarioError(f"[people] speed_spread must lie in [0, speed {self.speed:g}) "
                                f"m/s, got {self.speed_spread}")

    @property
    def enabled(self) -> bool:
        return self.count > 0


#: The ``knock`` preset of [bump]: a camera knocked hard, translation (m) and rotation (deg).
KNOCK_TRANSLATION_M, KNOCK_ROTATION_DEG = 0.3, 20.0
#: [bump]'s explicit per-axis keys (m, deg), in the 6-DOF parameter order.
BUMP_AXES = ("dx", "dy", "dz", "droll_deg", "dpitch_deg", "dyaw_deg")


@dataclass(frozen=True)
class BumpConfig(SectionSettings):
    """A camera bumped at ``time_s`` (s; None: halfway through the drive): its extrinsics jump
    and stay. Either a random direction (drawn from the seed) of ``translation_m`` m and a
    random rotation axis of ``rotation_deg`` deg (a planar camera moves in x, y and turns in
    yaw), or ``knock`` (a large bump: 0.3 m and 20 deg), or explicit per-axis steps dx, dy, dz
    (m) and droll_deg, dpitch_deg, dyaw_deg (deg; a planar camera takes dx, dy, dyaw_deg)."""

    toml_table: ClassVar[str] = "bump"

    camera: int = setting(0, low=0, doc="index of the bumped camera")
    time_s: float | None = setting(None, unit="s", low=0, low_open=True,
                                   doc="when (none: halfway through the drive)")
    translation_m: float = setting(0.0, unit="m", low=0, high=MAX_BUMP_M,
                                   doc="a random step of this length")
    rotation_deg: float = setting(0.0, unit="deg", low=0, high=180,
                                  doc="a random turn of this angle")
    knock: bool = setting(False, doc="a large bump: 0.3 m and 20 deg")
    dx: float | None = setting(None, unit="m", low=-MAX_BUMP_M, high=MAX_BUMP_M,
                                  doc="explicit step along x")
    dy: float | None = setting(None, unit="m", low=-MAX_BUMP_M, high=MAX_BUMP_M,
                                  doc="explicit step along y")
    dz: float | None = setting(None, unit="m", low=-MAX_BUMP_M, high=MAX_BUMP_M,
                                  doc="explicit step along z (6-DOF)")
    droll_deg: float | None = setting(None, unit="deg", low=-180, high=180,
                                      doc="explicit roll step (6-DOF)")
    dpitch_deg: float | None = setting(None, unit="deg", low=-180, high=180,
                                      doc="explicit pitch step (6-DOF)")
    dyaw_deg: float | None = setting(None, unit="deg", low=-180, high=180,
                                      doc="explicit yaw step")

    def _check(self) -> None:
        random_size = self.translation_m > 0 or self.rotation_deg > 0
        if sum((random_size, self.knock, self.explicit)) > 1:
            raise ScenarioError("[bump] give translation_m/rotation_deg, knock or the per-axis "
                                "steps (dx ... dyaw_deg), only one of them")

    @property
    def explicit(self) -> bool:
        """Whether the bump gives its per-axis steps."""
        return any(getattr(self, name) is not None for name in BUMP_AXES)

    @property
    def enabled(self) -> bool:
        return (self.translation_m > 0 or self.rotation_deg > 0 or self.knock
                or any(getattr(self, name) for name in BUMP_AXES))


#: Largest clock offset accepted (s): beyond, cameras and odometry are not one recording.
MAX_CLOCK_OFFSET_S = 5.0


@dataclass(frozen=True)
class ClocksConfig(SectionSettings):
    """Each camera's clock against the odometry's: offset_s (s, camera minus odometry; one
    value for every camera or a list, one per camera), jitter_s (s, std of each frame's stamp
    error) and drop_probability (each camera frame lost independently)."""

    toml_table: ClassVar[str] = "clocks"

    offset_s: float | tuple[float, ...] = setting(
        0.0, unit="s", doc="camera minus odometry clock, one for all or one per camera (|.| <= 5)")
    jitter_s: float = setting(0.0, unit="s", low=0, doc="std of each frame's stamp error")
    drop_probability: float = setting(0.0, unit="1", low=0, high=1, high_open=True,
                                      doc="chance a camera frame is lost")

    def _check(self) -> None:
        values = self.offset_s if isinstance(self.offset_s, list | tuple) else (self.offset_s,)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ScenarioError(f"[clocks] offset_s must be a number of seconds or a list of "
                                    f"them, got {self.offset_s!r}")
            if abs(v) > MAX_CLOCK_OFFSET_S:
                raise ScenarioError(f"[clocks] offset_s {v:g} s is beyond 5 s: not a clock "
                                    f"offset")
        if isinstance(self.offset_s, list | tuple):
            object.__setattr__(self, "offset_s", tuple(float(v) for v in self.offset_s))
        else:
            object.__setattr__(self, "offset_s", float(self.offset_s))

    def offsets(self, n: int) -> tuple[float, ...]:
        """Each of ``n`` cameras' offset (s)."""
        if isinstance(self.offset_s, tuple):
            return self.offset_s
        return (self.offset_s,) * n

    @property
    def enabled(self) -> bool:
        return bool(any(self.offsets(1)) or self.jitter_s or self.drop_probability)


def _fraction_error(doc: str) -> Any:
    return setting(0.0, unit="1", low=-0.5, high=0.5, low_open=True, high_open=True, doc=doc)


@dataclass(frozen=True)
class WheelsConfig(SectionSettings):
    """Systematic and bursty odometry errors. scale_error: fraction on translation (0.02 reads
    2 % long; the same as [odometry] wheel_scale_error, give one of them); wheelbase_error:
    fraction, the reported rotation is the true one divided by 1 + wheelbase_error. Slips:
    events at slip_rate_per_min (Poisson), each slip_duration_s long, during which translation
    reads a fraction drawn uniformly in [slip_translation_min, slip_translation_max] of the
    truth and rotation gains N(0, slip_rotation_sigma_deg^2) deg per frame."""

    toml_table: ClassVar[str] = "wheels"

    scale_error: float = _fraction_error("translation reads 1 + this of the truth")
    wheelbase_error: float = _fraction_error("rotation reads the truth / (1 + this)")
    slip_rate_per_min: float = setting(0.0, unit="1/min", low=0, doc="slip events a minute")
    slip_duration_s: float = setting(1.0, unit="s", low=0, low_open=True,
                                     doc="length of a slip")
    slip_translation_min: float = setting(0.0, unit="1", low=0, high=1,
                                          doc="least fraction of the truth a slip reads")
    slip_translation_max: float = setting(0.5, unit="1", low=0, high=1,
                                          doc="largest fraction of the truth a slip reads")
    slip_rotation_sigma_deg: float = setting(2.0, unit="deg", low=0,
                                             doc="rotation noise a slip adds per frame")

    def _check(self) -> None:
        if not self.slip_translation_min <= self.slip_translation_max:
            raise ScenarioError(f"[wheels] slip_translation_min <= slip_translation_max must lie "
                                f"in [0, 1], got {self.slip_translation_min:g} and "
                                f"{self.slip_translation_max:g}")

    @property
    def enabled(self) -> bool:
        return bool(self.scale_error or self.wheelbase_error or self.slip_rate_per_min)


@dataclass(frozen=True)
class KidnapConfig(SectionSettings):
    """The robot carried elsewhere at ``time_s`` (s; None: no kidnapping), the odometry knowing
    nothing of it; it lands at x, y (m), yaw_deg (deg), or, when none is given, at a random
    free pose drawn from the seed, and drives on toward its next waypoint."""

    toml_table: ClassVar[str] = "kidnap"

    time_s: float | None = setting(None, unit="s", low=0, low_open=True,
                                   doc="when (none: no kidnapping)")
    x: float | None = setting(None, unit="m", doc="where it is put down (none: a random pose)")
    y: float | None = setting(None, unit="m", doc="where it is put down")
    yaw_deg: float | None = setting(None, unit="deg", doc="its heading when put down")

    def _check(self) -> None:
        given = [getattr(self, k) is not None for k in ("x", "y", "yaw_deg")]
        if any(given) and not all(given):
            raise ScenarioError("[kidnap] give all of x, y and yaw_deg, or none (a random free "
                                "pose)")
        if any(given) and self.time_s is None:
            raise ScenarioError("[kidnap] x, y and yaw_deg say where the robot is put down: "
                                "they apply with time_s (no kidnapping without it)")

    @property
    def enabled(self) -> bool:
        return self.time_s is not None


#: The fault sections, each off by default.
FAULT_SECTIONS = ("people", "bump", "clocks", "wheels", "kidnap")


@dataclass(frozen=True)
class Scenario:
    """A complete simulated experiment."""

    name: str
    description: str = ""
    room: RoomConfig = field(default_factory=RoomConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    cameras: CamerasConfig = field(default_factory=CamerasConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    beacons: BeaconsConfig = field(default_factory=BeaconsConfig)
    people: PeopleConfig = field(default_factory=PeopleConfig)
    bump: BumpConfig = field(default_factory=BumpConfig)
    clocks: ClocksConfig = field(default_factory=ClocksConfig)
    wheels: WheelsConfig = field(default_factory=WheelsConfig)
    kidnap: KidnapConfig = field(default_factory=KidnapConfig)
    extra: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError(f"scenario needs a name (a non-empty string), got {self.name!r}")
        if not isinstance(self.description, str):
            raise ScenarioError(f"scenario description must be a string, got {self.description!r}")
        # A typo in duration, rate or room size must fail here, not after minutes of swapping.
        check_memory(f"scenario {self.name!r}: {self.robot.n_frames} frames "
                     f"({self.robot.duration:g} s at {self.robot.rate:g} Hz), "
                     f"{len(self.cameras.mounts)} cameras in a {self.room.width:g} x "
                     f"{self.room.depth:g} m room", self.simulation_bytes())
        self._check_faults()
        if self.robot.body_height > self.room.wall_height:
            raise ScenarioError(f"[robot] body_height {self.robot.body_height:g} m is taller "
                                f"than the room ([room] wall_height {self.room.wall_height:g} m)")

    def _check_faults(self) -> None:
        """The fault sections against the rest: a camera index, times within the drive."""
        n, duration = len(self.cameras.mounts), self.robot.duration
        if self.wheels.scale_error and self.odometry.wheel_scale_error:
            raise ScenarioError("[wheels] scale_error and [odometry] wheel_scale_error are the "
                                "same error; give one")
        if self.bump.enabled:
            if self.bump.camera >= n:
                raise ScenarioError(f"[bump] camera {self.bump.camera} is not one of the "
                                    f"scenario's {n} cameras")
            if self.bump.time_s is not None and self.bump.time_s >= duration:
                raise ScenarioError(f"[bump] time_s {self.bump.time_s:g} s is past the drive's "
                                    f"end ({duration:g} s)")
            if not self.cameras.six_dof and any(
                    getattr(self.bump, k) for k in ("dz", "droll_deg", "dpitch_deg")):
                raise ScenarioError("[bump] dz, droll_deg and dpitch_deg move a 6-DOF camera; "
                                    "this scenario's cameras are planar (dx, dy, dyaw_deg)")
        if isinstance(self.clocks.offset_s, tuple) and len(self.clocks.offset_s) != n:
            raise ScenarioError(f"[clocks] offset_s lists {len(self.clocks.offset_s)} offsets "
                                f"for {n} cameras")
        if self.kidnap.time_s is not None and self.kidnap.time_s >= duration:
            raise ScenarioError(f"[kidnap] time_s {self.kidnap.time_s:g} s is past the drive's "
                                f"end ({duration:g} s)")

    def simulation_bytes(self) -> float:
        """Estimated peak memory (bytes) of simulating this scenario: the per-frame arrays
        (poses, odometry, detections, furniture sight lines, laser scans, ranges) and the fine
        grid the laser is cast on."""
        from slacbench.datasets.laser import LaserConfig

        per_frame = 160.0  # timestamps, true poses, odometry and their noisy copies
        per_frame += 160.0  # the drive's 10 sub-step centres a frame, checked against the room
        per_frame += len(self.cameras.mounts) * 40.0  # detections (2 floats) and mask per camera
        # one camera's sight lines against every box at a time: a few (T, boxes) float arrays
        per_frame += len(self.room.furniture) * (64.0 if self.cameras.mounts else 0.0)
        per_frame += len(self.beacons.positions) * 32.0
        # each person's path and presence, and per camera their blobs and sight lines
        per_frame += self.people.count * (24.0 + len(self.cameras.mounts) * 48.0)
        total = 0.0
        try:
            laser = LaserConfig.from_section(self.section("laser"))
        except InputError:
            laser = None  # the simulator reports the malformed table itself
        if laser is not None and laser.enabled:
            per_frame += laser.n_beams * 40.0  # true, noisy and random ranges per beam
            cells = (math.ceil(self.room.width / laser.raycast_resolution)
                     * math.ceil(self.room.depth / laser.raycast_resolution))
            total += cells * 16.0  # occupancy and distance grids of the ray caster
        return total + self.robot.n_frames * per_frame

    def section(self, key: str) -> dict[str, Any]:
        """A TOML table this module does not interpret (e.g. ``laser``, ``render``), or {}."""
        return dict(self.extra).get(key, {})


_SECTIONS: dict[str, type] = {
    "room": RoomConfig, "robot": RobotConfig, "odometry": OdometryConfig,
    "cameras": CamerasConfig, "prior": PriorConfig, "beacons": BeaconsConfig,
    "people": PeopleConfig, "bump": BumpConfig, "clocks": ClocksConfig, "wheels": WheelsConfig,
    "kidnap": KidnapConfig,
}
#: Tables kept as they are for the modules that read them (``Scenario.section``): the laser
#: (datasets/laser.py), the occupancy map (datasets/world.py), the renderer and the detector.
OTHER_SECTIONS = ("laser", "map", "render", "detection")


def _pairs(value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list):
        raise ValueError(f"must be a list of [x, y] pairs, got {value!r}")
    out = []
    for p in value:
        if (not isinstance(p, list) or len(p) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)):
            raise ValueError(f"each entry must be [x, y] in m, got {p!r}")
        out.append((float(p[0]), float(p[1])))
    return tuple(out)


def _tables(cls: type[Config], where: str,
            exclusive: tuple[str, str] | None = None) -> Callable[[Any], tuple[Any, ...]]:
    """Converter of an array of tables (furniture, mounts) into a tuple of ``cls``; an error of
    one table names its index. exclusive: two keys a table may not both give."""
    def one(i: int, table: Any) -> Any:
        here = f"{where}[{i}]"
        if exclusive and isinstance(table, dict) and all(k in table for k in exclusive):
            raise ScenarioError(f"[{here}] gives both {exclusive[0]} and {exclusive[1]}; give one")
        try:
            return _build(cls, table, here)
        except ScenarioError as exc:
            message = str(exc)
            if here in message:
                raise
            raise ScenarioError(f"[{here}] {message.removeprefix(f'[{where}] ')}") from None

    def convert(value: Any) -> tuple[Any, ...]:
        if not isinstance(value, list):
            raise ValueError(f"must be an array of tables, got {value!r}")
        return tuple(one(i, v) for i, v in enumerate(value))
    return convert


#: How the nested values of each scenario section are read.
_CONVERT: dict[type, dict[str, Callable[[Any], Any]]] = {
    RoomConfig: {"furniture": _tables(Box, "room.furniture")},
    CamerasConfig: {"mounts": _tables(CameraMount, "cameras.mounts", ("z", "mount_height"))},
    BeaconsConfig: {"positions": _pairs},
    RobotConfig: {"waypoints": _pairs},
}


def _build(cls: type[Config], table: Any, where: str) -> Config:
    return build_section(cls, table, where, ScenarioError, convert=_CONVERT.get(cls))


#: What a ``[building]`` table lays out, so a file with one may not give it: whole sections,
#: and single keys of the others.
_BUILDING_SETS: dict[str, tuple[str, ...]] = {
    "room": (), "robot": ("path", "speed", "duration", "rate", "margin", "lane_spacing",
                          "waypoints"),
    "cameras": ("mounts",),
}


def _refuse_building_keys(data: dict[str, Any]) -> None:
    for section, keys in _BUILDING_SETS.items():
        table = data.get(section)
        if table is None:
            continue
        if not keys:
            raise ScenarioError(f"[{section}] cannot be given with [building], which lays it out")
        if isinstance(table, dict):
            taken = sorted(k for k in table if k in keys)
            if taken:
                raise ScenarioError(f"[{section}] {', '.join(taken)}: set by [building], "
                                    "which lays out the room, the drive and the camera mounts")


def scenario_from_dict(data: dict[str, Any], default_name: str = "") -> Scenario:
    """Build a Scenario from a parsed TOML document; one with a ``[building]`` table is laid
    out by :func:`slacbench.datasets.building.building_scenario`, its other sections applying
    to everything the building leaves open (robot body, intrinsics, noise, priors, beacons)."""
    kw: dict[str, Any] = {"name": data.get("name", default_name),
                          "description": data.get("description", "")}
    building = None
    if "building" in data:
        from slacbench.datasets.building import BuildingConfig

        _refuse_building_keys(data)
        building = _build(BuildingConfig, data["building"], "building")
    extra = []
    for key, value in data.items():
        if key in ("name", "description", "building"):
            continue
        if key in _SECTIONS:
            kw[key] = _build(_SECTIONS[key], value, key)
        elif key in OTHER_SECTIONS:
            if not isinstance(value, dict):
                raise ScenarioError(f"[{key}] must be a table")
            extra.append((key, value))
        else:
            raise ScenarioError(f"unknown top-level key {key!r}; sections are "
                                f"{', '.join([*_SECTIONS, 'building', *OTHER_SECTIONS])}")
    scenario = Scenario(**kw, extra=tuple(extra))
    if building is not None:
        from slacbench.datasets.building import building_scenario

        scenario = building_scenario(building, scenario)
    check_placement(scenario)
    check_drive(scenario)
    _check_laser_and_map(scenario)
    return scenario


def check_drive(scenario: Scenario) -> None:
    """Refuse a drive that takes the robot's body through a wall or into a box (too fast for
    its turn rate, a path too near a wall, a box on the path), in one line naming where and
    the [robot] keys to change. A random path (``waypoints``) is the seed's: the simulator
    checks it, as it checks every drive it simulates. Like :func:`check_placement`, applied
    where a file declares a room."""
    if scenario.robot.path == "waypoints":
        return
    from slacbench.datasets.simulator import planned_drive_exit, refuse_exit

    refuse_exit(scenario.robot, scenario.room, planned_drive_exit(scenario.robot, scenario.room))


def _check_laser_and_map(scenario: Scenario) -> None:
    """Build the ``[laser]`` and ``[map]`` tables once so that a bad value is refused when the
    file is read, not when a simulation reaches it."""
    from slacbench.core.occupancy import MapConfig
    from slacbench.datasets.laser import LaserConfig

    LaserConfig.from_section(scenario.section("laser"))
    MapConfig.from_section(scenario.section("map"))


def _in_room(room: RoomConfig, x: float, y: float) -> bool:
    return -_ON_WALL <= x <= room.width + _ON_WALL and -_ON_WALL <= y <= room.depth + _ON_WALL


def check_placement(scenario: Scenario) -> None:
    """Refuse a scenario file whose cameras, beacons or custom waypoints lie outside its room,
    or whose cameras hang above its walls or at or below the robot's detected point.

    Checked where a file declares a room, not in :class:`Scenario` itself: a rig built in code
    (e.g. from a ROS bag's transforms) has its cameras in its own world frame and no room."""
    room, robot = scenario.room, scenario.robot
    size = f"{room.width:g} x {room.depth:g} m room"
    for i, m in enumerate(scenario.cameras.mounts):
        if not _in_room(room, m.x, m.y):
            raise ScenarioError(f"[cameras] mounts[{i}] at ({m.x:g}, {m.y:g}) m is outside the "
                                f"{size}")
        key = "mount_height" if m.z is None else "z"
        if m.mount_height > room.wall_height:
            raise ScenarioError(f"[cameras] mounts[{i}] {key} {m.mount_height:g} m is above "
                                f"the walls ({room.wall_height:g} m)")
        if m.mount_height <= robot.detected_point_height:
            raise ScenarioError(f"[cameras] mounts[{i}] {key} {m.mount_height:g} m must be "
                                f"above the robot's detected point ([robot] "
                                f"detected_point_height {robot.detected_point_height:g} m)")
        for j, b in enumerate(room.furniture):
            if b.x0 < m.x < b.x1 and b.y0 < m.y < b.y1 and m.mount_height < b.height:
                raise ScenarioError(f"[cameras] mounts[{i}] at ({m.x:g}, {m.y:g}) m, {key} "
                                    f"{m.mount_height:g} m, is inside [room] furniture[{j}] "
                                    f"({b.height:g} m tall)")
    for i, (x, y) in enumerate(scenario.beacons.positions):
        if not _in_room(room, x, y):
            raise ScenarioError(f"[beacons] positions[{i}] ({x:g}, {y:g}) m is outside the {size}")
    k = scenario.kidnap
    if k.x is not None and k.y is not None and not _in_room(room, k.x, k.y):
        raise ScenarioError(f"[kidnap] ({k.x:g}, {k.y:g}) m is outside the {size}")
    if k.enabled and k.x is not None and k.y is not None:
        from slacbench.datasets.simulator import clearance

        if clearance(np.array([[k.x, k.y]]), room)[0] < robot.radius:
            raise ScenarioError(f"[kidnap] x, y ({k.x:g}, {k.y:g}) m puts the robot's body "
                                f"(radius {robot.radius:g} m) into a wall or box")
    if robot.path == "custom":
        for i, (x, y) in enumerate(robot.waypoints):
            if not _in_room(room, x, y):
                raise ScenarioError(f"[robot] waypoints[{i}] ({x:g}, {y:g}) m is outside the {size}")


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``datasets/scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix and (SCENARIO_DIR / f"{name_or_path}.toml").is_file():
        path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise ScenarioError(
            f"no scenario {str(name_or_path)!r}; built-in: {', '.join(builtin_scenarios())}")
    data = read_toml(path, "scenario", ScenarioError)
    if not any(isinstance(v, dict) for v in data.values()):
        # every section has defaults, so an empty file would simulate the default room:
        # almost certainly the wrong file
        raise ScenarioError(f"scenario file {str(path)!r} has no table ([room], [robot], "
                            "[cameras], [beacons], ...): nothing to simulate")
    return scenario_from_dict(data, default_name=path.stem)
