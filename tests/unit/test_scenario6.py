"""6-DOF camera mounts in scenario files and the simulator's 6-DOF recordings.

A mount with z, roll_deg, pitch_deg or its own lens keys (or a shared lens the planar camera
lacks) makes the scenario 6-DOF: every camera then goes through ``project6`` with its lens, a
planar mount as a level camera at its mount_height. Planar scenarios stay as they were.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from typing import Any

import numpy as np
import pytest

from slacbench.core.models import LensIntrinsics, project, project6, wrap_angle
from slacbench.core.recording import Recording, load_recording, save_recording
from slacbench.datasets.scenario import (
    SCENARIO_DIR,
    CameraMount,
    ScenarioError,
    load_scenario,
    scenario_from_dict,
)
from slacbench.datasets.simulator import (
    camera_heights,
    camera_intrinsics_of,
    camera_lenses,
    ideal_pixels,
    image_sizes,
    is_6dof,
    prior_sigmas,
    sight_blocked,
    simulate,
    true_camera_params,
    true_cameras,
    true_cameras6,
)

SIX_DOF_BUILTINS = ("ceiling-4cam", "mixed-6cam")


def _tiny(**sections: dict[str, Any]) -> dict[str, Any]:
    """tiny-2cam (6 x 5 m, 2.5 m walls, 20 s) with tables replaced key by key."""
    data = tomllib.loads((SCENARIO_DIR / "tiny-2cam.toml").read_text())
    for key, table in sections.items():
        data.setdefault(key, {}).update(table)
    return data


def _mounts(*mounts: dict[str, Any], **shared: Any) -> dict[str, Any]:
    return _tiny(cameras={"mounts": list(mounts), **shared})


LEVEL = {"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "mount_height": 1.2}
TILTED = {"x": 6.0, "y": 1.0, "z": 2.2, "roll_deg": 1.5, "pitch_deg": 25.0, "yaw_deg": 160.0}


@pytest.fixture(scope="module")
def builtins() -> dict[str, tuple[Any, Recording]]:
    out = {}
    for name in SIX_DOF_BUILTINS:
        scenario = load_scenario(name)
        out[name] = (scenario, simulate(scenario, 0))
    return out


# -- the keys and the 6-DOF rule ----------------------------------------------------------------

def test_mount_keys_parse_into_a_pose_and_a_lens_over_the_shared_one():
    mount = {**TILTED, "fx": 310.0, "fy": 312.0, "cx": 318.0, "width": 800, "height": 600,
             "k1": -0.2, "k2": 0.05, "p1": 0.001, "p2": -0.0005, "k3": 0.001}
    sc = scenario_from_dict(_mounts(LEVEL, mount, {**LEVEL, "y": 1.0, "f": 350.0},
                                    f=420.0, cy=250.0, k1=-0.05), "keys")
    assert is_6dof(sc)
    np.testing.assert_allclose(true_cameras6(sc)[1], [6.0, 1.0, 2.2, math.radians(1.5),
                                                      math.radians(25.0), math.radians(160.0)])
    # The planar mount is a level camera at its mount height; mount_height carries z.
    np.testing.assert_allclose(true_cameras6(sc)[0], [0.0, 2.5, 1.2, 0.0, 0.0, 0.0])
    assert sc.cameras.mounts[1].mount_height == 2.2
    level, own, focal = camera_lenses(sc)
    assert level == LensIntrinsics(fx=420.0, fy=420.0, cx=320.0, cy=250.0, width=640, height=480,
                                   k1=-0.05)
    assert own == LensIntrinsics(fx=310.0, fy=312.0, cx=318.0, cy=250.0, width=800, height=600,
                                 k1=-0.2, k2=0.05, p1=0.001, p2=-0.0005, k3=0.001)
    assert (focal.fx, focal.fy, focal.k1) == (350.0, 350.0, -0.05)
    assert image_sizes(sc) == [(640, 480), (800, 600), (640, 480)]
    np.testing.assert_array_equal(true_camera_params(sc), true_cameras6(sc))
    sigmas = prior_sigmas(sc)[1]
    np.testing.assert_allclose(sigmas, [0.5, 0.5, 0.1, math.radians(5.0), math.radians(5.0),
                                        math.radians(10.0)])


@pytest.mark.parametrize("mounts, shared, six_dof", [
    ((LEVEL,), {}, False),
    ((LEVEL,), {"fx": 400.0, "fy": 400.0}, False),  # the shared lens is still a planar camera's
    ((LEVEL,), {"fx": 400.0, "fy": 402.0}, True),
    ((LEVEL,), {"k2": 0.01}, True),
    ((LEVEL, {**LEVEL, "y": 1.0, "cx": 300.0}), {}, True),  # a lens key of a mount's own
    (({"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "z": 1.2},), {}, True),
    (({"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "pitch_deg": 0.0},), {}, True),
])
def test_the_6dof_rule(mounts, shared, six_dof):
    sc = scenario_from_dict(_mounts(*mounts, **shared), "rule")
    assert is_6dof(sc) is six_dof
    rec = simulate(dataclasses.replace(sc, robot=dataclasses.replace(sc.robot, duration=2.0)), 0)
    assert rec.camera_dim == (6 if six_dof else 3)


def test_the_planar_focal_length_follows_the_shared_fx():
    sc = scenario_from_dict(_mounts(LEVEL, fx=350.0, fy=350.0), "fx")
    assert camera_intrinsics_of(sc).f == 350.0
    assert image_sizes(sc) == [(640, 480)]
    np.testing.assert_array_equal(true_camera_params(sc), true_cameras(sc))


@pytest.mark.parametrize("mount, shared, prior, words", [
    ({**TILTED, "pitch_deg": 95.0}, {}, {}, ("mounts[1]", "pitch_deg 95", "[-90, 90]")),
    ({**TILTED, "mount_height": 2.2}, {}, {}, ("mounts[1]", "z", "mount_height")),
    ({**TILTED, "z": 2.6}, {}, {}, ("mounts[1]", "z 2.6", "above the walls")),
    ({**TILTED, "z": 0.2}, {}, {}, ("mounts[1]", "z 0.2", "detected_point_height")),
    ({**TILTED, "z": -1.0}, {}, {}, ("mounts[1]", "z must be positive")),
    ({**TILTED, "roll_deg": "two"}, {}, {}, ("mounts[1]", "roll_deg", "number")),
    ({**TILTED, "width": 640.5}, {}, {}, ("mounts[1]", "width", "integer")),
    ({**TILTED, "f": 300.0, "fx": 300.0}, {}, {}, ("mounts[1]", "f", "fx")),
    ({**TILTED, "fy": -5.0}, {}, {}, ("[cameras] mounts[1]", "fy must be positive")),
    ({**TILTED, "k1": -0.6}, {}, {}, ("[cameras] mounts[1]", "folds back")),
    ({**TILTED, "k3": 1e308}, {}, {}, ("[cameras] mounts[1]", "k3", "no lens")),
    ({**TILTED, "yaw_deg": float("inf")}, {}, {}, ("mounts[1]", "finite")),
    ({**TILTED, "tilt_deg": 3.0}, {}, {}, ("cameras.mounts[1]", "unknown key", "tilt_deg")),
    (TILTED, {"k1": -0.6}, {}, ("[cameras] lens", "folds back")),
    (TILTED, {"fx": 0.0}, {}, ("[cameras] fx and fy", "positive")),
    ((LEVEL | {"y": 1.0}), {"fx": -3.0, "fy": -3.0}, {}, ("[cameras] fx and fy", "positive")),
    (TILTED, {}, {"camera_sigma_z": 0.0}, ("camera_sigma_z", "positive")),
    (TILTED, {}, {"camera_sigma_tilt_deg": -1.0}, ("camera_sigma_tilt_deg", "positive")),
])
def test_bad_mounts_are_one_line_naming_the_field(mount, shared, prior, words):
    data = _mounts(LEVEL, mount, **shared)
    data.setdefault("prior", {}).update(prior)
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data, "bad")
    text = str(exc.value)
    assert "\n" not in text, text
    for w in words:
        assert w in text, f"{w!r} not in {text!r}"


def test_a_mount_built_in_code_refuses_two_different_heights():
    with pytest.raises(ScenarioError, match="give z"):
        CameraMount(0.0, 0.0, 0.0, mount_height=2.0, z=2.5)
    # The same height twice is what dataclasses.replace of a 6-DOF mount passes back.
    mount = CameraMount(0.0, 0.0, 0.0, z=2.5, pitch_deg=30.0)
    assert dataclasses.replace(mount, pitch_deg=40.0).mount_height == 2.5


# -- the planar camera as the special case -------------------------------------------------------

def test_a_planar_mount_in_a_6dof_scenario_sees_the_planar_cameras_pixels():
    level2 = {"x": 6.0, "y": 1.0, "yaw_deg": 160.0, "mount_height": 1.5}
    planar = scenario_from_dict(_mounts(LEVEL, level2), "planar")
    mixed = scenario_from_dict(_mounts(LEVEL, level2, TILTED), "mixed")
    assert not is_6dof(planar) and is_6dof(mixed)
    truth = simulate(planar, 1).ground_truth.robot
    pixels6, in_view6 = ideal_pixels(truth, mixed)
    cams, heights = true_cameras(planar), camera_heights(planar)
    for k in range(2):
        px, _, in_view = project(truth, cams[k], camera_intrinsics_of(planar), heights[k])
        np.testing.assert_allclose(pixels6[:, k], px, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(in_view6[:, k], in_view)


def test_a_6dof_scenario_keeps_the_planar_streams():
    """Path, odometry and the robot's prior come from the same streams as the planar scenario."""
    planar = load_scenario("paper-3cam")
    tilted = dataclasses.replace(planar, cameras=dataclasses.replace(planar.cameras, mounts=tuple(
        dataclasses.replace(m, pitch_deg=10.0) for m in planar.cameras.mounts)))
    a, b = simulate(planar, 4), simulate(tilted, 4)
    assert (a.camera_dim, b.camera_dim) == (3, 6)
    np.testing.assert_array_equal(a.ground_truth.robot, b.ground_truth.robot)
    np.testing.assert_array_equal(a.odometry, b.odometry)
    np.testing.assert_array_equal(a.prior.robot_mean, b.prior.robot_mean)


