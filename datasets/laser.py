"""Planar laser range finder: exact grid ray casting and an LMS-200-like scan simulator.

Ray casting walks the grid cells a ray crosses (Amanatides & Woo's traversal) and returns the
distance to the boundary of the first occupied cell, exactly for the grid's geometry. It is
compiled with numba and loops over all rays of all poses at once. Rays that leave the grid or
pass ``max_range`` return ``max_range`` (no return).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np
from numpy.typing import NDArray

from slacbench.core.config import build_section
from slacbench.core.errors import InputError
from slacbench.core.models import se2_compose
from slacbench.core.occupancy import OCCUPIED, OccupancyGrid, scenario_map
from slacbench.core.recording import LaserScans
from slacbench.core.settings import Settings, setting


class LaserConfigError(InputError):
    """A laser setting is invalid."""


@dataclass(frozen=True)
class LaserConfig(Settings):
    """The simulated laser (a scenario TOML's ``[laser]`` table). Defaults follow the Pioneer's
    SICK LMS-200: 181 beams over 180 deg, 8 m range, 1 cm noise. The true ranges are cast on a
    grid finer than the estimator's map, so the map is an approximation of the world, as in
    reality."""

    settings_error: ClassVar[type[InputError]] = LaserConfigError
    toml_table: ClassVar[str] = "laser"

    enabled: bool = setting(True, doc="simulate laser scans")
    n_beams: int = setting(181, low=2, high=100_000, doc="beams over fov_deg")
    fov_deg: float = setting(180.0, unit="deg", low=0, high=360, low_open=True,
                             doc="field of view, centred on the robot's heading")
    max_range: float = setting(8.0, unit="m", low=0, high=1000, low_open=True,
                               doc="the longest range the laser reads")
    sigma: float = setting(0.01, unit="m", low=0, high=10, doc="std of Gaussian range noise")
    p_short: float = setting(0.01, unit="1", low=0, high=1, high_open=True,
                             doc="rate of unexpected short readings (uniform up to the true "
                             "range: people, dust)")
    p_max: float = setting(0.01, unit="1", low=0, high=1, high_open=True,
                           doc="rate of spurious max-range readings")
    mount_x: float = setting(0.1, unit="m", low=-10, high=10,
                             doc="the laser's position on the robot, forward")
    mount_y: float = setting(0.0, unit="m", low=-10, high=10,
                             doc="the laser's position on the robot, left")
    mount_yaw_deg: float = setting(0.0, unit="deg", low=-360, high=360,
                                   doc="the laser's heading on the robot")
    raycast_resolution: float = setting(0.01, unit="m", low=0, high=1, low_open=True,
                                        doc="cell size of the grid the true ranges are cast on")

    def _check(self) -> None:
        if self.p_short + self.p_max >= 1.0:
            raise LaserConfigError("[laser] p_short + p_max must be below 1")

    @classmethod
    def from_section(cls, table: dict[str, Any]) -> LaserConfig:
        """Build from a scenario's ``[laser]`` table; unknown keys raise LaserConfigError."""
        return build_section(cls, table, "laser", LaserConfigError)

    @property
    def angles(self) -> NDArray[np.float64]:
        """Beam angles ``(n_beams,)`` (rad) in the laser frame, from -fov/2 to +fov/2."""
        half = math.radians(self.fov_deg) / 2.0
        if self.fov_deg >= 360.0:
            return np.linspace(-math.pi, math.pi, self.n_beams, endpoint=False)
        return np.linspace(-half, half, self.n_beams)

    @property
    def mount(self) -> NDArray[np.float64]:
        """Laser pose ``(3,)`` in the robot frame (m, m, rad)."""
        return np.array([self.mount_x, self.mount_y, math.radians(self.mount_yaw_deg)])


@numba.njit(cache=True, fastmath=False)
def _cast(occupied: NDArray[np.bool_], ox: float, oy: float, res: float,
          sx: NDArray[np.float64], sy: NDArray[np.float64], ang: NDArray[np.float64],
          max_range: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    h, w = occupied.shape
    n = sx.shape[0]
    out = np.empty(n)
    normal = np.zeros((n, 2))
    for r in range(n):
        dx = math.cos(ang[r])
        dy = math.sin(ang[r])
        gx = (sx[r] - ox) / res
        gy = (sy[r] - oy) / res
        cx = int(math.floor(gx))
        cy = int(math.floor(gy))
        if cx < 0 or cy < 0 or cx >= w or cy >= h:
            out[r] = max_range
            continue
        if occupied[cy, cx]:
            out[r] = 0.0
            continue
        step_x = 1 if dx > 0 else -1
        step_y = 1 if dy > 0 else -1
        inf = 1e300
        # t is measured in cells along the ray; convert to metres at the end.
        if dx != 0.0:
            next_x = (cx + 1 - gx) / dx if dx > 0 else (gx - cx) / -dx
            delta_x = 1.0 / abs(dx)
        else:
            next_x = inf
            delta_x = inf
        if dy != 0.0:
            next_y = (cy + 1 - gy) / dy if dy > 0 else (gy - cy) / -dy
            delta_y = 1.0 / abs(dy)
        else:
            next_y = inf
            delta_y = inf
        limit = max_range / res
        dist = max_range
        while True:
            crossed_x = next_x < next_y
            if crossed_x:
                t = next_x
                cx += step_x
                next_x += delta_x
            else:
                t = next_y
                cy += step_y
                next_y += delta_y
            if t >= limit or cx < 0 or cy < 0 or cx >= w or cy >= h:
                break
            if occupied[cy, cx]:
                dist = t * res
                # The face entered points back along the step just taken.
                if crossed_x:
                    normal[r, 0] = -step_x
                else:
                    normal[r, 1] = -step_y
                break
        out[r] = dist
    return out, normal


def cast_rays(grid: OccupancyGrid, origins: NDArray[np.float64], angles: NDArray[np.float64],
              max_range: float) -> NDArray[np.float64]:
    """Distance (m) along each ray to the first occupied cell, or max_range.

    origins: ``(N, 2)`` ray starts (m); angles: ``(N,)`` world directions (rad). Returns ``(N,)``.
    A ray starting inside an occupied cell returns 0; one leaving the grid returns max_range.
    """
    return cast_rays_with_normals(grid, origins, angles, max_range)[0]


def cast_rays_with_normals(
    grid: OccupancyGrid, origins: NDArray[np.float64], angles: NDArray[np.float64],
    max_range: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """As :func:`cast_rays`, plus the unit normal ``(N, 2)`` of the cell face each ray hit
    (pointing back toward the ray; zero where nothing was hit)."""
    o = np.ascontiguousarray(np.asarray(origins, dtype=float).reshape(-1, 2))
    a = np.ascontiguousarray(np.asarray(angles, dtype=float).reshape(-1))
    if o.shape[0] != a.shape[0]:
        raise ValueError(f"{o.shape[0]} ray origins but {a.shape[0]} angles")
    occ = np.ascontiguousarray(grid.cells == OCCUPIED)
    return _cast(occ, float(grid.origin[0]), float(grid.origin[1]), grid.resolution,
                 np.ascontiguousarray(o[:, 0]), np.ascontiguousarray(o[:, 1]), a,
                 float(max_range))


def true_scans(grid: OccupancyGrid, poses: NDArray[np.float64], angles: NDArray[np.float64],
               mount: NDArray[np.float64], max_range: float) -> NDArray[np.float64]:
    """Noise-free ranges ``(T, B)`` (m) from robot poses ``(T, 3)``, beam angles ``(B,)`` (rad)
    in the laser frame and the laser mount ``(3,)`` in the robot frame."""
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    b = np.asarray(angles, dtype=float)
    laser = se2_compose(p, np.asarray(mount, dtype=float))
    origins = np.repeat(laser[:, :2], b.shape[0], axis=0)
    directions = (laser[:, 2:3] + b[None, :]).reshape(-1)
    return cast_rays(grid, origins, directions, max_range).reshape(p.shape[0], b.shape[0])


def simulate_scans(grid: OccupancyGrid, poses: NDArray[np.float64], config: LaserConfig,
                   rng: np.random.Generator) -> LaserScans:
    """Noisy scans from the true robot poses ``(T, 3)``: Gaussian noise (sigma), a rate of
    short readings (uniform in [0, true)), a rate of max-range readings, clipped to
    ``[0, max_range]``. Returns :class:`LaserScans` ``(T, n_beams)``."""
    angles = config.angles
    truth = true_scans(grid, poses, angles, config.mount, config.max_range)
    shape = truth.shape
    noisy = truth + rng.normal(0.0, config.sigma, size=shape) if config.sigma > 0 else truth.copy()
    u = rng.random(shape)
    short = u < config.p_short
    spurious_max = (u >= config.p_short) & (u < config.p_short + config.p_max)
    noisy = np.where(short, rng.random(shape) * truth, noisy)
    # Beams with no return stay at max range: noise does not apply to "nothing seen".
    noisy = np.where(spurious_max | (truth >= config.max_range), config.max_range, noisy)
    noisy = np.clip(noisy, 0.0, config.max_range)
    return LaserScans(angles=angles, ranges=noisy, max_range=config.max_range, mount=config.mount)


def simulate_laser(scenario: Any, truth: NDArray[np.float64],
                   rng: np.random.Generator) -> tuple[LaserScans | None, OccupancyGrid | None]:
    """Scans along the true trajectory ``(T, 3)`` and the map, for a
    :class:`slacbench.datasets.scenario.Scenario` (its ``[laser]`` and ``[map]`` tables); ``(None, None)``
    when ``[laser] enabled = false``. True ranges are cast on a grid of
    ``raycast_resolution``; the returned map has the ``[map]`` resolution."""
    cfg = LaserConfig.from_section(scenario.section("laser"))
    if not cfg.enabled:
        return None, None
    world = scenario_map(scenario, resolution=cfg.raycast_resolution)
    return simulate_scans(world, truth, cfg, rng), scenario_map(scenario)
