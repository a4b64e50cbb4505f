"""A building laid out from a seed: rooms on both sides of a corridor, wall cameras, a drive.

A scenario file with a ``[building]`` table is expanded here into an ordinary
:class:`~slacbench.datasets.scenario.Scenario`, so the simulator, laser, map, rendering and
every estimator work on it unchanged:

- the floor ``width x depth`` (m) is the scenario's ``room``; a corridor runs along x across
  the whole floor, with ``ceil(rooms / 2)`` rooms north of it and ``floor(rooms / 2)`` south;
- interior walls (corridor walls with a door gap per room, partitions between rooms) are
  full-height boxes in ``room.furniture``, so they block the laser and hide the robot from
  cameras; furniture boxes stand in the middle of each room;
- wall cameras are mounted on the walls of each room and of the corridor, looking into it;
  they are ordered round-robin over corridor and rooms, so the first N are spread over the
  building (a sweep's ``n_cameras = N`` keeps them);
- the drive is a ``custom`` closed route: along the corridor, through each room's door, one
  lap of the room inset by ``route_margin`` and out again (north rooms going east, south rooms
  coming back west). It is driven by the simulator's path follower and checked to keep the
  robot's radius clear of every wall and box. The route turns around inside rooms only, so
  with one or two rooms it only crosses the corridor.

Room widths, the corridor's position, doors, camera mounts and furniture are drawn from
``numpy.random.default_rng(layout_seed)`` only: the same config gives the same building.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import CameraIntrinsics, project
from slacbench.core.settings import setting
from slacbench.datasets.scenario import (
    MAX_FRAME_RATE,
    MAX_ROBOT_SPEED,
    Box,
    CameraMount,
    RobotConfig,
    RoomConfig,
    Scenario,
    ScenarioError,
    SectionSettings,
)
from slacbench.datasets.simulator import (
    camera_intrinsics_of,
    clearance,
    planned_drive_exit,
    sight_blocked,
)

#: Distance (m) of a camera's optical centre from the wall face it is mounted on (its bracket).
_BRACKET = 0.02
#: Closest a camera sits to a room corner or a door jamb (m).
_CAMERA_CLEARANCE = 0.3
#: Shortest side (m) of the lap driven inside a room.
_MIN_LAP_SIDE = 1.0
#: Gap (m) kept between the lap and the furniture in the middle of a room, beyond the robot's
#: radius: the path follower cuts the lap's corners.
_FURNITURE_GAP = 0.5
#: Shortest side (m) of a furniture box, and the least space (m) between two boxes.
_MIN_FURNITURE_SIDE = 0.5
_FURNITURE_SPACING = 0.3
#: Angle (deg) between a corridor side-wall camera's axis and the corridor.
_CORRIDOR_CAMERA_ANGLE = 25.0


#: The largest building the layout takes: a floor side (m) and counts. The camera placement
#: searches every room's lap (a point every 0.2 m) for each camera, so its work grows with the
#: floor's size times the cameras; past these limits a layout would run for hours, and they are
#: far above any one floor of a real building (building-100cam is 40 x 16 m, 8 cameras a room).
_MAX_FLOOR_SIDE = 200.0
_MAX_COUNTS = {"rooms": 50, "cameras_per_room": 20, "cameras_per_corridor": 100,
               "furniture_per_room": 20}


def _length(default: float, doc: str) -> Any:
    return setting(default, unit="m", low=0, low_open=True, doc=doc)


@dataclass(frozen=True)
class BuildingConfig(SectionSettings):
    """A building (the ``[building]`` table of a scenario file).

    width, depth: the floor (m); rooms: number of rooms (north row ``ceil(rooms / 2)``, south
    row the rest); corridor_width, door_width, wall_thickness, wall_height (m);
    cameras_per_room, cameras_per_corridor: wall cameras; ceiling_cameras_per_room: reserved
    for ceiling cameras, which need the 6-DOF camera model (only 0 today);
    camera_mount_height: height of the wall cameras above the floor (m); furniture_per_room:
    boxes in the middle of each room; route_margin: distance (m) of the lap inside each room
    from its walls; speed (m/s) and rate (Hz) of the drive; duration (s): 0 drives the route
    once, a longer duration goes on around it; layout_seed: the seed of the layout.
    """

    toml_table: ClassVar[str] = "building"

    # The layout's size limits (_MAX_FLOOR_SIDE, _MAX_COUNTS) bound its run time, not what a
    # building can be: they are checked in _check.
    width: float = _length(30.0, "the floor along x")
    depth: float = _length(20.0, "the floor along y")
    rooms: int = setting(6, low=1, doc="number of rooms")
    corridor_width: float = _length(2.4, "width of the corridor along x")
    door_width: float = _length(1.2, "width of each room's door")
    wall_thickness: float = _length(0.1, "thickness of the interior walls")
    wall_height: float = _length(2.5, "height of every wall")
    cameras_per_room: int = setting(3, low=0, doc="wall cameras in each room")
    cameras_per_corridor: int = setting(6, low=0, doc="wall cameras in the corridor")
    ceiling_cameras_per_room: int = setting(0, doc="reserved: only 0 (6-DOF cameras needed)")
    camera_mount_height: float = _length(1.2, "height of the wall cameras above the floor")
    furniture_per_room: int = setting(2, low=0, doc="boxes in each room")
    route_margin: float = _length(1.5, "distance of the lap in each room from its walls")
    speed: float = setting(0.5, unit="m/s", low=0, low_open=True, high=MAX_ROBOT_SPEED,
                           doc="the drive's speed")
    rate: float = setting(5.0, unit="Hz", low=0, low_open=True, high=MAX_FRAME_RATE,
                          doc="the frame rate")
    duration: float = setting(0.0, unit="s", low=0,
                              doc="0: the route once; longer: on around it")
    layout_seed: int = setting(0, low=0, doc="the seed of the layout")

    def _check(self) -> None:
        for name in ("width", "depth"):
            if getattr(self, name) > _MAX_FLOOR_SIDE:
                raise ScenarioError(f"[building] {name} {getattr(self, name):g} m is above the "
                                    f"{_MAX_FLOOR_SIDE:g} m the layout takes")
        for name, limit in _MAX_COUNTS.items():
            if getattr(self, name) > limit:
                raise ScenarioError(f"[building] {name} {getattr(self, name)} is above the "
                                    f"{limit} the layout takes")
        if self.ceiling_cameras_per_room != 0:
            raise ScenarioError(f"[building] ceiling_cameras_per_room must be 0 (got "
                                f"{self.ceiling_cameras_per_room}): ceiling cameras need the "
                                "6-DOF camera model; the planar model has wall cameras only")
        if self.camera_mount_height > self.wall_height:
            raise ScenarioError(f"[building] camera_mount_height {self.camera_mount_height:g} m "
                                f"is above the walls (wall_height {self.wall_height:g} m)")
        if self.door_width / 2 + _CAMERA_CLEARANCE > self.route_margin:
            # the door faces the lap's near side, so it lies route_margin or more off the corners
            raise ScenarioError(f"[building] door_width {self.door_width:g} m is too wide for "
                                f"route_margin {self.route_margin:g} m (at most "
                                f"{2 * (self.route_margin - _CAMERA_CLEARANCE):g} m)")
        if self.corridor_width < 2 * _CAMERA_CLEARANCE:
            raise ScenarioError(f"[building] corridor_width {self.corridor_width:g} m is too "
                                "narrow to drive")
        self.check_fit(self.route_margin * 2 + _MIN_LAP_SIDE)

    def check_fit(self, side: float) -> None:
        """Refuse a floor too small for its rooms when each needs ``side`` m or more a side."""
        for row in (self.north_rooms, self.rooms - self.north_rooms):
            if row and self.width - (row - 1) * self.wall_thickness < row * side:
                raise ScenarioError(
                    f"[building] rooms: {row} rooms in a row need a floor at least "
                    f"{row * side + (row - 1) * self.wall_thickness:g} m wide (width = "
                    f"{self.width:g} m, rooms at least {side:g} m a side for {self._sizing})")
        rows = 2 if self.rooms > 1 else 1
        need = rows * side + self.corridor_width + rows * self.wall_thickness
        if self.depth < need:
            raise ScenarioError(f"[building] depth {self.depth:g} m is below the {need:g} m that "
                                f"{rows} row(s) of rooms at least {side:g} m deep (for "
                                f"{self._sizing}) and a {self.corridor_width:g} m corridor need")

    @property
    def _sizing(self) -> str:
        """The keys that set the least size of a room, for messages."""
        return f"route_margin {self.route_margin:g} m, furniture_per_room {self.furniture_per_room}"

    @property
    def north_rooms(self) -> int:
        """Rooms north of the corridor (the rest are south of it)."""
        return (self.rooms + 1) // 2

    def min_room_side(self, robot_radius: float) -> float:
        """Shortest side (m) a room may have: its lap, inset by route_margin, at least 1 m,
        and wide enough inside to hold furniture clear of a robot of ``robot_radius`` m."""
        lap = _MIN_LAP_SIDE
        if self.furniture_per_room:
            # room for a grid of the smallest boxes, with the spacing _furniture keeps
            grid = math.ceil(math.sqrt(self.furniture_per_room))
            inside = grid * _MIN_FURNITURE_SIDE + (grid - 1) * _FURNITURE_SPACING
            lap = max(lap, 2 * (robot_radius + _FURNITURE_GAP) + inside)
        return 2 * self.route_margin + lap


@dataclass(frozen=True)
class CameraView:
    """What a wall camera sees: its intrinsics, its mount height (m) and the height (m) of the
    robot's detected point above the floor."""

    intrinsics: CameraIntrinsics
    mount_height: float
    point_height: float

    def __post_init__(self) -> None:
        if not self.mount_height > self.point_height:
            raise ScenarioError(f"[building] camera_mount_height {self.mount_height:g} m must be "
                                f"above the robot's detected point ([robot] "
                                f"detected_point_height {self.point_height:g} m)")


