"""Rendered camera frames of the simulated intelligent space, streamed one frame at a time.

Each environmental camera sees a textured floor and walls, the room's furniture, the robot, a
shaded cylinder of the scenario's radius and body height, and the scenario's people
(``[people]``), upright cylinders in their clothes' colours, drawn far to near so whoever is
nearer the camera hides what stands behind (:class:`SceneMotion` says where everything is at
each frame as each camera saw it, and where a bumped camera moved to). Every 3-D point goes
through the shared camera model (:func:`slacbench.core.models.world_points_to_camera` and
:func:`slacbench.core.models.project_camera_points` for the paper's planar cameras,
:func:`slacbench.core.models.camera6_frame` and :func:`slacbench.core.models.project_lens_points`
for 6-DOF ones), so the rendered robot sits exactly where the estimators' projection puts it.
Polygons are clipped at the camera's near plane and filled with OpenCV; the robot casts a soft
shadow; the frames carry sensor noise, a slow lighting change and occasional flicker shared by
all cameras (one room light).

A 6-DOF camera's lens distorts: straight edges bend. Polygons stay straight only in a pinhole
image, so such a camera draws its scene on a pinhole canvas wide enough to hold every direction
its lens images (:func:`lens_canvas`) and each frame is resampled through the lens
(``cv2.remap`` with the table of :func:`slacbench.core.models.undistort_pixels` of every pixel),
as the lens would show it. A lens without distortion draws straight into its image.

Frames are produced by generators: a whole run is never held in memory. :func:`write_video`
and :func:`write_png_sequence` save a stream for inspection.

Images are BGR ``uint8`` arrays of shape ``(height, width, 3)`` px.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

from slacbench.core.config import build_section
from slacbench.core.errors import InputError
from slacbench.core.models import (
    MIN_DEPTH,
    CameraIntrinsics,
    LensIntrinsics,
    camera6_frame,
    project_camera_points,
    project_lens_points,
    undistort_pixels,
    world_points_to_camera,
)
from slacbench.core.settings import setting
from slacbench.datasets.scenario import Box, RoomConfig, Scenario, SectionSettings
from slacbench.datasets.simulator import (
    camera_intrinsics_of,
    camera_lenses,
    is_6dof,
    true_cameras,
    true_cameras6,
)

Image = NDArray[np.uint8]
Color = tuple[int, int, int]

#: Fixed-point bits OpenCV's fillPoly uses for sub-pixel polygon vertices.
_SHIFT = 4
_SCALE = float(1 << _SHIFT)


class RenderError(InputError):
    """Render settings are invalid, or a frame stream cannot be written."""


def _color(name: str, value: Any) -> Color:
    try:
        c = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise RenderError(f"{name} must be three integers (B, G, R)") from None
    if len(c) != 3 or not all(0 <= v <= 255 for v in c):
        raise RenderError(f"{name} must be three integers in 0..255 (B, G, R)")
    return (c[0], c[1], c[2])


def _color_list(value: Any) -> tuple[tuple[Any, ...], ...]:
    """A TOML array of colour triples as a tuple of tuples (the frozen config's form)."""
    return tuple(tuple(c) for c in value)


@dataclass(frozen=True)
class RenderConfig(SectionSettings):
    """How the scene looks. Colours are BGR 0..255; lengths m; times s; noise in grey levels.

    floor_tile: side of the checkerboard floor tiles; wall_panel: width of the wall panels;
    texture_grain: std of the fixed, blurred grain laid over floor and walls (the texture);
    sensor_noise: std of the per-frame Gaussian pixel noise; light_amplitude and light_period:
    relative amplitude and period of the slow sinusoidal lighting change; flicker_probability:
    chance per frame of a flicker that scales the brightness by ``1 +- flicker_amplitude``;
    robot_sides: facets of the robot cylinder (and of each person's); shadow_strength: fraction
    of light a body's shadow removes (0 = no shadow), within ``shadow_scale`` times its radius;
    person_colors: the people's clothes, person j wearing colour ``j % len(person_colors)``;
    person_top_color: the top of their heads.
    """

    toml_table: ClassVar[str] = "render"
    settings_error: ClassVar[type[InputError]] = RenderError

    floor_tile: float = setting(0.5, unit="m", low=0, low_open=True,
                                doc="side of the checkerboard floor tiles")
    floor_colors: tuple[Color, Color] = setting(((150, 160, 170), (115, 125, 135)),
                                                doc="the two floor tiles' BGR colours")
    wall_panel: float = setting(1.0, unit="m", low=0, low_open=True,
                                doc="width of the wall panels")
    wall_colors: tuple[Color, Color] = setting(((190, 200, 205), (170, 182, 190)),
                                               doc="the two wall panels' BGR colours")
    baseboard_color: Color = setting((70, 80, 90), doc="BGR colour of the baseboard")
    baseboard_height: float = setting(0.1, unit="m", low=0, doc="height of the baseboard")
    ceiling_color: Color = setting((225, 225, 225), doc="BGR colour of the ceiling")
    furniture_color: Color = setting((60, 100, 140), doc="BGR colour of the furniture")
    robot_color: Color = setting((40, 40, 190), doc="BGR colour of the robot's side")
    robot_top_color: Color = setting((45, 45, 50), doc="BGR colour of the robot's top")
    texture_grain: float = setting(8.0, unit="grey", low=0,
                                   doc="std of the fixed grain over floor and walls")
    sensor_noise: float = setting(2.0, unit="grey", low=0, doc="std of each frame's pixel noise")
    light_amplitude: float = setting(0.03, unit="1", low=0, high=1, high_open=True,
                                     doc="relative amplitude of the slow lighting change")
    light_period: float = setting(120.0, unit="s", low=0, low_open=True,
                                  doc="period of the lighting change")
    flicker_probability: float = setting(0.01, unit="1", low=0, high=1,
                                         doc="chance a frame flickers")
    flicker_amplitude: float = setting(0.2, unit="1", low=0, high=1, high_open=True,
                                       doc="a flicker scales the brightness by 1 +- this")
    robot_sides: int = setting(24, low=6, doc="facets of the robot's (and a person's) cylinder")
    shadow_strength: float = setting(0.3, unit="1", low=0, high=1, high_open=True,
                                     doc="fraction of light a body's shadow removes")
    shadow_scale: float = setting(1.25, unit="1", low=0, low_open=True,
                                  doc="a shadow's reach in body radii")
    person_colors: tuple[Color, ...] = setting(((140, 80, 40), (50, 110, 60), (90, 60, 130)),
                                               doc="the people's clothes, BGR, in turn")
    person_top_color: Color = setting((30, 35, 45), doc="BGR colour of the people's heads")

    def _check(self) -> None:
        for name in ("floor_colors", "wall_colors"):
            pair = getattr(self, name)
            if len(pair) != 2:
                raise RenderError(f"{name} must hold two colours")
            object.__setattr__(self, name, (_color(name, pair[0]), _color(name, pair[1])))
        if not self.person_colors:
            raise RenderError("person_colors must hold at least one colour")
        object.__setattr__(self, "person_colors",
                           tuple(_color("person_colors", c) for c in self.person_colors))
        for name in ("baseboard_color", "ceiling_color", "furniture_color", "robot_color",
                     "robot_top_color", "person_top_color"):
            object.__setattr__(self, name, _color(name, getattr(self, name)))

    @classmethod
    def from_mapping(cls, table: dict[str, Any]) -> RenderConfig:
        """Settings from a TOML table; unknown keys raise :class:`RenderError`."""
        return build_section(cls, table, "render", RenderError,
                             {"floor_colors": _color_list, "wall_colors": _color_list,
                              "person_colors": _color_list})

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> RenderConfig:
        """The scenario's ``[render]`` table, defaults for what it leaves out."""
        return cls.from_mapping(scenario.section("render"))


@dataclass(frozen=True)
class RenderScene:
    """The static geometry a camera sees and the robot's body.

    Planar cameras (the paper's): cameras ``(n, 3)`` true extrinsics ``[x, y, yaw]`` (m, rad),
    mount_heights ``(n,)`` camera heights above the floor (m), intrinsics shared by all.
    6-DOF cameras: cameras ``(n, 6)`` ``[x, y, z, roll, pitch, yaw]`` (m, rad; z above the
    floor), lenses one per camera; mount_heights empty and intrinsics None (the height is the
    pose's z, the intrinsics the lens's). robot_radius and robot_height: the cylinder (m).
    """

    room: RoomConfig
    cameras: NDArray[np.float64]
    robot_radius: float
    robot_height: float
    mount_heights: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    intrinsics: CameraIntrinsics | None = None
    lenses: tuple[LensIntrinsics, ...] = ()

    def __post_init__(self) -> None:
        lenses = tuple(self.lenses)
        heights = np.array(self.mount_heights, dtype=float).reshape(-1)
        if lenses:
            if self.intrinsics is not None or heights.size:
                raise RenderError("6-DOF cameras take their intrinsics from their lenses and their "
                                  "height from their pose: give no intrinsics or mount heights")
            if not all(isinstance(lens, LensIntrinsics) for lens in lenses):
                raise RenderError("6-DOF camera lenses must be LensIntrinsics")
            cams = np.array(self.cameras, dtype=float).reshape(-1, 6)
            if cams.shape[0] != len(lenses):
                raise RenderError(f"one lens per camera is needed: {len(lenses)} lenses for "
                                  f"{cams.shape[0]} cameras")
        else:
            if not isinstance(self.intrinsics, CameraIntrinsics):
                raise RenderError("planar cameras need their intrinsics (CameraIntrinsics)")
            cams = np.array(self.cameras, dtype=float).reshape(-1, 3)
            if cams.shape[0] != heights.shape[0]:
                raise RenderError("one mount height per camera is needed")
        if not np.all(np.isfinite(cams)):
            raise RenderError("camera poses must be finite")
        cams.setflags(write=False)
        heights.setflags(write=False)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "mount_heights", heights)
        object.__setattr__(self, "lenses", lenses)

    @property
    def n_cameras(self) -> int:
        return int(self.cameras.shape[0])

    @property
    def camera_dim(self) -> int:
        """3 for planar cameras, 6 for 6-DOF ones."""
        return 6 if self.lenses else 3

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> RenderScene:
        """The scenario's room, true cameras (planar, or 6-DOF with their lenses) and robot."""
        if is_6dof(scenario):
            return cls(room=scenario.room, cameras=true_cameras6(scenario),
                       lenses=camera_lenses(scenario), robot_radius=scenario.robot.radius,
                       robot_height=scenario.robot.body_height)
        return cls(room=scenario.room, cameras=true_cameras(scenario),
                   mount_heights=np.array([m.mount_height for m in scenario.cameras.mounts]),
                   intrinsics=camera_intrinsics_of(scenario),
                   robot_radius=scenario.robot.radius, robot_height=scenario.robot.body_height)


