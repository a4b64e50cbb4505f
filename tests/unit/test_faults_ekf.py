"""The EKF under the faults of the world: people in view, a bumped camera, wheels that lie,
camera clocks that disagree -- each injected on a short recording and checked against truth."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import Estimate
from slacbench.estimators.ekf import (
    EKFConfig,
    SLACExtendedKalmanFilter,
    SLACKalmanFilter,
    initial_state,
)
from slacbench.eval.cameras import camera_errors

#: The iterated, gated EKF: the best of the filter's settings on clean and faulty runs.
BEST = {"iterations": 5, "gate_chi2": 13.8}


def _load(source: str, seed: int, **edits: Any) -> Recording:
    return SourceSpec(source, scenario_set=tuple(edits.items())).load(seed)


def _run(recording: Recording, **config: Any) -> Estimate:
    return SLACExtendedKalmanFilter(EKFConfig(**config)).run(recording, np.random.default_rng(0))


def _aligned_errors(recording: Recording, cameras: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Final gauge-aligned camera errors ``(n,)`` m and ``(n,)`` deg against the truth."""
    assert recording.ground_truth is not None and recording.ground_truth.cameras is not None
    e = camera_errors(cameras, recording.ground_truth.cameras)
    return e.trans_aligned_m, e.yaw_aligned_deg


@pytest.fixture(scope="module")
def tiny() -> Recording:
    return _load("tiny-2cam", 0)


# -- defaults ---------------------------------------------------------------------------------


def test_without_a_blob_table_association_changes_nothing(tiny: Recording) -> None:
    assert tiny.cameras is not None and tiny.cameras.blobs is None
    on, off = _run(tiny), _run(tiny, associate=False)
    np.testing.assert_array_equal(on.robot, off.robot)
    np.testing.assert_array_equal(on.cameras, off.cameras)
    assert on.odometry_scale is None and on.camera_time_offset is None
    assert "camera_changes" not in on.diagnostics


def test_change_detection_on_a_clean_run_finds_no_change_and_changes_nothing(
        tiny: Recording) -> None:
    watched, plain = _run(tiny, change_detection=True, **BEST), _run(tiny, **BEST)
    np.testing.assert_array_equal(watched.diagnostics["camera_changes"], 0.0)
    np.testing.assert_array_equal(watched.robot, plain.robot)
    np.testing.assert_array_equal(watched.cameras, plain.cameras)


def test_bad_fault_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="change_count"):
        EKFConfig(change_window=5, change_count=6)
    with pytest.raises(ValueError, match="change_window"):
        EKFConfig(change_window=0)
    with pytest.raises(ValueError, match="change_chi2"):
        EKFConfig(change_chi2=float("nan"))


# -- people: data association over the blobs -------------------------------------------------


def test_association_finds_the_robots_blob_among_people() -> None:
    """Half the time a person walks through paper-3cam: the largest blob is often the person,
    which the gate then throws away; choosing among every blob keeps the robot's."""
    rec = _load("paper-3cam", 1, **{"robot.duration": 20.0, "people.count": 1,
                                    "people.presence": 0.5, "people.visit_s": 2.0})
    assert rec.cameras is not None and rec.cameras.blobs is not None
    chosen = _run(rec, **BEST)
    largest = _run(rec, associate=False, **BEST)
    used, used_largest = (e.diagnostics["measurements_used"].sum() for e in (chosen, largest))
    assert used > 1.2 * used_largest
    trans, yaw = _aligned_errors(rec, chosen.cameras[-1])
    assert trans.max() < 0.04 and yaw.max() < 0.5
    assert np.all(np.isfinite(_run(rec, iterations=5).cameras))  # nearest blob, no gate


# -- a bumped camera: change detection ---------------------------------------------------------