@dataclass(frozen=True)
class Space:
    """A room or the corridor: its free rectangle ``[x0, x1] x [y0, y1]`` (m) inside its walls,
    and for a room the x (m) of the centre of its door and whether it lies north of the
    corridor."""

    x0: float
    y0: float
    x1: float
    y1: float
    door_x: float = math.nan
    north: bool = True


@dataclass(frozen=True)
class Layout:
    """The drawn building: the corridor, the rooms (north row west to east, then south row
    west to east), interior walls and furniture as boxes, and the camera mounts per space
    (corridor first, then the rooms in order)."""

    corridor: Space
    rooms: tuple[Space, ...]
    walls: tuple[Box, ...]
    furniture: tuple[Box, ...]
    mounts: tuple[tuple[CameraMount, ...], ...]


def _row_spans(rng: np.random.Generator, n: int, config: BuildingConfig,
               robot_radius: float) -> list[tuple[float, float]]:
    """x ranges (m) of ``n`` rooms side by side across the floor, separated by partitions."""
    t, side = config.wall_thickness, config.min_room_side(robot_radius)
    free = config.width - (n - 1) * t
    widths = side + (free - n * side) * rng.dirichlet(np.full(n, 6.0))
    spans, x = [], 0.0
    for w in widths:
        spans.append((x, x + float(w)))
        x += float(w) + t
    if spans:
        spans[-1] = (spans[-1][0], config.width)  # the last room ends on the outer wall exactly
    return spans