@dataclass(frozen=True)
class SceneMotion:
    """What moves in the cameras' views at each of T frames, as each of the n cameras saw it
    (a camera whose clock is off sees the robot and the people of another instant).

    robot: ``(T, n, 2)`` m, the robot's floor position each camera saw (NaN: the robot is not
    in the room, e.g. warm-up frames of the empty room); camera_track: ``(T, n, d)`` (m, rad;
    d the scene's camera_dim), each camera's pose at each frame (a bumped camera moves), or
    None for the scene's fixed cameras; people: ``(P, T, n, 2)`` m, each person's floor
    position each camera saw; present: ``(P, T)`` whether each person is in the room;
    person_radius and person_height: their cylinder (m).
    """

    robot: NDArray[np.float64]
    camera_track: NDArray[np.float64] | None = None
    people: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0, 0, 2)))
    present: NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    person_radius: float = 0.25
    person_height: float = 1.7

    def __post_init__(self) -> None:
        robot = np.array(self.robot, dtype=float)
        if robot.ndim != 3 or robot.shape[2] != 2:
            raise RenderError(f"robot positions must be (T, n, 2) m, got {robot.shape}")
        t, n = robot.shape[:2]
        people = np.array(self.people, dtype=float)
        present = np.array(self.present, dtype=bool)
        if people.shape[0] == 0:
            people, present = np.zeros((0, t, n, 2)), np.zeros((0, t), dtype=bool)
        if people.shape[1:] != (t, n, 2) or present.shape != (people.shape[0], t):
            raise RenderError(f"people must be (P, T, n, 2) m = (P, {t}, {n}, 2) with presence "
                              f"(P, {t}), got {people.shape} and {present.shape}")
        if not np.all(np.isfinite(people[present])):
            raise RenderError("positions of people in the room must be finite")
        for name in ("person_radius", "person_height"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise RenderError(f"{name} must be positive (m), got {v}")
        arrays: list[tuple[str, NDArray[Any]]] = [("robot", robot), ("people", people),
                                                   ("present", present)]
        if self.camera_track is not None:
            track = np.array(self.camera_track, dtype=float)
            if track.ndim != 3 or track.shape[:2] != (t, n) or track.shape[2] not in (3, 6):
                raise RenderError(f"camera_track must be (T, n, 3) or (T, n, 6) = ({t}, {n}, d), "
                                  f"got {track.shape}")
            if not np.all(np.isfinite(track)):
                raise RenderError("camera_track must be finite")
            arrays.append(("camera_track", track))
        for name, a in arrays:
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def n_frames(self) -> int:
        return int(self.robot.shape[0])

    @property
    def n_people(self) -> int:
        return int(self.people.shape[0])

    @classmethod
    def of_poses(cls, poses: NDArray[np.float64], n_cameras: int) -> SceneMotion:
        """The robot at poses ``(T, 3)`` (m, rad) seen alike by ``n_cameras`` fixed cameras."""
        p = np.asarray(poses, dtype=float)
        return cls(robot=np.repeat(p[:, None, :2], n_cameras, axis=1))


@dataclass(frozen=True)
class Body:
    """An upright cylinder in view: floor centre ``(2,)`` m, radius and height m, the colours
    of its facets (one per side, shaded) and of its top."""

    center: NDArray[np.float64]
    radius: float
    height: float
    facet_colors: tuple[Color, ...]
    top_color: Color

    def __post_init__(self) -> None:
        center = np.array(self.center, dtype=float)
        if center.shape != (2,) or not np.all(np.isfinite(center)):
            raise RenderError(f"a body's centre must be two finite numbers (m), got {center}")
        if not (self.radius > 0 and self.height > 0):
            raise RenderError(f"a body's radius and height must be positive (m), got "
                              f"{self.radius} and {self.height}")
        center.setflags(write=False)
        object.__setattr__(self, "center", center)


# ----------------------------------------------------------------------------------------------
# Geometry helpers
# ----------------------------------------------------------------------------------------------


def _clip_near(points_camera: NDArray[np.float64], near: float) -> NDArray[np.float64]:
    """Sutherland-Hodgman clip of a polygon ``(K, 3)`` in camera coordinates to ``Z >= near``."""
    z = points_camera[:, 2]
    if np.all(z >= near):
        return points_camera
    out: list[NDArray[np.float64]] = []
    k = points_camera.shape[0]
    for i in range(k):
        a, b = points_camera[i], points_camera[(i + 1) % k]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _shade(color: Color, factor: float) -> Color:
    return (min(255, int(color[0] * factor)), min(255, int(color[1] * factor)),
            min(255, int(color[2] * factor)))


#: Horizontal direction the room light comes from (unit, world frame), for facet shading.
_LIGHT_XY = np.array([0.6, 0.8])


def _side_factor(normal_xy: NDArray[np.float64]) -> float:
    """Brightness of a vertical facet with outward normal ``(2,)``: ambient plus Lambert."""
    return 0.65 + 0.35 * max(0.0, float(normal_xy @ _LIGHT_XY))


def _box_faces(box: Box) -> list[tuple[NDArray[np.float64], NDArray[np.float64] | None]]:
    """The five visible-candidate faces of a box: ``(corners (4, 3) m, outward normal (2,) or
    None for the top)``."""
    x0, y0, x1, y1, h = box.x0, box.y0, box.x1, box.y1, box.height
    sides = [((x0, y0), (x1, y0), (0.0, -1.0)), ((x1, y0), (x1, y1), (1.0, 0.0)),
             ((x1, y1), (x0, y1), (0.0, 1.0)), ((x0, y1), (x0, y0), (-1.0, 0.0))]
    faces: list[tuple[NDArray[np.float64], NDArray[np.float64] | None]] = []
    for (ax, ay), (bx, by), n in sides:
        faces.append((np.array([[ax, ay, 0.0], [bx, by, 0.0], [bx, by, h], [ax, ay, h]]),
                      np.array(n)))
    faces.append((np.array([[x0, y0, h], [x1, y0, h], [x1, y1, h], [x0, y1, h]]), None))
    return faces


def _ray_enters_box(start: NDArray[np.float64], end: NDArray[np.float64], box: Box) -> bool:
    """Whether the 2-D segment start -> end (m) passes through the box's footprint."""
    d = end - start
    t0, t1 = 0.0, 1.0
    for axis, lo, hi in ((0, box.x0, box.x1), (1, box.y0, box.y1)):
        if abs(d[axis]) < 1e-12:
            if not lo <= start[axis] <= hi:
                return False
            continue
        ta, tb = (lo - start[axis]) / d[axis], (hi - start[axis]) / d[axis]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


# ----------------------------------------------------------------------------------------------
# Distorting lenses: a pinhole canvas and the lens's resampling table
# ----------------------------------------------------------------------------------------------

#: Largest canvas, in image areas: a lens imaging nearly 180 deg would need an unbounded
#: pinhole canvas at the lens's own focal length; beyond this the canvas's focal length shrinks
#: (the periphery, which the lens compresses anyway, is drawn coarser).
MAX_CANVAS_AREA = 9.0

#: Canvas pixels kept past the outermost imaged direction, for the bilinear resampling.
_CANVAS_MARGIN = 3.0


def has_distortion(lens: LensIntrinsics) -> bool:
    """Whether any of the lens's distortion coefficients is non-zero."""
    return bool(np.any(lens.distortion() != 0.0))


@dataclass(frozen=True)
class LensCanvas:
    """The pinhole canvas a distorting lens's frames are drawn on, and how it is resampled.

    pinhole: a distortion-free lens (px) whose image holds every direction ``lens`` images;
    table: for each pixel of the lens's image ``(height, width)``, the canvas pixel it shows,
    in OpenCV's fixed-point ``cv2.remap`` form (``cv2.convertMaps`` of the float table).
    """

    pinhole: LensIntrinsics
    table: tuple[NDArray[np.int16], NDArray[np.uint16]]


@functools.lru_cache(maxsize=16)
def canvas_pinhole(lens: LensIntrinsics) -> LensIntrinsics:
    """The distortion-free lens (px) of a distorting lens's canvas (cached per lens).

    Its focal lengths and skew are the lens's (the image centre keeps its resolution) unless
    the imaged directions span more than :data:`MAX_CANVAS_AREA` image areas; its extent is the
    bounding box of the undistorted directions of the image border (pixel edges included), which
    holds every imaged direction since the lens does not fold. Pixel centres are at integer
    coordinates, as in ``cv2.fillPoly`` and image moments.
    """
    w, h = lens.width, lens.height
    edge_u = np.arange(-0.5, w, 1.0)
    edge_v = np.arange(-0.5, h, 1.0)
    border = np.concatenate([
        np.column_stack([edge_u, np.full(edge_u.size, -0.5)]),
        np.column_stack([edge_u, np.full(edge_u.size, h - 0.5)]),
        np.column_stack([np.full(edge_v.size, -0.5), edge_v]),
        np.column_stack([np.full(edge_v.size, w - 0.5), edge_v])])
    directions = undistort_pixels(border, lens)
    if not np.all(np.isfinite(directions)):
        raise RenderError("the lens images no direction at some pixel of its border")
    # Canvas pixels of those directions with the lens's K but no principal point.
    u = lens.fx * directions[:, 0] + lens.skew * directions[:, 1]
    v = lens.fy * directions[:, 1]
    span_u, span_v = float(u.max() - u.min()), float(v.max() - v.min())
    scale = min(1.0, math.sqrt(MAX_CANVAS_AREA * w * h / (span_u * span_v)))
    return LensIntrinsics(
        fx=lens.fx * scale, fy=lens.fy * scale, skew=lens.skew * scale,
        cx=_CANVAS_MARGIN - scale * float(u.min()), cy=_CANVAS_MARGIN - scale * float(v.min()),
        width=int(math.ceil(scale * span_u + 2.0 * _CANVAS_MARGIN)),
        height=int(math.ceil(scale * span_v + 2.0 * _CANVAS_MARGIN)))


@functools.lru_cache(maxsize=16)
def lens_canvas(lens: LensIntrinsics) -> LensCanvas:
    """The canvas of a distorting lens and its resampling table (cached per lens; read-only)."""
    pinhole = canvas_pinhole(lens)
    w, h = lens.width, lens.height
    grid = np.stack(np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float)), axis=-1)
    normalized = undistort_pixels(grid, lens)
    rays = np.concatenate([normalized, np.ones((h, w, 1))], axis=-1)
    on_canvas = project_lens_points(rays, pinhole).astype(np.float32)
    fixed, fraction = cv2.convertMaps(np.ascontiguousarray(on_canvas[..., 0]),
                                      np.ascontiguousarray(on_canvas[..., 1]), cv2.CV_16SC2)
    table = (np.asarray(fixed, dtype=np.int16), np.asarray(fraction, dtype=np.uint16))
    for a in table:
        a.setflags(write=False)
    return LensCanvas(pinhole=pinhole, table=table)


