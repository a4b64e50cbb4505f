"""The ``rbpf`` under the faults of issue 14: data association over the blob table and the
outlier mixture, change detection for a bumped camera, wheel-scale calibration and camera
clock offsets, each injected on a short small scenario and checked against the truth; and the
defaults leave a clean run as it was."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import BlobDetections, Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import Estimate
from slacbench.estimators.rbpf import (
    ChangeMonitor,
    RaoBlackwellizedParticleFilter,
    RBPFConfig,
    camera_measurement,
    propose,
)


def _run(recording: Recording, seed: int = 0, **settings: object) -> Estimate:
    est = RaoBlackwellizedParticleFilter(RBPFConfig(**settings))  # type: ignore[arg-type]
    return est.run(recording, np.random.default_rng(seed))


def _position_errors(recording: Recording, estimate: Estimate) -> np.ndarray:
    assert estimate.cameras is not None and recording.ground_truth is not None
    truth = np.asarray(recording.ground_truth.cameras)
    return np.hypot(*(estimate.cameras[-1, :, :2] - truth[:, :2]).T)


def _yaw_errors_deg(recording: Recording, estimate: Estimate) -> np.ndarray:
    assert estimate.cameras is not None and recording.ground_truth is not None
    col = 2 if recording.camera_dim == 3 else 5
    truth = np.asarray(recording.ground_truth.cameras)
    return np.degrees(np.abs(models.wrap_angle(estimate.cameras[-1, :, col] - truth[:, col])))


@cache
def _tiny() -> Recording:
    return SourceSpec("tiny-2cam").load(0)


def _with_clutter(recording: Recording, rng: np.random.Generator) -> Recording:
    """Every detection of ``recording`` made the smaller of two blobs, the larger one (the
    detection a front end without association keeps) anywhere in the image."""
    rig = recording.cameras
    assert rig is not None
    frames, cams = np.nonzero(rig.detected)
    robot = np.asarray(rig.detections)[frames, cams]
    clutter = rng.uniform([0.0, 0.0], [640.0, 480.0], size=robot.shape)
    order = np.argsort(np.repeat(frames, 2), kind="stable")
    blobs = BlobDetections(frame=np.repeat(frames, 2)[order], camera=np.repeat(cams, 2)[order],
                           pixel=np.stack([robot, clutter], axis=1).reshape(-1, 2)[order],
                           area=np.tile([100.0, 900.0], frames.size)[order])
    detections = np.array(rig.detections)
    detections[frames, cams] = clutter
    return dataclasses.replace(recording, cameras=dataclasses.replace(
        rig, detections=detections, blobs=blobs))


def test_defaults_leave_a_clean_run_unchanged() -> None:
    rec = _tiny()  # no blob table: association and the fault states have nothing to change
    plain = _run(rec, particles=100)
    off = _run(rec, particles=100, associate=False)
    watched = _run(rec, particles=100, change_detection=True)
    for other in (off, watched):
        assert np.array_equal(plain.robot, other.robot)
        assert np.array_equal(plain.cameras, other.cameras)
    assert plain.odometry_scale is None and plain.camera_time_offset is None
    assert "camera_changes" not in plain.diagnostics
    assert np.all(watched.diagnostics["camera_changes"] == 0)


def test_association_finds_the_robot_among_larger_blobs() -> None:
    clean = _tiny()
    cluttered = _with_clutter(clean, np.random.default_rng(5))
    reference = _position_errors(clean, _run(clean, particles=100))
    chosen = _position_errors(cluttered, _run(cluttered, particles=100))
    blind = _position_errors(cluttered, _run(cluttered, particles=100, associate=False))
    # Picking the nearest blob gives the clean run back; without association every
    # detection is clutter, gated out or (while the cameras are uncertain) taken.
    assert np.all(chosen < np.maximum(2.5 * reference, 0.08))
    assert np.mean(blind) > 3.0 * np.mean(chosen)


def test_outlier_mixture_bounds_a_far_blob_by_the_clutter_density() -> None:
    rec = _tiny()
    k = int(np.flatnonzero(rec.cameras.detected[:, 0])[0])
    meas = camera_measurement(rec, k, 0)
    truth = np.asarray(rec.ground_truth.cameras)[0]
    pose = np.asarray(rec.ground_truth.robot)[k]
    # Two particles: one at the true pose, one 0.5 m to the side (far off in the image).
    poses = np.stack([pose, pose + np.array([0.0, 0.5, 0.0])])
    cams = np.tile(truth, (2, 1))
    cam_cov = np.tile(1e-6 * np.eye(3), (2, 1, 1))
    pose_cov = np.tile(1e-6 * np.eye(3), (2, 1, 1))
    pixel = models.project(pose[None], truth[None], rec.cameras.intrinsics[0],
                           float(rec.cameras.heights[0]))[0][0]
    area = meas.image_area
    blob = dataclasses.replace(meas, z=pixel, blobs=pixel[None], blob_cov=np.array(meas.R))
    rng = np.random.default_rng(0)
    plain = propose(poses, pose_cov, [(blob, cams, cam_cov)], 1, rng, 1.0, 0.0)
    robust = propose(poses, pose_cov, [(blob, cams, cam_cov)], 1, rng, 1.0, 0.2)
    assert plain.log_likelihood[1] < -1000.0  # the Gaussian alone: hopeless
    assert robust.log_likelihood[1] == pytest.approx(np.log(0.2 / area), abs=1.0)
    assert robust.log_likelihood[0] == pytest.approx(plain.log_likelihood[0], abs=0.3)


def test_change_monitor_counts_outliers_in_its_window() -> None:
    mon = ChangeMonitor.empty(2, 4)
    for outlier in (True, False, True, False, True, False):  # never 3 of any 4
        mon, moved = mon.record(1, outlier, 3)
        assert not moved
    mon, moved = mon.record(1, True, 3)  # the window: False, True, False, True
    assert not moved
    mon, moved = mon.record(1, True, 3)  # the window: True, False, True, True
    assert moved and mon.changes == 1
    assert np.all(mon.flags[1] == -1) and np.all(mon.flags[0] == -1)  # camera 1 restarted
    mon, moved = mon.record(1, True, 3)
    assert not moved and mon.changes == 1


@cache
def _bumped() -> Recording:
    return SourceSpec("paper-3cam", scenario_set=(
        ("bump.camera", 0), ("bump.time_s", 20.0), ("bump.translation_m", 0.1),
        ("bump.rotation_deg", 5.0))).load(0)


def test_a_bumped_camera_is_reopened_and_found_again() -> None:
    rec = _bumped()
    bump = 100  # frame of t = 20 s at 5 Hz
    watched = _run(rec, particles=300, change_detection=True)
    changes = watched.diagnostics["camera_changes"]
    assert changes[bump - 1] == 0 and changes[-1] >= 1
    assert int(np.argmax(changes > 0)) <= bump + 15
    averaged = _run(rec, particles=300)
    assert _yaw_errors_deg(rec, averaged)[0] > 3.0  # without it: between the two poses
    assert _yaw_errors_deg(rec, watched)[0] < 2.0
    others = _position_errors(rec, watched)[1:]
    assert np.all(others < 1.5 * _position_errors(rec, averaged)[1:] + 0.02)


def test_wheel_scale_is_calibrated() -> None:
    rec = SourceSpec("paper-3cam", scenario_set=(
        ("wheels.scale_error", 0.05), ("wheels.wheelbase_error", 0.05))).load(0)
    est = _run(rec, particles=300, calibrate_odometry=True)
    truth = np.asarray(rec.ground_truth.odometry_scale)
    assert est.odometry_scale is not None and est.odometry_scale.shape == (rec.n_frames, 2)
    err = np.abs(est.odometry_scale[-1] - truth)
    # Most of the way from the prior mean 1; the Cramer-Rao bound of this recording is
    # 0.5 % on s_t and 1.1 % on s_r.
    assert err[0] < 0.01 and err[1] < 0.025


def test_clock_offsets_are_estimated() -> None:
    rec = SourceSpec("paper-3cam", scenario_set=(("clocks.offset_s", 0.2),)).load(0)
    est = _run(rec, particles=300, estimate_time_offset=True)
    assert est.camera_time_offset is not None
    assert est.camera_time_offset.shape == (rec.n_frames, rec.n_cameras)
    offsets = est.camera_time_offset[-1]
    # From the prior mean 0 (std 0.1 s) towards the truth; the Cramer-Rao bound of this
    # recording is 30-40 ms per camera.
    assert np.all(offsets > 0.03) and abs(float(np.mean(offsets)) - 0.2) < 0.12
    assert np.all(np.isfinite(est.cameras))


@cache
def _ceiling() -> Recording:
    return SourceSpec("ceiling-4cam", scenario_set=(
        ("robot.duration", 12.0), ("clocks.offset_s", 0.1), ("wheels.scale_error", 0.02),
        ("people.count", 1), ("people.presence", 0.5), ("people.visit_s", 2.0))).load(0)


def test_every_fault_setting_runs_on_6dof_cameras() -> None:
    rec = _ceiling()
    assert rec.camera_dim == 6 and rec.cameras.blobs is not None
    est = _run(rec, particles=100, outlier_probability=0.1, change_detection=True,
               calibrate_odometry=True, estimate_time_offset=True)
    assert est.cameras is not None and est.cameras.shape == (rec.n_frames, 4, 6)
    assert np.all(np.isfinite(est.cameras)) and np.all(np.isfinite(est.cameras_cov))
    assert est.camera_time_offset is not None and np.all(np.isfinite(est.camera_time_offset))
    assert est.odometry_scale is not None and np.all(np.isfinite(est.odometry_scale))
    plain = _run(rec, particles=100)
    assert np.mean(_position_errors(rec, est)) < 2.0 * np.mean(_position_errors(rec, plain))


def test_fault_settings_are_validated() -> None:
    from slacbench.estimators.base import ConfigError

    for bad in ({"outlier_probability": 1.0}, {"change_count": 11}, {"change_window": 0},
                {"change_chi2": -1.0}):
        with pytest.raises(ConfigError):
            RBPFConfig(**bad)  # type: ignore[arg-type]


def test_a_particle_predicting_the_robot_out_of_view_does_not_judge_a_change() -> None:
    rec = _tiny()
    k = int(np.flatnonzero(rec.cameras.detected[:, 0])[0])
    meas = camera_measurement(rec, k, 0)
    truth = np.asarray(rec.ground_truth.cameras)[0]
    pose = np.asarray(rec.ground_truth.robot)[k]
    # 2 m to the side the robot is still in front of camera 0 but beyond its image's edge.
    poses = np.stack([pose, pose + np.array([0.0, -2.0, 0.0])])
    cams = np.tile(truth, (2, 1))
    small = np.tile(1e-6 * np.eye(3), (2, 1, 1))
    out = propose(poses, small, [(meas, cams, small)], 1, np.random.default_rng(0), 0.9997,
                  want_nis=True)
    assert out.in_view[0].tolist() == [True, False]
    assert np.isfinite(out.nis[0]).all() and out.valid[0].tolist() == [True, False]