def _wall_with_doors(x_from: float, x_to: float, y0: float, y1: float, height: float,
                     doors: list[tuple[float, float]]) -> list[Box]:
    """The boxes of a wall along x from ``x_from`` to ``x_to`` (m), thickness ``y0..y1``, with
    the door gaps ``[(start, end)]`` (m) left open."""
    boxes, x = [], x_from
    for a, b in sorted(doors):
        if a > x:
            boxes.append(Box(x, y0, a, y1, height))
        x = b
    if x_to > x:
        boxes.append(Box(x, y0, x_to, y1, height))
    return boxes


def _lap_points(room: Space, margin: float) -> NDArray[np.float64]:
    """Points ``(N, 2)`` (m) every 0.2 m along the lap driven in ``room``, ``margin`` m off
    its walls."""
    x0, x1, y0, y1 = room.x0 + margin, room.x1 - margin, room.y0 + margin, room.y1 - margin
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
    legs = [np.linspace(a, b, max(2, int(math.hypot(*(b - a)) / 0.2)), endpoint=False)
            for a, b in zip(corners[:-1], corners[1:], strict=True)]
    return np.concatenate(legs)


def _room_cameras(rng: np.random.Generator, room: Space, config: BuildingConfig,
                  door_side_y: float, view: CameraView,
                  furniture: tuple[Box, ...]) -> list[CameraMount]:
    """``cameras_per_room`` mounts spread around the room's walls (evenly from a random start),
    off its corners and its door; each is moved a little along its wall and turned to the
    place and yaw, among candidates jittered by ``rng``, that sees the most of the room's lap
    past its ``furniture``."""
    w, d = room.x1 - room.x0, room.y1 - room.y0
    perimeter = 2 * (w + d)
    k = config.cameras_per_room
    phase = rng.random()
    lap = _lap_points(room, config.route_margin)
    # The walls walked counter-clockwise from the south-west corner: start, direction, length.
    walls = (((room.x0, room.y0), (1, 0), w), ((room.x1, room.y0), (0, 1), d),
             ((room.x1, room.y1), (-1, 0), w), ((room.x0, room.y1), (0, -1), d))
    ends = np.cumsum([length for _, _, length in walls])
    half_gap = config.door_width / 2 + _CAMERA_CLEARANCE

    def on_wall(at: float) -> tuple[float, float, float]:
        """The mount (x, y in m, inward normal in rad) ``at`` m along the walk."""
        wall = min(int(np.searchsorted(ends, at % perimeter)), 3)
        (sx, sy), (ux, uy), length = walls[wall]
        s = min(max(at % perimeter - (ends[wall] - length), _CAMERA_CLEARANCE),
                length - _CAMERA_CLEARANCE)
        x, y = sx + ux * s, sy + uy * s
        if uy == 0 and abs(sy - door_side_y) < 1e-9 and abs(x - room.door_x) < half_gap:
            # Off the door, to the side with more wall left.
            x = room.door_x + (half_gap if room.door_x < (room.x0 + room.x1) / 2 else -half_gap)
        nx, ny = -uy, ux  # inward normal of a counter-clockwise walk
        return x + nx * _BRACKET, y + ny * _BRACKET, math.atan2(ny, nx)

    turns = np.radians(np.linspace(-70.0, 70.0, 21))
    mounts = []
    for j in range(k):
        best = (-1, 0.0, 0.0, 0.0)
        for shift in np.linspace(-0.25, 0.25, 5):
            x, y, inward = on_wall((phase + j + shift) / k * perimeter)
            yaws = inward + turns + math.radians(rng.uniform(-3.5, 3.5))
            poses = np.column_stack([np.full(yaws.size, x), np.full(yaws.size, y), yaws])
            in_view = project(np.tile(lap, (yaws.size, 1)), np.repeat(poses, len(lap), axis=0),
                              view.intrinsics, view.mount_height - view.point_height)[2]
            clear = ~sight_blocked(lap, poses[0], view.mount_height, view.point_height,
                                   furniture)
            seen = (in_view.reshape(yaws.size, len(lap)) & clear).sum(axis=1)
            i = int(np.argmax(seen))
            if seen[i] > best[0]:
                best = (int(seen[i]), x, y, float(yaws[i]))
        _, x, y, yaw = best
        yaw_deg = math.degrees(math.atan2(math.sin(yaw), math.cos(yaw)))
        mounts.append(CameraMount(x, y, yaw_deg, config.camera_mount_height))
    return mounts