def through_lens(canvas_image: NDArray[np.uint8], canvas: LensCanvas,
                 interpolation: int = cv2.INTER_LINEAR) -> NDArray[np.uint8]:
    """A canvas image ``(H_c, W_c[, 3])`` as the lens shows it: ``(height, width[, 3])``."""
    return np.asarray(cv2.remap(canvas_image, canvas.table[0], canvas.table[1], interpolation,
                                borderMode=cv2.BORDER_REPLICATE), dtype=np.uint8)


# ----------------------------------------------------------------------------------------------
# One camera
# ----------------------------------------------------------------------------------------------


class CameraRenderer:
    """Renders one camera's view: a precomputed static background plus the robot per frame.

    ``rng`` draws the fixed texture grain only (per-frame noise comes from the caller's
    generator in :meth:`frame`).
    """

    def __init__(self, scene: RenderScene, camera_index: int, config: RenderConfig,
                 rng: np.random.Generator) -> None:
        if not 0 <= camera_index < scene.n_cameras:
            raise RenderError(f"camera index {camera_index} out of range 0..{scene.n_cameras - 1}")
        self.scene = scene
        self.config = config
        self.camera = scene.cameras[camera_index]
        # The canvas polygons are drawn on: the image itself, but for a distorting lens.
        self._canvas: LensCanvas | None = None
        self._pinhole: LensIntrinsics | None = None
        if scene.camera_dim == 6:
            lens = scene.lenses[camera_index]
            self.position = np.array(self.camera[:3])
            self.shape = (lens.height, lens.width, 3)
            if has_distortion(lens):
                self._canvas = lens_canvas(lens)
                self._pinhole = self._canvas.pinhole
            else:
                self._pinhole = lens
            canvas_shape = (self._pinhole.height, self._pinhole.width, 3)
        else:
            assert scene.intrinsics is not None
            self.intrinsics = scene.intrinsics
            self.mount_height = float(scene.mount_heights[camera_index])
            self.position = np.array([self.camera[0], self.camera[1], self.mount_height])
            self.shape = (scene.intrinsics.height, scene.intrinsics.width, 3)
            canvas_shape = self.shape
        self._canvas_shape = canvas_shape
        self._furniture = [(box, self._box_polygons(box)) for box in scene.room.furniture]
        self._canvas_background = self._render_background(rng)
        self._canvas_background.setflags(write=False)
        self._background = (self._canvas_background if self._canvas is None
                            else through_lens(self._canvas_background, self._canvas))
        self._background.setflags(write=False)
        angles = np.linspace(0.0, 2.0 * np.pi, config.robot_sides, endpoint=False)
        self._ring = np.column_stack([np.cos(angles), np.sin(angles)])
        mid = angles + np.pi / config.robot_sides
        self._facet_normals = np.column_stack([np.cos(mid), np.sin(mid)])
        self._facet_colors = self._facets(config.robot_color)
        self._person_facets = [self._facets(c) for c in config.person_colors]

    # -- projection ----------------------------------------------------------------------------

    def project_polygon(self, corners: NDArray[np.float64]) -> NDArray[np.int32] | None:
        """World polygon ``(K, 3)`` (m) -> fixed-point canvas polygon for cv2.fillPoly, or None
        when it lies wholly behind the near plane. The canvas is the image, but for a distorting
        lens (then the pinhole canvas of :func:`lens_canvas`)."""
        if self._pinhole is not None:
            cam = camera6_frame(corners, self.camera)
        else:
            cam = world_points_to_camera(corners, self.camera, self.mount_height)
        cam = _clip_near(cam, MIN_DEPTH)
        if cam.shape[0] < 3:
            return None
        if self._pinhole is not None:
            px = project_lens_points(cam, self._pinhole)
        else:
            px = project_camera_points(cam, self.intrinsics)
        # Far outside the image the polygon is still exact; the clamp only keeps int32 safe.
        px = np.clip(px, -1e6, 1e6)
        return np.round(px * _SCALE).astype(np.int32)

    def _fill(self, image: Image, corners: NDArray[np.float64], color: Color | int) -> None:
        poly = self.project_polygon(corners)
        if poly is not None:
            cv2.fillPoly(image, [poly], color, lineType=cv2.LINE_8, shift=_SHIFT)

    def _faces_toward_camera(self, normal_xy: NDArray[np.float64] | None,
                             point_xyz: NDArray[np.float64]) -> bool:
        if normal_xy is None:
            return bool(self.position[2] > point_xyz[2])
        return float(normal_xy @ (self.position[:2] - point_xyz[:2])) > 0.0

    def _box_polygons(self, box: Box) -> list[tuple[NDArray[np.int32], Color]]:
        out = []
        for corners, normal in _box_faces(box):
            if not self._faces_toward_camera(normal, corners[0]):
                continue
            factor = 1.0 if normal is None else _side_factor(normal)
            poly = self.project_polygon(corners)
            if poly is not None:
                out.append((poly, _shade(self.config.furniture_color, factor)))
        return out

    # -- static background ---------------------------------------------------------------------

    def _render_background(self, rng: np.random.Generator) -> Image:
        cfg, room = self.config, self.scene.room
        img = np.empty(self._canvas_shape, dtype=np.uint8)
        img[:] = cfg.ceiling_color
        w, d, h = room.width, room.depth, room.wall_height
        walls = [((0.0, 0.0), (w, 0.0)), ((w, 0.0), (w, d)), ((w, d), (0.0, d)), ((0.0, d), (0.0, 0.0))]
        for (ax, ay), (bx, by) in walls:
            length = math.hypot(bx - ax, by - ay)
            n_panels = max(1, int(math.ceil(length / cfg.wall_panel)))
            for i in range(n_panels):
                s0, s1 = i / n_panels, (i + 1) / n_panels
                p0 = (ax + s0 * (bx - ax), ay + s0 * (by - ay))
                p1 = (ax + s1 * (bx - ax), ay + s1 * (by - ay))
                for z0, z1, color in ((cfg.baseboard_height, h, cfg.wall_colors[i % 2]),
                                      (0.0, cfg.baseboard_height, cfg.baseboard_color)):
                    if z1 > z0:
                        self._fill(img, np.array([[p0[0], p0[1], z0], [p1[0], p1[1], z0],
                                                  [p1[0], p1[1], z1], [p0[0], p0[1], z1]]), color)
        nx = max(1, int(math.ceil(w / cfg.floor_tile)))
        ny = max(1, int(math.ceil(d / cfg.floor_tile)))
        for i in range(nx):
            for j in range(ny):
                x0, x1 = i * cfg.floor_tile, min(w, (i + 1) * cfg.floor_tile)
                y0, y1 = j * cfg.floor_tile, min(d, (j + 1) * cfg.floor_tile)
                self._fill(img, np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0],
                                          [x0, y1, 0.0]]), cfg.floor_colors[(i + j) % 2])
        if cfg.texture_grain > 0:
            grain = rng.standard_normal(self._canvas_shape[:2]).astype(np.float32)
            grain = np.asarray(cv2.GaussianBlur(grain, (0, 0), 1.5), dtype=np.float32)
            grain *= cfg.texture_grain / max(float(grain.std()), 1e-6)
            img = np.clip(img.astype(np.float32) + grain[..., None], 0, 255).astype(np.uint8)
        # Far boxes first so nearer ones cover them (boxes do not interpenetrate).
        order = sorted(self._furniture, key=lambda bp: -math.hypot(
            0.5 * (bp[0].x0 + bp[0].x1) - self.position[0],
            0.5 * (bp[0].y0 + bp[0].y1) - self.position[1]))
        for _, polys in order:
            for poly, color in polys:
                cv2.fillPoly(img, [poly], color, lineType=cv2.LINE_8, shift=_SHIFT)
        return img

    @property
    def background(self) -> Image:
        """The empty room as this camera sees it, without noise or lighting change (read-only)."""
        return self._background

    # -- the robot and the people ------------------------------------------------------------

    def _facets(self, color: Color) -> tuple[Color, ...]:
        return tuple(_shade(color, _side_factor(n)) for n in self._facet_normals)

    def bodies(self, pose: NDArray[np.float64] | None,
               people: NDArray[np.float64] | None = None, person_radius: float = 0.25,
               person_height: float = 1.7) -> list[Body]:
        """The robot at ``pose`` (``(2,)`` or ``(3,)`` m, rad; None or NaN: not in view) and the
        people at ``people`` ``(P, 2)`` m (a NaN row: that person is away) as bodies."""
        out = []
        if pose is not None and np.all(np.isfinite(pose)):
            out.append(Body(np.asarray(pose[:2], dtype=float), self.scene.robot_radius,
                            self.scene.robot_height, self._facet_colors,
                            self.config.robot_top_color))
        if people is not None:
            for j, xy in enumerate(np.asarray(people, dtype=float).reshape(-1, 2)):
                if np.all(np.isfinite(xy)):
                    out.append(Body(xy, person_radius, person_height,
                                    self._person_facets[j % len(self._person_facets)],
                                    self.config.person_top_color))
        return out

    def _distance(self, body: Body) -> float:
        """Horizontal distance (m) from the camera to the body's axis: upright cylinders standing
        apart hide one another in this order."""
        return math.hypot(float(body.center[0] - self.position[0]),
                          float(body.center[1] - self.position[1]))

    def draw_bodies(self, image: Image, bodies: list[Body]) -> None:
        """Draw the bodies into the canvas ``image`` in place: every shadow first (on the floor,
        under any body), then the bodies far to near, each followed by the furniture that
        stands between it and the camera."""
        cfg = self.config
        if cfg.shadow_strength > 0:
            for body in bodies:
                ring = body.center + cfg.shadow_scale * body.radius * self._ring
                self._darken(image, np.column_stack([ring, np.zeros(len(ring))]),
                             1.0 - cfg.shadow_strength)
        for body in sorted(bodies, key=self._distance, reverse=True):
            self._draw_body(image, body)

    def _draw_body(self, image: Image, body: Body) -> None:
        ring = body.center + body.radius * self._ring
        n = ring.shape[0]
        h = body.height
        for i in range(n):
            normal = self._facet_normals[i]
            mid = 0.5 * (ring[i] + ring[(i + 1) % n])
            if float(normal @ (self.position[:2] - mid)) <= 0.0:
                continue
            a, b = ring[i], ring[(i + 1) % n]
            quad = np.array([[a[0], a[1], 0.0], [b[0], b[1], 0.0], [b[0], b[1], h], [a[0], a[1], h]])
            self._fill(image, quad, body.facet_colors[i])
        if self.position[2] > h:
            self._fill(image, np.column_stack([ring, np.full(n, h)]), body.top_color)
        for box, polys in self._furniture:
            if _ray_enters_box(self.position[:2], body.center, box):
                for poly, color in polys:
                    cv2.fillPoly(image, [poly], color, lineType=cv2.LINE_8, shift=_SHIFT)

    def _darken(self, image: Image, corners: NDArray[np.float64], factor: float) -> None:
        poly = self.project_polygon(corners)
        if poly is None:
            return
        x, y, bw, bh = cv2.boundingRect(poly >> _SHIFT)
        x0, y0 = max(x - 1, 0), max(y - 1, 0)
        x1, y1 = min(x + bw + 2, image.shape[1]), min(y + bh + 2, image.shape[0])
        if x1 <= x0 or y1 <= y0:
            return
        mask = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        offset = np.array([x0, y0], dtype=np.int32) << _SHIFT
        cv2.fillPoly(mask, [poly - offset], 255, lineType=cv2.LINE_8, shift=_SHIFT)
        roi = image[y0:y1, x0:x1]
        inside = mask > 0
        roi[inside] = (roi[inside] * factor).astype(np.uint8)

    def body_mask(self, body: Body, hiding: Sequence[Body] = ()) -> NDArray[np.bool_]:
        """Pixels ``(height, width)`` of the image where ``body`` is visible: its whole
        silhouette (no shadow), minus what occluding furniture and the nearer of the bodies
        ``hiding`` cover."""
        marked = np.zeros(self._canvas_shape[:2], dtype=np.uint8)
        self._mark_silhouette(marked, body, 255)
        for box, polys in self._furniture:
            if _ray_enters_box(self.position[:2], body.center, box):
                cv2.fillPoly(marked, [p for p, _ in polys], 0, lineType=cv2.LINE_8, shift=_SHIFT)
        near = self._distance(body)
        for other in hiding:
            if other is not body and self._distance(other) < near:
                self._mark_silhouette(marked, other, 0)
        if self._canvas is not None:
            marked = through_lens(marked, self._canvas, cv2.INTER_NEAREST)
        return marked > 0

    def robot_mask(self, pose: NDArray[np.float64],
                   people: NDArray[np.float64] | None = None, person_radius: float = 0.25,
                   person_height: float = 1.7) -> NDArray[np.bool_]:
        """Pixels ``(height, width)`` where the robot at pose ``(3,)`` is visible: its whole
        silhouette (no shadow), minus what occluding furniture and the people at ``people``
        ``(P, 2)`` m standing nearer the camera hide."""
        if not np.all(np.isfinite(pose)):
            return np.zeros(self.shape[:2], dtype=bool)
        robot, *others = self.bodies(pose, people, person_radius, person_height)
        return self.body_mask(robot, others)

    def _mark_silhouette(self, mask: Image, body: Body, value: int) -> None:
        ring = body.center + body.radius * self._ring
        n = ring.shape[0]
        h = body.height
        for i in range(n):
            a, b = ring[i], ring[(i + 1) % n]
            self._fill(mask, np.array([[a[0], a[1], 0.0], [b[0], b[1], 0.0],
                                       [b[0], b[1], h], [a[0], a[1], h]]), value)
        self._fill(mask, np.column_stack([ring, np.full(n, h)]), value)

    def clean_frame(self, pose: NDArray[np.float64] | None,
                    people: NDArray[np.float64] | None = None, person_radius: float = 0.25,
                    person_height: float = 1.7) -> Image:
        """Background plus the robot at ``pose`` ``(3,)`` or ``(2,)`` (None or NaN: not in the
        room) and the people at ``people`` ``(P, 2)`` m (NaN rows: away), noise-free."""
        bodies = self.bodies(pose, people, person_radius, person_height)
        if not bodies:
            return self._background.copy()
        img = self._canvas_background.copy()
        self.draw_bodies(img, bodies)
        return img if self._canvas is None else through_lens(img, self._canvas)

    def frame(self, pose: NDArray[np.float64] | None, gain: float,
              rng: np.random.Generator, people: NDArray[np.float64] | None = None,
              person_radius: float = 0.25, person_height: float = 1.7) -> Image:
        """One camera frame: the clean frame (:meth:`clean_frame`) scaled by the lighting
        ``gain`` plus sensor noise."""
        img = self.clean_frame(pose, people, person_radius, person_height)
        if self.config.sensor_noise <= 0:
            return np.asarray(cv2.convertScaleAbs(img, alpha=gain), dtype=np.uint8)
        uniform = np.frombuffer(rng.bytes(img.size), dtype=np.uint8).reshape(img.shape)
        noise = cv2.LUT(uniform, _noise_table(self.config.sensor_noise))
        return np.asarray(cv2.addWeighted(img, gain, noise, 1.0, -128.0), dtype=np.uint8)


