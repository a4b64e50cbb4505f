"""Occupancy-grid maps of a scenario's room, ROS map_server file I/O and the likelihood field.

An :class:`OccupancyGrid` follows the ROS ``nav_msgs/OccupancyGrid`` convention: cell values
-1 (unknown), 0 (free) and 100 (occupied); ``cells[i, j]`` is row i (y) and column j (x), with
row 0 at the map origin (the *bottom* of the room, unlike the PGM image, whose first row is the
top). Cell ``(i, j)`` covers ``[ox + j r, ox + (j+1) r) x [oy + i r, oy + (i+1) r)`` for
resolution r (m) and origin ``(ox, oy)`` (m).

Maps are written and read as the pair map_server uses: a PGM image (254 free, 0 occupied,
205 unknown, as map_saver writes) and a YAML file with ``image``, ``resolution``, ``origin``,
``negate``, ``occupied_thresh`` and ``free_thresh``. Malformed files raise :class:`MapError`
with a one-line message.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from slacbench.core.config import build_section
from slacbench.core.errors import InputError
from slacbench.core.settings import Settings, setting

FREE = 0
OCCUPIED = 100
UNKNOWN = -1

#: PGM grey levels map_saver writes for free, occupied and unknown cells.
PGM_FREE, PGM_OCCUPIED, PGM_UNKNOWN = 254, 0, 205


class MapError(InputError):
    """A map (or a file that should hold one) is malformed."""


@dataclass(frozen=True)
class OccupancyGrid:
    """A 2-D occupancy grid. cells: ``(H, W)`` int8 in {-1, 0, 100}; resolution: cell size (m);
    origin: ``(3,)`` world pose of the lower-left corner of cell (0, 0) (m, m, rad; the yaw must
    be 0, as AMCL does not support rotated maps)."""

    cells: NDArray[np.int8]
    resolution: float
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        cells = np.array(self.cells, copy=True)
        if cells.ndim != 2 or cells.shape[0] < 1 or cells.shape[1] < 1:
            raise MapError(f"occupancy cells must be a non-empty 2-D array, got shape {cells.shape}")
        if not np.all(np.isin(cells, (UNKNOWN, FREE, OCCUPIED))):
            raise MapError("occupancy cells must be -1 (unknown), 0 (free) or 100 (occupied)")
        cells = cells.astype(np.int8)
        cells.setflags(write=False)
        object.__setattr__(self, "cells", cells)
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"map resolution must be positive, got {self.resolution}")
        object.__setattr__(self, "resolution", float(self.resolution))
        origin = np.array(self.origin, dtype=float, copy=True).reshape(-1)
        if origin.shape == (2,):
            origin = np.append(origin, 0.0)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise MapError("map origin must be three finite numbers [x, y, yaw]")
        if abs(origin[2]) > 1e-9:
            raise MapError("rotated maps (origin yaw != 0) are not supported")
        origin.setflags(write=False)
        object.__setattr__(self, "origin", origin)

    # -- geometry ----------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` cells."""
        return (int(self.cells.shape[0]), int(self.cells.shape[1]))

    @property
    def occupied(self) -> NDArray[np.bool_]:
        """``(H, W)`` True where a cell is occupied."""
        return np.asarray(self.cells == OCCUPIED)

    @property
    def free(self) -> NDArray[np.bool_]:
        """``(H, W)`` True where a cell is known free."""
        return np.asarray(self.cells == FREE)

    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the map (m), as matplotlib's imshow wants."""
        h, w = self.shape
        ox, oy = float(self.origin[0]), float(self.origin[1])
        return (ox, ox + w * self.resolution, oy, oy + h * self.resolution)

    def occupied_image(self) -> NDArray[np.float64]:
        """``(H, W)`` 1 occupied, 0.5 unknown, 0 free; row 0 at the bottom (imshow origin="lower")."""
        img = np.zeros(self.shape)
        img[self.cells == UNKNOWN] = 0.5
        img[self.occupied] = 1.0
        return img

    def world_to_cell(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Cell indices ``(row, col)`` of world points ``(..., 2)`` (m); may lie outside the map."""
        p = np.asarray(xy, dtype=float)
        col = np.floor((p[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((p[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return row, col

    def cell_centers(self, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> NDArray[np.float64]:
        """World coordinates ``(..., 2)`` (m) of the centres of cells ``(rows, cols)``."""
        x = self.origin[0] + (np.asarray(cols) + 0.5) * self.resolution
        y = self.origin[1] + (np.asarray(rows) + 0.5) * self.resolution
        return np.stack(np.broadcast_arrays(x, y), axis=-1)

    def contains(self, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> NDArray[np.bool_]:
        """True where ``(rows, cols)`` lies inside the grid."""
        h, w = self.shape
        return np.asarray((rows >= 0) & (rows < h) & (cols >= 0) & (cols < w))

    def distance_field(self, max_distance: float) -> NDArray[np.float64]:
        """Likelihood field: ``(H, W)`` Euclidean distance (m) from every cell centre to the
        nearest occupied cell centre, capped at ``max_distance`` (m), as AMCL's ``occ_dist``
        (``laser_likelihood_max_dist``). A map without obstacles is max_distance everywhere."""
        if not (math.isfinite(max_distance) and max_distance > 0):
            raise MapError(f"max_distance must be positive, got {max_distance}")
        occ = self.occupied
        if not occ.any():
            return np.full(self.shape, float(max_distance))
        dist = ndimage.distance_transform_edt(~occ) * self.resolution
        return np.minimum(np.asarray(dist, dtype=float), float(max_distance))


# ----------------------------------------------------------------------------------------------
# Rasterizing a scenario's room
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Doorway(Settings):
    """A gap in one wall of the room."""

    settings_error: ClassVar[type[InputError]] = MapError
    toml_table: ClassVar[str] = "map.doorways"

    wall: str = setting(choices=("south", "north", "west", "east"),
                        doc="the wall: south (y=0), north (y=depth), west (x=0), east (x=width)")
    start: float = setting(unit="m", low=0, doc="where the gap starts, along the wall from "
                           "its lower coordinate")
    width: float = setting(0.9, unit="m", low=0, low_open=True, doc="width of the gap")


@dataclass(frozen=True)
class MapConfig(Settings):
    """How a scenario's room becomes a map (the scenario TOML's ``[map]`` table).

    Walls are one default cell thick, like the lines of a laser-built map: the likelihood field
    gives end points anywhere inside an obstacle the best score, so thick walls let the
    estimate slide into them (0.1 m walls cost MCL about 2 cm of ATE when tuned).
    """

    settings_error: ClassVar[type[InputError]] = MapError
    toml_table: ClassVar[str] = "map"

    resolution: float = setting(0.05, unit="m", low=0, high=10, low_open=True,
                                doc="cell size of the map")
    wall_thickness: float = setting(0.05, unit="m", low=0, high=10, low_open=True,
                                    doc="thickness of the walls outside [0, width] x [0, depth] "
                                    "(at least one cell)")
    margin: float = setting(0.2, unit="m", low=0, high=100,
                            doc="unknown space around the walls")
    doorways: tuple[Doorway, ...] = setting((), doc="gaps in the walls: {wall, start, width}")
    min_obstacle_height: float = setting(0.3, unit="m", low=-1000, high=1000,
                                         doc="furniture lower than this (the laser's scan "
                                         "plane) is left out of the map")

    @classmethod
    def from_section(cls, table: dict[str, Any]) -> MapConfig:
        """Build from a scenario's ``[map]`` table; unknown keys raise MapError."""
        return build_section(cls, table, "map", MapError, {"doorways": lambda v: tuple(
            build_section(Doorway, d, "map.doorways", MapError) for d in v)})