def _corridor_cameras(rng: np.random.Generator, corridor: Space, config: BuildingConfig,
                      door_gaps: list[tuple[float, float, bool]]) -> list[CameraMount]:
    """``cameras_per_corridor`` mounts: one on each end wall looking along the corridor, the
    rest on its side walls (alternately south and north, off the doors) looking along it toward
    its farther end, ``_CORRIDOR_CAMERA_ANGLE`` off its axis."""
    k = config.cameras_per_corridor
    mid_y = (corridor.y0 + corridor.y1) / 2
    h = config.camera_mount_height
    mounts = []
    if k >= 1:
        mounts.append(CameraMount(corridor.x0 + _BRACKET, mid_y, 0.0, h))
    if k >= 2:
        mounts.append(CameraMount(corridor.x1 - _BRACKET, mid_y, 180.0, h))
    n_side = max(0, k - 2)
    span = corridor.x1 - corridor.x0
    for j in range(n_side):
        north = j % 2 == 1
        x = corridor.x0 + (j + 0.5 + rng.uniform(-0.3, 0.3)) / n_side * span
        x = min(max(x, corridor.x0 + _CAMERA_CLEARANCE), corridor.x1 - _CAMERA_CLEARANCE)
        for a, b, door_north in door_gaps:
            if door_north == north and a - _CAMERA_CLEARANCE < x < b + _CAMERA_CLEARANCE:
                # off the door, on the nearer jamb's side unless the corridor ends there
                before, after = a - _CAMERA_CLEARANCE, b + _CAMERA_CLEARANCE
                fits_before = before >= corridor.x0 + _CAMERA_CLEARANCE
                x = before if fits_before and (x - a < b - x or after > corridor.x1
                                               - _CAMERA_CLEARANCE) else after
        y = corridor.y1 - _BRACKET if north else corridor.y0 + _BRACKET
        east = x < (corridor.x0 + corridor.x1) / 2
        inward = -_CORRIDOR_CAMERA_ANGLE if north else _CORRIDOR_CAMERA_ANGLE
        yaw = inward if east else 180.0 - inward
        mounts.append(CameraMount(x, y, (yaw + 180.0) % 360.0 - 180.0, h))
    return mounts