@functools.lru_cache(maxsize=8)
def _noise_table(sigma: float) -> NDArray[np.uint8]:
    """Lookup table turning uniform bytes into Gaussian noise of std sigma, offset by 128.

    Quantile mapping of 256 equiprobable levels: cheaper than drawing floats per pixel. The
    table is cached and shared, hence read-only.
    """
    q = ndtri((np.arange(256) + 0.5) / 256.0)
    table = np.clip(np.round(128.0 + sigma * q), 0, 255).astype(np.uint8)
    table.setflags(write=False)
    return table


# ----------------------------------------------------------------------------------------------
# Streams
# ----------------------------------------------------------------------------------------------


def lighting_gains(timestamps: NDArray[np.float64], config: RenderConfig,
                   rng: np.random.Generator) -> NDArray[np.float64]:
    """Brightness factor per frame ``(T,)``: a slow sinusoid of random phase times flicker."""
    t = np.asarray(timestamps, dtype=float)
    phase = rng.uniform(0.0, 2.0 * np.pi)
    slow = 1.0 + config.light_amplitude * np.sin(2.0 * np.pi * t / config.light_period + phase)
    flicker = rng.random(t.shape[0]) < config.flicker_probability
    sign = np.where(rng.random(t.shape[0]) < 0.5, -1.0, 1.0)
    return slow * np.where(flicker, 1.0 + sign * config.flicker_amplitude, 1.0)