def _inside(lo: float, hi: float, centers: NDArray[Any]) -> NDArray[np.bool_]:
    # A small tolerance keeps boundaries that fall on cell edges from flipping by round-off.
    eps = 1e-9
    return np.asarray((centers >= lo - eps) & (centers < hi - eps))


def rasterize_room(width: float, depth: float, furniture: tuple[Any, ...] = (),
                   config: MapConfig | None = None,
                   resolution: float | None = None) -> OccupancyGrid:
    """Occupancy grid of a ``width x depth`` m room with walls, doorways and furniture.

    furniture: boxes with ``x0, y0, x1, y1, height`` (m), as :class:`slacbench.datasets.scenario.Box`.
    A cell is occupied when its centre lies in a wall or a box at least
    ``config.min_obstacle_height`` tall; inside the room is free, outside the walls unknown.
    ``resolution`` overrides ``config.resolution`` (the laser simulator uses a finer grid).
    """
    cfg = config if config is not None else MapConfig()
    res = float(resolution if resolution is not None else cfg.resolution)
    if not (math.isfinite(res) and res > 0):
        raise MapError(f"map resolution must be positive, got {res}")
    if not (width > 0 and depth > 0):
        raise MapError("room width and depth must be positive")
    # A wall thinner than a cell could fall between cell centres and vanish.
    t = max(cfg.wall_thickness, res)
    pad = t + cfg.margin
    # Snap the origin to the grid so that walls at 0 and width fall on cell edges.
    n_pad = int(math.ceil(pad / res - 1e-9))
    ox = oy = round(-n_pad * res, 9)
    w = int(math.ceil((width + pad) / res - 1e-9)) + n_pad
    h = int(math.ceil((depth + pad) / res - 1e-9)) + n_pad
    xs = ox + (np.arange(w) + 0.5) * res
    ys = oy + (np.arange(h) + 0.5) * res
    in_x = _inside(0.0, width, xs)
    in_y = _inside(0.0, depth, ys)
    wall_x = _inside(-t, width + t, xs)
    wall_y = _inside(-t, depth + t, ys)
    cells = np.full((h, w), UNKNOWN, dtype=np.int8)
    cells[np.ix_(wall_y, wall_x)] = OCCUPIED
    cells[np.ix_(in_y, in_x)] = FREE
    for d in cfg.doorways:
        along_x = d.wall in ("south", "north")
        length = width if along_x else depth
        if d.start + d.width > length + 1e-9:
            raise MapError(f"doorway on the {d.wall} wall runs past its end ({length} m)")
        if along_x:
            span = _inside(d.start, d.start + d.width, xs)
            band = _inside(-t, 0.0, ys) if d.wall == "south" else _inside(depth, depth + t, ys)
            cells[np.ix_(band, span)] = FREE
        else:
            span = _inside(d.start, d.start + d.width, ys)
            band = _inside(-t, 0.0, xs) if d.wall == "west" else _inside(width, width + t, xs)
            cells[np.ix_(span, band)] = FREE
    for b in furniture:
        if float(getattr(b, "height", math.inf)) < cfg.min_obstacle_height:
            continue
        cells[np.ix_(_inside(b.y0, b.y1, ys), _inside(b.x0, b.x1, xs))] = OCCUPIED
    return OccupancyGrid(cells=cells, resolution=res, origin=np.array([ox, oy, 0.0]))