def _furniture(rng: np.random.Generator, room: Space, config: BuildingConfig,
               robot_radius: float) -> list[Box]:
    """``furniture_per_room`` boxes (tables, desks, cabinets: 0.5..1.6 m, 0.45..1.0 m tall)
    inside the room's lap, clear of it by the robot's radius and a gap, not touching each
    other."""
    inset = config.route_margin + robot_radius + _FURNITURE_GAP
    x0, x1, y0, y1 = room.x0 + inset, room.x1 - inset, room.y0 + inset, room.y1 - inset
    if config.furniture_per_room == 0:
        return []
    # Whole arrangements are redrawn until one fits: a large first box can leave no space.
    for _arrangement in range(50):
        boxes: list[Box] = []
        for _attempt in range(50 * config.furniture_per_room):
            w = rng.uniform(_MIN_FURNITURE_SIDE, min(1.6, x1 - x0))
            d = rng.uniform(_MIN_FURNITURE_SIDE, min(1.6, y1 - y0))
            bx, by = rng.uniform(x0, x1 - w), rng.uniform(y0, y1 - d)
            box = Box(bx, by, bx + w, by + d, float(rng.uniform(0.45, 1.0)))
            gap = _FURNITURE_SPACING
            if all(box.x0 > o.x1 + gap or box.x1 < o.x0 - gap or box.y0 > o.y1 + gap
                   or box.y1 < o.y0 - gap for o in boxes):
                boxes.append(box)
                if len(boxes) == config.furniture_per_room:
                    return boxes
    raise ScenarioError(f"[building] furniture_per_room: {config.furniture_per_room} boxes do "
                        f"not fit inside the lap of a room of {room.x1 - room.x0:.2f} x "
                        f"{room.y1 - room.y0:.2f} m (fewer boxes, or a smaller route_margin)")


def _door_range(x0: float, x1: float, config: BuildingConfig) -> tuple[float, float]:
    """Where (m) the centre of the door of a room spanning ``x0..x1`` may lie: facing the near
    side of its lap, off the lap's corners."""
    return x0 + config.route_margin + _CAMERA_CLEARANCE, x1 - config.route_margin - \
        _CAMERA_CLEARANCE


