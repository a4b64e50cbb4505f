"""Laser ray casting against analytic distances, and the scan simulator's noise model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slacbench.core.occupancy import MapConfig, rasterize_room
from slacbench.datasets.laser import LaserConfig, LaserConfigError, cast_rays, simulate_scans, true_scans


def _analytic_room_distance(x: float, y: float, angle: float, width: float, depth: float) -> float:
    """Distance from (x, y) inside [0, width] x [0, depth] to the walls along angle."""
    c, s = math.cos(angle), math.sin(angle)
    ts = []
    if c > 1e-12:
        ts.append((width - x) / c)
    if c < -1e-12:
        ts.append(-x / c)
    if s > 1e-12:
        ts.append((depth - y) / s)
    if s < -1e-12:
        ts.append(-y / s)
    return min(ts)


def test_ray_cast_matches_analytic_room() -> None:
    width, depth = 5.0, 4.0
    grid = rasterize_room(width, depth, config=MapConfig(resolution=0.05))
    rng = np.random.default_rng(0)
    n = 500
    origins = np.column_stack([rng.uniform(0.3, width - 0.3, n), rng.uniform(0.3, depth - 0.3, n)])
    angles = rng.uniform(-math.pi, math.pi, n)
    got = cast_rays(grid, origins, angles, 20.0)
    want = np.array([_analytic_room_distance(x, y, a, width, depth)
                     for (x, y), a in zip(origins, angles, strict=True)])
    # Walls fall on cell edges, so the grid traversal is exact up to round-off.
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_ray_cast_max_range_and_leaving_grid() -> None:
    grid = rasterize_room(10.0, 2.0, config=MapConfig(resolution=0.1))
    r = cast_rays(grid, np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([0.0, math.pi / 2]), 5.0)
    np.testing.assert_allclose(r, [5.0, 1.0], atol=1e-9)
    outside = cast_rays(grid, np.array([[-5.0, 1.0]]), np.array([0.0]), 5.0)
    assert outside[0] == 5.0
    inside_wall = cast_rays(grid, np.array([[-0.02, 1.0]]), np.array([0.0]), 5.0)
    assert inside_wall[0] == 0.0


def test_scan_uses_mount_and_heading() -> None:
    grid = rasterize_room(6.0, 4.0, config=MapConfig(resolution=0.05))
    angles = np.array([-math.pi / 2, 0.0, math.pi / 2])
    pose = np.array([[3.0, 2.0, math.pi / 2]])
    r = true_scans(grid, pose, angles, np.array([0.5, 0.0, 0.0]), 8.0)
    # The laser sits 0.5 m ahead of the robot (toward +y); beams point east, north, west.
    np.testing.assert_allclose(r[0], [3.0, 1.5, 3.0], atol=1e-9)


def test_simulated_noise_rates() -> None:
    grid = rasterize_room(6.0, 4.0, config=MapConfig(resolution=0.02))
    cfg = LaserConfig(p_short=0.05, p_max=0.05, sigma=0.01)
    poses = np.tile([3.0, 2.0, 0.3], (200, 1))
    scans = simulate_scans(grid, poses, cfg, np.random.default_rng(5))
    truth = true_scans(grid, poses, cfg.angles, cfg.mount, cfg.max_range)
    assert scans.ranges.shape == (200, 181)
    assert np.all((scans.ranges >= 0) & (scans.ranges <= cfg.max_range))
    at_max = np.mean(scans.ranges == cfg.max_range)
    err = scans.ranges - truth
    short = np.mean(err < -0.1)
    assert 0.04 < at_max < 0.06 and 0.035 < short < 0.06
    core = np.abs(err) < 0.1
    assert abs(np.std(err[core]) - 0.01) < 0.001
    again = simulate_scans(grid, poses, cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(again.ranges, scans.ranges)


def test_default_laser_is_lms200_like() -> None:
    cfg = LaserConfig()
    assert cfg.n_beams == 181 and cfg.max_range == 8.0 and cfg.sigma == 0.01
    np.testing.assert_allclose(cfg.angles[[0, 90, -1]], [-math.pi / 2, 0.0, math.pi / 2])
    # A whole float beam count from a TOML table is the integer.
    assert LaserConfig.from_section({"n_beams": 181.0}).angles.shape == (181,)


@pytest.mark.parametrize("table, message", [
    ({"n_beams": 1}, "n_beams"), ({"max_range": -1.0}, "max_range"),
    ({"p_short": 1.5}, "p_short"), ({"beams": 3}, "unknown key"), ({"fov_deg": 400}, "fov"),
    ({"n_beams": "many"}, "n_beams"), ({"n_beams": 90.5}, "n_beams"),
])
def test_bad_laser_config(table: dict[str, float], message: str) -> None:
    with pytest.raises(LaserConfigError, match=message):
        LaserConfig.from_section(table)


def test_scenario_laser_section_and_disable() -> None:
    from slacbench.datasets.scenario import scenario_from_dict
    from slacbench.datasets.simulator import simulate

    base = {"name": "small", "room": {"width": 4.0, "depth": 3.0},
            "robot": {"duration": 2.0, "margin": 1.0}}
    on = simulate(scenario_from_dict({**base, "laser": {"n_beams": 31, "max_range": 5.0}}), 3)
    assert on.laser is not None and on.occupancy is not None
    assert on.laser.ranges.shape == (on.n_frames, 31) and on.laser.max_range == 5.0
    off = simulate(scenario_from_dict({**base, "laser": {"enabled": False}}), 3)
    assert off.laser is None and off.occupancy is None
    # The laser has its own random stream: odometry is the same with and without it.
    np.testing.assert_array_equal(on.odometry, off.odometry)


def test_laser_range_jacobians_match_finite_differences() -> None:
    from slacbench.core.models import laser_range_jacobians, se2_compose
    from slacbench.datasets.laser import cast_rays_with_normals

    width, depth = 5.0, 4.0
    grid = rasterize_room(width, depth, config=MapConfig(resolution=0.05))
    mount = np.array([0.2, -0.1, 0.3])
    bearings = np.linspace(-1.5, 1.5, 13)
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.uniform(1, 4, 5), rng.uniform(1, 3, 5), rng.uniform(-3, 3, 5)])

    def ranges_at(p: np.ndarray) -> np.ndarray:
        lp = se2_compose(p, mount)
        return np.array([_analytic_room_distance(lp[0], lp[1], lp[2] + b, width, depth)
                         for b in bearings])

    lp = se2_compose(poses, mount)
    origins = np.repeat(lp[:, :2], bearings.size, axis=0)
    dirs = (lp[:, 2:3] + bearings[None, :]).reshape(-1)
    r, normals = cast_rays_with_normals(grid, origins, dirs, 20.0)
    r, normals = r.reshape(5, -1), normals.reshape(5, -1, 2)
    jac = laser_range_jacobians(poses, mount, bearings, r, normals)
    h = 1e-6
    for i in range(5):
        for k in range(3):
            step = np.zeros(3)
            step[k] = h
            fd = (ranges_at(poses[i] + step) - ranges_at(poses[i] - step)) / (2 * h)
            # Beams near a corner may change wall within the step; compare the rest.
            far = np.abs(ranges_at(poses[i] + 100 * step) - ranges_at(poses[i] - 100 * step)
                         - 200 * h * fd) < 1e-6
            np.testing.assert_allclose(jac[i, far, k], fd[far], atol=1e-5)


def test_laser_and_map_tables_are_declared_once() -> None:
    """[laser] and [map] come from their declarations: the message names the table and the
    bound; a doorway's wall and start are required."""
    from slacbench.core.occupancy import MapConfig, MapError

    with pytest.raises(LaserConfigError, match=r"^\[laser\] mount_x must be finite"):
        LaserConfig.from_section({"mount_x": float("nan")})
    with pytest.raises(LaserConfigError, match=r"^\[laser\] max_range must be in \(0, 1000\]"):
        LaserConfig.from_section({"max_range": 5000.0})
    with pytest.raises(LaserConfigError, match="p_short \\+ p_max"):
        LaserConfig.from_section({"p_short": 0.6, "p_max": 0.5})
    with pytest.raises(MapError, match=r"\[map\] resolution must be in \(0, 10\]"):
        MapConfig.from_section({"resolution": 0.0})
    with pytest.raises(MapError, match="wall"):
        MapConfig.from_section({"doorways": [{"start": 1.0}]})
    with pytest.raises(MapError, match=r"wall must be one of south, north, west, east"):
        MapConfig.from_section({"doorways": [{"wall": "up", "start": 1.0}]})
    door = MapConfig.from_section({"doorways": [{"wall": "east", "start": 1.0}]}).doorways[0]
    assert (door.wall, door.start, door.width) == ("east", 1.0, 0.9)