def test_a_bumped_camera_is_reopened_and_recovers() -> None:
    rec = _load("paper-3cam", 1, **{"robot.duration": 30.0, "bump.camera": 1,
                                    "bump.time_s": 10.0, "bump.translation_m": 0.1,
                                    "bump.rotation_deg": 5.0})
    watched = _run(rec, change_detection=True, **BEST)
    changes = watched.diagnostics["camera_changes"]
    assert changes[-1] == 1.0
    assert rec.timestamps[int(np.argmax(changes > 0))] > 10.0  # after the bump, not before
    trans, yaw = _aligned_errors(rec, watched.cameras[-1])
    assert trans[1] < 0.03 and yaw[1] < 0.5
    _, yaw_averaged = _aligned_errors(rec, _run(rec, **BEST).cameras[-1])
    assert yaw_averaged[1] > 3.0  # without it the filter keeps the old pose


@pytest.mark.parametrize("source", ["tiny-2cam", "ceiling-4cam"])
def test_reopening_a_camera_restores_its_prior_around_its_mean(source: str) -> None:
    rec = _load(source, 0).window(0, 30)
    kf = SLACKalmanFilter(rec, EKFConfig(iterations=3))
    kf.x, kf.P = kf.with_calibration_prior(*initial_state(rec))
    for k in range(1, 30):
        kf.predict(rec.odometry[k])
        kf.update_frame(k)
    before = kf.x.copy()
    kf.reopen_camera(1)
    lay = rec.layout
    sl = lay.camera(1)
    np.testing.assert_array_equal(kf.x, before)
    prior = rec.prior.camera_cov[1]
    if lay.camera_dim == 6:  # the prior over the parameters carried into the tangent here
        to_tangent = models.camera6_params_to_tangent(kf.x[sl])
        prior = to_tangent @ prior @ to_tangent.T
    np.testing.assert_allclose(kf.P[sl, sl], prior)
    others = np.r_[0:sl.start, sl.stop:kf.dim]
    np.testing.assert_array_equal(kf.P[sl][:, others], 0.0)
    assert kf.camera_changes == 1


# -- wheels: odometry calibration ---------------------------------------------------------------


def test_the_wheels_scale_is_estimated() -> None:
    rec = _load("paper-3cam", 1, **{"robot.duration": 30.0, "wheels.scale_error": 0.02,
                                    "wheels.wheelbase_error": 0.01})
    assert rec.ground_truth is not None and rec.ground_truth.odometry_scale is not None
    est = _run(rec, calibrate_odometry=True, **BEST)
    assert est.odometry_scale is not None and est.odometry_scale.shape == (rec.n_frames, 2)
    np.testing.assert_array_equal(est.odometry_scale[0], 1.0)  # the prior's mean at the start
    # 2 % and 1 % off at the start; within a quarter of that after 30 s.
    err = np.abs(est.odometry_scale[-1] - rec.ground_truth.odometry_scale)
    assert err[0] < 0.005 and err[1] < 0.0025


# -- clocks: a time offset per camera ---------------------------------------------------------


def test_the_cameras_clock_offsets_are_estimated() -> None:
    """Camera 1's clock runs 200 ms ahead of camera 0's (and of the odometry's). The offset
    common to every camera is nearly a shift of the robot along its path, which the odometry
    sees only at the turns; the offset between the cameras is what two views pin down."""
    rec = _load("tiny-2cam", 1, **{"clocks.offset_s": [0.0, 0.2]})
    est = _run(rec, estimate_time_offset=True, **BEST)
    assert est.camera_time_offset is not None
    assert est.camera_time_offset.shape == (rec.n_frames, 2)
    np.testing.assert_array_equal(est.camera_time_offset[0], 0.0)
    final = est.camera_time_offset[-1]
    assert abs((final[1] - final[0]) - 0.2) < 0.03


# -- the models' Jacobians, planar and 6-DOF ---------------------------------------------------


@pytest.fixture(scope="module", params=["paper-3cam", "ceiling-4cam"])
def calibrating(request: pytest.FixtureRequest) -> SLACKalmanFilter:
    """A filter with the wheels' scale and clock offsets in its state, away from their prior
    means, on frame 0's detections."""
    rec = _load(request.param, 0).window(0, 20)
    kf = SLACKalmanFilter(rec, EKFConfig(calibrate_odometry=True, estimate_time_offset=True))
    x, P = kf.with_calibration_prior(*initial_state(rec))
    assert kf.scale_slice is not None and kf.offset_slice is not None
    x[kf.scale_slice] = [1.03, 0.98]
    x[kf.offset_slice] = np.linspace(-0.1, 0.15, rec.n_cameras)
    kf.x, kf.P = x, P
    return kf


