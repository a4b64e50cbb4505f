"""The shared model functions of faults: wheel calibration, clock offsets, several blobs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from slacbench.core.models import (
    CameraIntrinsics,
    associate_blobs,
    blob_log_likelihood,
    body_velocity,
    calibrate_increments,
    calibrate_increments_jacobian,
    pixel_log_likelihood,
    se2_compose,
    shift_pose,
    shift_pose_jacobians,
)
from slacbench.core.recording import Prior, RecordingError, load_recording, save_recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate


def _numeric_jacobian(f, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d.flat[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_calibration_undoes_a_wheel_error_and_its_jacobian_is_exact():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(5, 3)) * [0.1, 0.02, 0.05]
    scale = np.array([1.02, 1 / 1.01])
    measured = true * [scale[0], scale[0], scale[1]]
    np.testing.assert_allclose(calibrate_increments(measured, scale), true, atol=1e-15)
    jac = calibrate_increments_jacobian(measured, scale)
    assert jac.shape == (5, 3, 2)
    for i in range(5):
        num = _numeric_jacobian(lambda s, u=measured[i]: calibrate_increments(u, s), scale)
        np.testing.assert_allclose(jac[i], num, atol=1e-8)


def test_body_velocity_of_a_constant_twist_is_that_twist():
    twist = np.array([0.4, 0.0, 0.3])  # m/s, m/s, rad/s
    dt = 0.1
    t = np.arange(20) * dt
    step = twist * dt
    # The exact increment of a constant twist over dt (an arc), in the start frame's axes.
    r = step[0] / step[2]
    arc = np.array([r * math.sin(step[2]), r * (1 - math.cos(step[2])), step[2]])
    inc = np.vstack([np.zeros(3), np.tile(arc, (19, 1))])
    v = body_velocity(inc, t)
    assert v.shape == (20, 3)
    np.testing.assert_allclose(v[1:-1], np.tile(twist, (18, 1)), atol=2e-3)
    assert body_velocity(inc[:1], t[:1]).tolist() == [[0.0, 0.0, 0.0]]


def test_shift_pose_goes_back_along_the_path_and_its_jacobians_are_exact():
    pose = np.array([1.0, 2.0, 0.7])
    v = np.array([0.5, 0.0, 0.2])
    back = shift_pose(pose, v, 0.1)
    np.testing.assert_allclose(back, se2_compose(pose, [-0.05, 0.0, -0.02]))
    j_pose, j_off = shift_pose_jacobians(pose[None], v[None], np.array([0.1]))
    assert j_pose.shape == (1, 3, 3) and j_off.shape == (1, 3)
    num_pose = _numeric_jacobian(lambda p: shift_pose(p, v, 0.1), pose)
    num_off = _numeric_jacobian(lambda d: shift_pose(pose, v, d[0]), np.array([0.1]))[:, 0]
    np.testing.assert_allclose(j_pose[0], num_pose, atol=1e-8)
    np.testing.assert_allclose(j_off[0], num_off, atol=1e-8)


def test_one_blob_without_outliers_is_the_pixel_likelihood():
    rng = np.random.default_rng(1)
    pred = rng.uniform(0, 600, size=(50, 2))
    cov = np.array([[9.0, 1.0], [1.0, 4.0]])
    z = np.array([300.0, 200.0])
    lens = CameraIntrinsics()
    depth = rng.uniform(-1, 5, size=50)
    want = pixel_log_likelihood(pred, depth, z, cov, lens)
    got = blob_log_likelihood(pred, z[None], cov, 0.0, 640 * 480, depth=depth, intrinsics=lens)
    np.testing.assert_array_equal(got, want)
    assert np.all(blob_log_likelihood(pred, np.zeros((0, 2)), cov, 0.1, 1.0) == 0)


def test_blob_likelihood_is_the_mixture_it_says():
    pred = np.array([[100.0, 100.0], [400.0, 300.0]])
    blobs = np.array([[101.0, 99.0], [400.0, 310.0], [600.0, 50.0]])
    cov = np.eye(2) * 4.0
    w, area = 0.2, 640.0 * 480.0
    got = blob_log_likelihood(pred, blobs, cov, w, area)
    dens = np.array([[math.exp(-0.5 * np.sum((z - h) ** 2) / 4.0) / (2 * math.pi * 4.0)
                      for z in blobs] for h in pred])
    want = np.log(w / area + (1 - w) * dens.mean(axis=1))
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # Far from every blob the likelihood floors at the clutter density instead of vanishing.
    far = blob_log_likelihood(np.array([[5000.0, 5000.0]]), blobs, cov, w, area)
    assert far[0] == pytest.approx(math.log(w / area))
    with pytest.raises(ValueError, match="outlier_probability"):
        blob_log_likelihood(pred, blobs, cov, 1.0, area)


def test_association_picks_the_nearest_blob_within_the_gate():
    pred = np.array([[100.0, 100.0], [300.0, 300.0], [np.nan, np.nan], [50.0, 50.0]])
    cov = np.tile(np.eye(2) * 25.0, (4, 1, 1))
    blobs = np.array([[400.0, 400.0], [104.0, 100.0], [120.0, 100.0], [330.0, 300.0],
                      [10.0, 10.0]])
    cams = np.array([0, 0, 0, 1, 2])
    chosen = associate_blobs(pred, cov, blobs, cams, gate_chi2=13.8)
    # camera 1's only blob is 30 px = 6 sigma away: gated out; camera 2 predicts nothing;
    # camera 3 has no blob.
    assert chosen.tolist() == [1, -1, -1, -1]
    assert associate_blobs(pred, cov, blobs, cams, gate_chi2=0.0).tolist() == [1, 3, -1, -1]


@pytest.fixture(scope="module")
def recording():
    return simulate(load_scenario("tiny-2cam"), 2).window(0, 20)


def test_wheel_and_clock_priors_are_kept_and_old_files_read(recording, tmp_path):
    prior = dataclasses.replace(recording.prior, odometry_scale_std=np.array([0.02, 0.03]),
                                camera_time_offset_std=0.25)
    rec = dataclasses.replace(recording, prior=prior)
    back = load_recording(save_recording(rec, tmp_path / "rec"))
    np.testing.assert_array_equal(back.prior.odometry_scale_std, [0.02, 0.03])
    assert back.prior.camera_time_offset_std == 0.25
    # A recording stored before these priors existed loads with the defaults.
    with np.load(tmp_path / "rec" / "arrays.npz") as npz:
        kept = {k: npz[k] for k in npz.files if "odometry_scale_std" not in k
                and "camera_time_offset_std" not in k}
    np.savez(tmp_path / "rec" / "arrays.npz", **kept)
    old = load_recording(tmp_path / "rec")
    np.testing.assert_array_equal(old.prior.odometry_scale_std, [0.05, 0.05])
    assert old.prior.camera_time_offset_std == 0.1


@pytest.mark.parametrize("change, message", [
    ({"odometry_scale_std": np.array([0.05, -1.0])}, "odometry_scale_std must be positive"),
    ({"odometry_scale_std": np.array([0.05])}, "odometry_scale_std must have shape 2"),
    ({"camera_time_offset_std": float("nan")}, "camera_time_offset_std must be one positive"),
])
def test_bad_wheel_and_clock_priors_are_refused(recording, change, message):
    with pytest.raises(RecordingError, match=message):
        Prior(**{**{f.name: getattr(recording.prior, f.name)
                    for f in dataclasses.fields(Prior)}, **change})


def test_scenario_priors_reach_the_recording():
    scenario = load_scenario("tiny-2cam")
    scenario = dataclasses.replace(scenario, prior=dataclasses.replace(
        scenario.prior, odometry_scale_sigma=0.01, time_offset_sigma_s=0.3))
    rec = simulate(scenario, 0).window(0, 5)
    np.testing.assert_allclose(rec.prior.odometry_scale_std, [0.01, 0.05])
    assert rec.prior.camera_time_offset_std == 0.3


def test_frame_blobs_without_a_blob_table_is_the_detection(recording):
    rig = recording.cameras
    for k in range(5):
        per_camera = rig.frame_blobs(k)
        assert len(per_camera) == rig.n
        for c, blobs in enumerate(per_camera):
            if rig.detected[k, c]:
                np.testing.assert_array_equal(blobs, rig.detections[k, c][None])
            else:
                assert blobs.shape == (0, 2)


def test_frame_blobs_splits_the_blob_table_by_camera(recording):
    from slacbench.core.recording import BlobDetections
    blobs = BlobDetections(frame=np.array([0, 0, 0, 1]), camera=np.array([1, 0, 1, 0]),
                           pixel=np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0],
                                           [70.0, 80.0]]),
                           area=np.array([1.0, 2.0, 3.0, 4.0]))
    rig = dataclasses.replace(recording.cameras, blobs=blobs)
    zero = rig.frame_blobs(0)
    np.testing.assert_array_equal(zero[0], [[30.0, 40.0]])
    np.testing.assert_array_equal(zero[1], [[10.0, 20.0], [50.0, 60.0]])
    assert rig.frame_blobs(2)[0].shape == (0, 2)


def test_people_say_in_the_truth_where_the_robot_itself_was_seen(tmp_path):
    scenario = load_scenario("tiny-2cam")
    scenario = dataclasses.replace(scenario, people=dataclasses.replace(
        scenario.people, count=2, visit_s=2.0, presence=0.6))
    rec = simulate(scenario, 1).window(0, 60)
    seen = rec.ground_truth.robot_seen
    assert seen.shape == (60, rec.n_cameras) and seen.dtype == bool
    # The robot's own blob is among each seen camera frame's blobs, and never where the camera
    # detected nothing; people make detections where the robot was not seen.
    assert not np.any(seen & ~rec.cameras.detected)
    back = load_recording(save_recording(rec, tmp_path / "rec"))
    np.testing.assert_array_equal(back.ground_truth.robot_seen, seen)
    np.testing.assert_array_equal(rec.window(10, 20).ground_truth.robot_seen, seen[10:20])
    assert simulate(load_scenario("tiny-2cam"), 1).ground_truth.robot_seen is None