def render_frames(
    scene: RenderScene,
    poses: NDArray[np.float64],
    timestamps: NDArray[np.float64],
    config: RenderConfig,
    rng: np.random.Generator,
    cameras: Iterable[int] | None = None,
) -> Iterator[tuple[Image, ...]]:
    """Stream the run: one tuple of frames (one per selected camera) per time step.

    poses: ``(T, 3)`` true robot poses (m, rad); a NaN row renders the empty room (e.g. frames
    before the robot enters, to let a background model settle). timestamps: ``(T,)`` s.
    cameras: indices to render (default all). The same generator state gives the same frames.
    """
    p = np.asarray(poses, dtype=float)
    t = np.asarray(timestamps, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or t.shape != (p.shape[0],):
        raise RenderError(f"poses must be (T, 3) and timestamps (T,), got {p.shape} and {t.shape}")
    yield from render_motion(scene, SceneMotion.of_poses(p, scene.n_cameras), t, config, rng,
                             cameras)


def render_motion(
    scene: RenderScene,
    motion: SceneMotion,
    timestamps: NDArray[np.float64],
    config: RenderConfig,
    rng: np.random.Generator,
    cameras: Iterable[int] | None = None,
) -> Iterator[tuple[Image, ...]]:
    """Stream a run whose robot, people and cameras move as ``motion`` says: one tuple of
    frames (one per selected camera) per time step ``timestamps`` ``(T,)`` s.

    A camera whose pose in ``motion.camera_track`` changes (a bump) renders from its new pose
    from that frame on, with the same texture grain (fixed in its image). Draws from ``rng``
    exactly as :func:`render_frames` does, so a motion of the robot alone gives its frames.
    """
    t = np.asarray(timestamps, dtype=float)
    n = scene.n_cameras
    if motion.robot.shape[:2] != (t.shape[0], n) or t.ndim != 1:
        raise RenderError(f"motion of {motion.robot.shape[:2]} (frames, cameras) does not match "
                          f"{t.shape} timestamps and {n} cameras")
    track = motion.camera_track
    if track is not None and track.shape[2] != scene.camera_dim:
        raise RenderError(f"camera_track has {track.shape[2]} pose numbers per camera, the "
                          f"scene's cameras {scene.camera_dim}")
    chosen = list(range(n)) if cameras is None else list(cameras)
    texture_rngs = rng.spawn(len(chosen))
    # A moved camera draws its grain again from the same start, so only the geometry moves.
    unused = [copy.deepcopy(g) for g in texture_rngs] if track is not None else []
    renderers = [CameraRenderer(scene, k, config, g) for k, g in zip(chosen, texture_rngs, strict=True)]
    gains = lighting_gains(t, config, rng)
    noise_rngs = rng.spawn(len(chosen))
    away = np.full(2, np.nan)
    for i in range(t.shape[0]):
        group = []
        for j, k in enumerate(chosen):
            if track is not None and not np.array_equal(track[i, k], renderers[j].camera):
                moved = np.array(scene.cameras)
                moved[k] = track[i, k]
                renderers[j] = CameraRenderer(replace(scene, cameras=moved), k, config,
                                              copy.deepcopy(unused[j]))
            people = np.where(motion.present[:, i, None], motion.people[:, i, k], away)
            group.append(renderers[j].frame(motion.robot[i, k], float(gains[i]), noise_rngs[j],
                                            people, motion.person_radius,
                                            motion.person_height))
        yield tuple(group)


def write_video(path: str | Path, frames: Iterable[Image], fps: float) -> int:
    """Write a frame stream to a video file (codec from the suffix: .avi MJPG, else mp4v).

    Returns the number of frames written; raises :class:`RenderError` if no writer opens.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise RenderError(f"video frame rate must be positive, got {fps}")
    out = Path(path)
    fourcc = cv2.VideoWriter.fourcc(*("MJPG" if out.suffix.lower() == ".avi" else "mp4v"))
    writer: cv2.VideoWriter | None = None
    count = 0
    try:
        for frame in frames:
            if writer is None:
                writer = cv2.VideoWriter(str(out), fourcc, float(fps), (frame.shape[1], frame.shape[0]))
                if not writer.isOpened():
                    raise RenderError(f"cannot open a video writer for {out}")
            writer.write(frame)
            count += 1
    finally:
        if writer is not None:
            writer.release()
    return count


def write_png_sequence(directory: str | Path, frames: Iterable[Image], prefix: str = "frame") -> int:
    """Write frames as ``<prefix>_000000.png ...`` into ``directory`` (created); returns the count."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    count = 0
    for i, frame in enumerate(frames):
        if not cv2.imwrite(str(d / f"{prefix}_{i:06d}.png"), frame):
            raise RenderError(f"cannot write {d / f'{prefix}_{i:06d}.png'}")
        count += 1
    return count