def _digest(rec: Recording) -> str:
    h = hashlib.sha256()
    for array in (rec.odometry, rec.ground_truth.robot, rec.prior.robot_mean,
                  rec.prior.camera_mean, rec.prior.camera_cov, rec.cameras.heights,
                  np.nan_to_num(rec.cameras.detections, nan=-1.0)):
        # Rounded so that a last-bit difference of another platform's libm cannot fail it.
        h.update(np.round(np.asarray(array, dtype=float), 6).tobytes())
    h.update(rec.cameras.detected.tobytes())
    return h.hexdigest()[:16]


def test_a_planar_recording_is_unchanged():
    rec = simulate(load_scenario("tiny-2cam"), 0)
    assert rec.camera_dim == 3 and rec.prior.camera_mean.shape == (2, 3)
    assert _digest(rec) == "1794a0fbdb449744"


# -- the built-ins --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SIX_DOF_BUILTINS)
def test_builtins_are_valid_6dof_recordings_that_round_trip(builtins, name, tmp_path):
    scenario, rec = builtins[name]
    n = len(scenario.cameras.mounts)
    assert rec.camera_dim == 6 and rec.n_cameras == n
    assert rec.cameras.lenses == camera_lenses(scenario)
    assert rec.cameras.point_height == scenario.robot.detected_point_height
    assert rec.prior.camera_mean.shape == (n, 6) and rec.prior.camera_cov.shape == (n, 6, 6)
    np.testing.assert_array_equal(rec.ground_truth.cameras, true_cameras6(scenario))
    # Hand-measured to 0.3 m, 0.1 m in height and 5 deg on each angle, independently.
    std = np.array([0.3, 0.3, 0.1] + [math.radians(5.0)] * 3)
    np.testing.assert_allclose(rec.prior.camera_cov, np.broadcast_to(np.diag(std**2), (n, 6, 6)))
    err = rec.prior.camera_mean - rec.ground_truth.cameras
    err[:, 3:] = wrap_angle(err[:, 3:])
    assert np.all(np.abs(err) < 4.5 * std) and np.any(err != 0.0)
    save_recording(rec, tmp_path / name)
    back = load_recording(tmp_path / name)
    assert back.camera_dim == 6 and back.cameras.lenses == rec.cameras.lenses
    np.testing.assert_array_equal(back.cameras.detections, rec.cameras.detections)
    np.testing.assert_array_equal(back.cameras.detected, rec.cameras.detected)
    np.testing.assert_array_equal(back.prior.camera_mean, rec.prior.camera_mean)
    np.testing.assert_array_equal(back.prior.camera_cov, rec.prior.camera_cov)
    np.testing.assert_array_equal(back.ground_truth.cameras, rec.ground_truth.cameras)