def _numeric_jacobian(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                      kf: SLACKalmanFilter) -> np.ndarray:
    h = 1e-6
    cols = []
    for j in range(x.size):
        d = np.zeros(x.size)
        d[j] = h
        cols.append((f(kf.retract(x, d)) - f(kf.retract(x, -d))) / (2 * h))
    return np.stack(cols, axis=1)


def test_the_measurement_jacobian_covers_the_clock_offsets(calibrating: SLACKalmanFilter) -> None:
    kf = calibrating
    assert kf.recording.cameras is not None
    k = int(np.flatnonzero(kf.recording.cameras.detected.sum(axis=1) >= 2)[0])
    meas = kf.frame_measurements(k)
    assert meas is not None and meas.velocity is not None and len(meas.cameras) >= 2
    H = kf.measurement_jacobian(kf.x, meas)
    numeric = _numeric_jacobian(lambda x: kf.measurement_function(x, meas), kf.x, kf)
    assert kf.offset_slice is not None
    assert np.abs(H[:, kf.offset_slice]).max() > 0
    np.testing.assert_allclose(H, numeric, atol=1e-5 * np.abs(H).max())


def test_the_motion_jacobian_covers_the_wheels_scale(calibrating: SLACKalmanFilter) -> None:
    kf = calibrating
    u = np.array([0.08, 0.002, 0.05])
    _, F, Q = kf.motion(kf.x, u)
    numeric = _numeric_jacobian(lambda x: kf.state_difference(kf.motion(x, u)[0], kf.x), kf.x, kf)
    assert kf.scale_slice is not None
    np.testing.assert_allclose(F[:3], numeric[:3], atol=1e-7)
    assert np.abs(F[:3, kf.scale_slice]).max() > 0
    # the process noise is the measured increment's, carried through the calibration
    moved = models.calibrate_increments(u, [1.03, 0.98])
    _, j_u = models.motion_jacobians(kf.x[None, :3], moved[None])
    scale_down = np.diag([1 / 1.03, 1 / 1.03, 1 / 0.98])
    q = models.odometry_covariance(u, kf.recording.odometry_noise)
    np.testing.assert_allclose(Q[:3, :3], j_u[0] @ scale_down @ q @ scale_down @ j_u[0].T,
                               rtol=1e-12, atol=1e-20)
    np.testing.assert_array_equal(Q[3:], 0.0)


def test_every_fault_setting_runs_on_6dof_cameras_with_every_fault() -> None:
    rec = _load("ceiling-4cam", 0, **{"robot.duration": 10.0, "people.count": 2,
                                      "bump.camera": 1, "bump.time_s": 5.0,
                                      "bump.translation_m": 0.1, "bump.rotation_deg": 5.0,
                                      "clocks.offset_s": 0.1, "wheels.scale_error": 0.02})
    assert rec.camera_dim == 6 and rec.cameras is not None and rec.cameras.blobs is not None
    settings = {"change_detection": True, "estimate_time_offset": True, "iterations": 3,
                "gate_chi2": 13.8}
    assert SLACExtendedKalmanFilter(EKFConfig(**settings)).supports(rec) is None
    est = _run(rec, **settings)
    assert est.cameras is not None and est.cameras.shape == (rec.n_frames, 4, 6)
    assert est.camera_time_offset is not None and est.camera_time_offset.shape == (rec.n_frames, 4)
    for values in (est.robot, est.cameras, est.camera_time_offset):
        assert np.all(np.isfinite(values))
    assert "camera_changes" in est.diagnostics
    # the wheels' translation scale is a gauge of 6-DOF cameras' heights: refused in one line
    reason = SLACExtendedKalmanFilter(EKFConfig(calibrate_odometry=True)).supports(rec)
    assert reason is not None and "planar cameras" in reason and "\n" not in reason