def scenario_map(scenario: Any, resolution: float | None = None) -> OccupancyGrid:
    """The map of a :class:`slacbench.datasets.scenario.Scenario`'s room, configured by its ``[map]``
    table; ``resolution`` (m) overrides the table's."""
    cfg = MapConfig.from_section(scenario.section("map"))
    room = scenario.room
    return rasterize_room(room.width, room.depth, room.furniture, cfg, resolution)


# ----------------------------------------------------------------------------------------------
# PGM + YAML (ROS map_server)
# ----------------------------------------------------------------------------------------------


def _pgm_tokens(data: bytes) -> tuple[list[bytes], int]:
    """The first four header tokens of a PGM and the offset just after the fourth."""
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        m = re.compile(rb"\s*(#[^\n]*\n\s*)*").match(data, pos)
        pos = m.end() if m else pos
        m2 = re.compile(rb"\S+").match(data, pos)
        if m2 is None:
            raise MapError("truncated PGM header")
        tokens.append(m2.group())
        pos = m2.end()
    return tokens, pos


def read_pgm(path: str | Path) -> NDArray[np.uint16]:
    """Read a binary (P5) or ASCII (P2) PGM into ``(H, W)`` grey levels, first row = image top."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MapError(f"cannot read map image {p}: {exc.strerror}") from None
    except ValueError as exc:  # a NUL byte in the path
        raise MapError(f"cannot read map image {str(p)!r}: {exc}") from None
    try:
        tokens, pos = _pgm_tokens(data)
        magic = tokens[0]
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise MapError(f"map image {p} has a malformed PGM header") from None
    if magic not in (b"P5", b"P2"):
        raise MapError(f"map image {p} is not a PGM (magic {magic[:2]!r})")
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise MapError(f"map image {p} has invalid size {w}x{h} or maxval {maxval}")
    if magic == b"P5":
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        body = data[pos + 1:]
        need = w * h * dtype.itemsize
        if len(body) < need:
            raise MapError(f"map image {p} is truncated ({len(body)} of {need} bytes)")
        img = np.frombuffer(body[:need], dtype=dtype).reshape(h, w).astype(np.uint16)
    else:
        try:
            vals = np.array(data[pos:].split(), dtype=np.int64)
        except (ValueError, OverflowError):
            raise MapError(f"map image {p} has non-numeric pixel values") from None
        if vals.size < w * h:
            raise MapError(f"map image {p} is truncated ({vals.size} of {w * h} pixels)")
        vals = vals[: w * h]
        # Checked before the cast to 16 bits, which would wrap 65536 to 0 and -1 to 65535.
        if vals.size and (vals.min() < 0 or vals.max() > maxval):
            bad = int(vals[np.argmax((vals < 0) | (vals > maxval))])
            raise MapError(f"map image {p} has a pixel value {bad} outside 0..{maxval}")
        img = vals.reshape(h, w).astype(np.uint16)
    if img.max() > maxval:
        raise MapError(f"map image {p} has pixels above its maxval {maxval}")
    # Normalize to 0..255 so thresholds behave the same for 16-bit images.
    if maxval != 255:
        img = np.round(img.astype(float) * 255.0 / maxval).astype(np.uint16)
    return img


def write_pgm(path: str | Path, image: NDArray[np.uint8]) -> None:
    """Write ``(H, W)`` uint8 grey levels (first row = image top) as a binary P5 PGM."""
    img = np.asarray(image, dtype=np.uint8)
    header = f"P5\n# slacbench occupancy map\n{img.shape[1]} {img.shape[0]}\n255\n".encode()
    Path(path).write_bytes(header + img.tobytes())


def _yaml_scalar(text: str) -> Any:
    s = text.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    if s.startswith("[") and s.endswith("]"):
        return [_yaml_scalar(v) for v in s[1:-1].split(",") if v.strip()]
    for kind in (int, float):
        try:
            return kind(s)
        except ValueError:
            pass
    return s


def parse_map_yaml(text: str, where: str = "map YAML") -> dict[str, Any]:
    """Parse the flat ``key: value`` YAML subset map_server files use."""
    out: dict[str, Any] = {}
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split(" #")[0].strip() if not raw.lstrip().startswith("#") else ""
        if not line:
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise MapError(f"{where} line {n}: expected 'key: value', got {raw.strip()!r}")
        out[key.strip()] = _yaml_scalar(value)
    return out


def _number(meta: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in meta:
        if default is None:
            raise MapError(f"{where} lacks '{key}'")
        return default
    v = meta[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise MapError(f"{where}: '{key}' must be a number, got {v!r}")
    return float(v)


def load_map(yaml_path: str | Path) -> OccupancyGrid:
    """Read a map_server map (YAML + image) into an :class:`OccupancyGrid`.

    As map_server's trinary mode: occupancy p = (255 - grey) / 255 (or grey / 255 with
    ``negate: 1``); p > occupied_thresh is occupied, p < free_thresh free, else unknown.
    PGM images are parsed here; other formats (PNG, ...) go through OpenCV.
    """
    yp = Path(yaml_path)
    try:
        text = yp.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"cannot read map file {yp}: {exc}") from None
    where = f"map file {yp}"
    meta = parse_map_yaml(text, where)
    if "image" not in meta or not isinstance(meta["image"], str) or not meta["image"]:
        raise MapError(f"{where} lacks 'image'")
    res = _number(meta, "resolution", where)
    origin = meta.get("origin")
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, int | float) for v in origin)):
        raise MapError(f"{where}: 'origin' must be a list [x, y, yaw]")
    negate = int(_number(meta, "negate", where, 0.0))
    occ_t = _number(meta, "occupied_thresh", where, 0.65)
    free_t = _number(meta, "free_thresh", where, 0.196)
    if not 0.0 <= free_t <= occ_t <= 1.0:
        raise MapError(f"{where}: need 0 <= free_thresh <= occupied_thresh <= 1")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise MapError(f"{where}: unsupported mode {mode!r} (trinary or scale)")
    img_path = Path(meta["image"])
    if "\0" in meta["image"]:
        raise MapError(f"{where}: 'image' holds a NUL byte: {meta['image']!r}")
    if not img_path.is_absolute():
        img_path = yp.parent / img_path
    if img_path.suffix.lower() == ".pgm":
        grey = read_pgm(img_path).astype(float)
    else:
        import cv2

        raw = cv2.imread(str(img_path), cv2.IMREAD_GRAYSCALE) if img_path.is_file() else None
        if raw is None:
            raise MapError(f"cannot read map image {img_path}")
        grey = raw.astype(float)
    p = grey / 255.0 if negate else (255.0 - grey) / 255.0
    cells = np.full(grey.shape, UNKNOWN, dtype=np.int8)
    cells[p > occ_t] = OCCUPIED
    cells[p < free_t] = FREE
    # Image rows run top-down; grid rows run up from the origin.
    return OccupancyGrid(cells=cells[::-1], resolution=res, origin=np.array(origin, dtype=float))


def save_map(grid: OccupancyGrid, yaml_path: str | Path) -> Path:
    """Write ``<name>.yaml`` and ``<name>.pgm`` beside it, as map_saver does. Returns the YAML path."""
    yp = Path(yaml_path)
    if yp.suffix.lower() not in (".yaml", ".yml"):
        raise MapError(f"map path must end in .yaml, got {yp.name}")
    yp.parent.mkdir(parents=True, exist_ok=True)
    img = np.full(grid.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[grid.free] = PGM_FREE
    img[grid.occupied] = PGM_OCCUPIED
    pgm = yp.with_suffix(".pgm")
    write_pgm(pgm, img[::-1])
    ox, oy, oyaw = (float(v) for v in grid.origin)
    yp.write_text(
        f"image: {pgm.name}\nmode: trinary\nresolution: {grid.resolution!r}\n"
        f"origin: [{ox!r}, {oy!r}, {oyaw!r}]\nnegate: 0\noccupied_thresh: 0.65\n"
        f"free_thresh: 0.196\n")
    return yp