@pytest.mark.parametrize("name", SIX_DOF_BUILTINS)
def test_every_camera_sees_the_robot_through_project6_within_the_pixel_noise(builtins, name):
    scenario, rec = builtins[name]
    detected = rec.cameras.detected
    assert detected.mean(axis=0).min() > 0.3
    pixels, _, in_view = project6(rec.ground_truth.robot, rec.ground_truth.cameras,
                                  rec.cameras.lenses, rec.cameras.point_height)
    assert np.all(in_view[detected])
    resid = rec.cameras.detections[detected] - pixels[detected]
    sigma = scenario.cameras.pixel_sigma
    assert abs(resid.std() - sigma) < 0.15 and np.abs(resid.mean(axis=0)).max() < 0.3
    assert np.abs(resid).max() < 6.0 * sigma  # no outliers in these scenarios


def test_the_wide_lens_distortion_is_visible(builtins):
    """Through the ceiling lenses a good share of detections lies more than 10 px from where
    the same pinhole without distortion would put the robot."""
    _, rec = builtins["ceiling-4cam"]
    cams, lenses, h = rec.ground_truth.cameras, rec.cameras.lenses, rec.cameras.point_height
    pinholes = tuple(dataclasses.replace(lens, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0)
                     for lens in lenses)
    distorted, _, _ = project6(rec.ground_truth.robot, cams, lenses, h)
    ideal, _, _ = project6(rec.ground_truth.robot, cams, pinholes, h)
    shift = np.hypot(*(distorted - ideal)[rec.cameras.detected].T)
    assert np.mean(shift > 10.0) > 0.3