def _align_end_doors(rng: np.random.Generator, rooms: list[Space],
                     config: BuildingConfig) -> list[Space]:
    """``rooms`` with the doors of the westmost and of the eastmost north and south rooms
    facing each other across the corridor: the route crosses the corridor there, and doors a
    little apart would ask the robot for an S-bend sharper than it can steer."""
    north = [r for r in rooms if r.north]
    south = [r for r in rooms if not r.north]
    if not south:
        return rooms
    aligned = {}
    for a, b in ((north[0], south[0]), (north[-1], south[-1])):
        lo = max(_door_range(a.x0, a.x1, config)[0], _door_range(b.x0, b.x1, config)[0])
        hi = min(_door_range(a.x0, a.x1, config)[1], _door_range(b.x0, b.x1, config)[1])
        if hi >= lo:
            x = float(rng.uniform(lo, hi))
            aligned[id(a)] = dataclasses.replace(a, door_x=x)
            aligned[id(b)] = dataclasses.replace(b, door_x=x)
    return [aligned.get(id(r), r) for r in rooms]


@functools.lru_cache(maxsize=16)  # a sweep builds the same building for each of its runs
def draw_layout(config: BuildingConfig, robot_radius: float, view: CameraView) -> Layout:
    """The building ``config`` describes for a robot of ``robot_radius`` m and wall cameras
    seeing as ``view``, drawn from its ``layout_seed`` (a pure function)."""
    rng = np.random.default_rng(config.layout_seed)
    t, cw = config.wall_thickness, config.corridor_width
    side = config.min_room_side(robot_radius)
    config.check_fit(side)
    n_north = config.north_rooms
    n_south = config.rooms - n_north
    if n_south:
        free = config.depth - cw - 2 * t
        south_depth = float(free * rng.uniform(0.4, 0.6))
        south_depth = min(max(south_depth, side), free - side)
        corridor = Space(0.0, south_depth + t, config.width, south_depth + t + cw)
    else:
        corridor = Space(0.0, 0.0, config.width, cw)
    rooms = []
    for north, n in ((True, n_north), (False, n_south)):
        y0, y1 = (corridor.y1 + t, config.depth) if north else (0.0, corridor.y0 - t)
        for a, b in _row_spans(rng, n, config, robot_radius):
            lo, hi = _door_range(a, b, config)
            rooms.append(Space(a, y0, b, y1, float(rng.uniform(lo, hi)), north))
    rooms = _align_end_doors(rng, rooms, config)
    h = config.wall_height
    half = config.door_width / 2
    walls: list[Box] = []
    for north in (True, False):
        row = [r for r in rooms if r.north == north]
        if not row:
            continue
        y0, y1 = (corridor.y1, corridor.y1 + t) if north else (corridor.y0 - t, corridor.y0)
        walls += _wall_with_doors(0.0, config.width, y0, y1, h,
                                  [(r.door_x - half, r.door_x + half) for r in row])
        walls += [Box(west.x1, west.y0, east.x0, west.y1, h)
                  for west, east in zip(row[:-1], row[1:], strict=True)]
    door_gaps = [(r.door_x - half, r.door_x + half, r.north) for r in rooms]
    mounts = [tuple(_corridor_cameras(rng, corridor, config, door_gaps))]
    furniture = [tuple(_furniture(rng, r, config, robot_radius)) for r in rooms]
    mounts += [tuple(_room_cameras(rng, r, config, r.y0 if r.north else r.y1, view, boxes))
               for r, boxes in zip(rooms, furniture, strict=True)]
    return Layout(corridor, tuple(rooms), tuple(walls), tuple(b for f in furniture for b in f),
                  tuple(mounts))