@pytest.mark.parametrize("name", SIX_DOF_BUILTINS)
def test_same_seed_same_6dof_recording(builtins, name):
    scenario, rec = builtins[name]
    again, other = simulate(scenario, 0), simulate(scenario, 1)
    np.testing.assert_array_equal(again.cameras.detections, rec.cameras.detections)
    np.testing.assert_array_equal(again.prior.camera_mean, rec.prior.camera_mean)
    np.testing.assert_array_equal(again.odometry, rec.odometry)
    assert not np.array_equal(other.prior.camera_mean, rec.prior.camera_mean)
    assert not np.array_equal(other.cameras.detected, rec.cameras.detected)


def test_furniture_hides_the_robot_from_a_camera_at_its_z():
    """A tall cabinet between a low tilted camera and the path blocks it; the ceiling camera
    right above it sees over it."""
    low = {"x": 0.0, "y": 2.5, "z": 1.0, "pitch_deg": 10.0, "yaw_deg": 0.0}
    high = {"x": 1.3, "y": 2.5, "z": 2.5, "pitch_deg": 60.0, "yaw_deg": 0.0}
    data = _mounts(low, high, miss_probability=0.0)
    data["room"]["furniture"] = [{"x0": 0.5, "y0": 1.5, "x1": 1.2, "y1": 3.5, "height": 1.5}]
    sc = scenario_from_dict(data, "cabinet")
    rec = simulate(sc, 2)
    truth = rec.ground_truth.robot
    _, in_view = ideal_pixels(truth, sc)
    hidden = np.stack([sight_blocked(truth[:, :2], np.array([m.x, m.y]), m.mount_height,
                                     sc.robot.detected_point_height, sc.room.furniture)
                       for m in sc.cameras.mounts], axis=1)
    assert not np.any(rec.cameras.detected & hidden)
    # (pixel noise may push a detection at the image border out of the image)
    assert np.mean(rec.cameras.detected == (in_view & ~hidden)) > 0.97
    assert hidden[:, 0].mean() > 0.3 and not hidden[:, 1].any()


def test_a_prior_never_pitches_past_straight_down():
    down = {"x": 3.0, "y": 2.5, "z": 2.4, "pitch_deg": 90.0, "yaw_deg": 0.0}
    sc = scenario_from_dict(_mounts(LEVEL, down), "down")
    sc = dataclasses.replace(sc, robot=dataclasses.replace(sc.robot, duration=1.0))
    pitches = np.array([simulate(sc, seed).prior.camera_mean[1, 4] for seed in range(12)])
    assert np.all(np.abs(pitches) <= 0.5 * math.pi) and np.any(pitches < 0.5 * math.pi)