def route_waypoints(layout: Layout, config: BuildingConfig) -> NDArray[np.float64]:
    """The closed route ``(W, 2)`` (m): north rooms west to east, then south rooms east to west;
    for each room the corridor point opposite its door, the door, the lap's near side behind
    it, the lap's four corners (the nearer near corner first), and back out. The route's end joins
    its start with no U-turn: the robot turns around inside the rooms only."""
    mid_y = (layout.corridor.y0 + layout.corridor.y1) / 2
    m, t = config.route_margin, config.wall_thickness
    north = sorted((r for r in layout.rooms if r.north), key=lambda r: r.door_x)
    south = sorted((r for r in layout.rooms if not r.north), key=lambda r: -r.door_x)
    points: list[tuple[float, float]] = []
    for r in north + south:
        near_y, far_y = (r.y0 + m, r.y1 - m) if r.north else (r.y1 - m, r.y0 + m)
        # Lap toward the nearer corner first, so that the robot comes back to the door along
        # the longer stretch and is straight before it turns through it.
        ahead, behind = sorted((r.x0 + m, r.x1 - m), key=lambda x: abs(x - r.door_x))
        # The door's own centre is a waypoint: aimed at, the robot passes through it however
        # it came out of its last turn.
        door_y = r.y0 - t / 2 if r.north else r.y1 + t / 2
        points += [(r.door_x, mid_y), (r.door_x, door_y), (r.door_x, near_y), (ahead, near_y),
                   (ahead, far_y), (behind, far_y), (behind, near_y), (r.door_x, near_y),
                   (r.door_x, door_y), (r.door_x, mid_y)]
    out = [points[0]]
    for p in points[1:]:
        if math.hypot(p[0] - out[-1][0], p[1] - out[-1][1]) > 1e-9:
            out.append(p)
    if math.hypot(out[-1][0] - out[0][0], out[-1][1] - out[0][1]) < 1e-9:
        out.pop()  # the route closes on its first point
    return np.array(out, dtype=float)


def route_length(waypoints: NDArray[np.float64]) -> float:
    """Length (m) of the closed polyline through ``waypoints`` ``(W, 2)`` (m), back to the start."""
    legs = np.diff(np.vstack([waypoints, waypoints[:1]]), axis=0)
    return float(np.hypot(legs[:, 0], legs[:, 1]).sum())


def building_scenario(config: BuildingConfig, base: Scenario) -> Scenario:
    """``base`` with its room, drive and camera mounts replaced by the building's.

    base supplies everything the building does not lay out: the robot's body and turn rate,
    camera intrinsics and noise, odometry, priors, beacons and the other tables. Raises
    ScenarioError when the drive as the robot follows it would touch a wall or a box.
    """
    robot = base.robot
    if config.door_width < 2 * robot.radius:
        raise ScenarioError(f"[building] door_width {config.door_width:g} m is narrower than "
                            f"the robot ({2 * robot.radius:g} m)")
    view = CameraView(camera_intrinsics_of(base), config.camera_mount_height,
                      robot.detected_point_height)
    layout = draw_layout(config, robot.radius, view)
    room = RoomConfig(width=config.width, depth=config.depth, wall_height=config.wall_height,
                      furniture=layout.walls + layout.furniture)
    waypoints = route_waypoints(layout, config)
    tour = route_length(waypoints) / config.speed
    if 0 < config.duration < tour:
        raise ScenarioError(f"[building] duration {config.duration:g} s is shorter than one tour "
                            f"of the route ({tour:.1f} s at {config.speed:g} m/s)")
    duration = config.duration if config.duration > 0 else math.ceil(tour * config.rate) / \
        config.rate
    drive = dataclasses.replace(robot, path="custom", speed=config.speed, rate=config.rate,
                                duration=duration,
                                waypoints=tuple((float(x), float(y)) for x, y in waypoints))
    _check_drive(drive, room, config)
    cameras = dataclasses.replace(base.cameras, mounts=_round_robin(layout.mounts))
    return dataclasses.replace(base, room=room, robot=drive, cameras=cameras)


def _round_robin(groups: tuple[tuple[CameraMount, ...], ...]) -> tuple[CameraMount, ...]:
    """Mounts taken one from each group in turn, so that any prefix is spread over them."""
    longest = max((len(g) for g in groups), default=0)
    return tuple(g[j] for j in range(longest) for g in groups if j < len(g))


def _check_drive(drive: RobotConfig, room: RoomConfig, config: BuildingConfig) -> None:
    """Refuse a drive whose true path brings the robot's body into a wall or box."""
    exit_ = planned_drive_exit(drive, room)
    if exit_ is not None:
        raise ScenarioError(
            f"[building] the drive of layout_seed {config.layout_seed} hits a wall or box at "
            f"({exit_.x:.2f}, {exit_.y:.2f}) m at {exit_.time_s:.1f} s (robot radius "
            f"{drive.radius:g} m): widen door_width or corridor_width, or raise [robot] "
            "max_turn_rate")


__all__ = ["BuildingConfig", "CameraView", "Layout", "Space", "building_scenario", "clearance", "draw_layout",
           "route_length", "route_waypoints"]
