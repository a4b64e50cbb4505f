"""GTSAM smoothers under the faults of issue 14: each fault injected on a short scenario, the
smoother's fault model checked against the truth (blob association among people, a bumped
camera's variable split, the wheel scale, the cameras' clock offsets), the new factors'
Jacobians against GTSAM's own numerics, and the defaults leaving a clean run unchanged."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators import gtsam_factors as gf
from slacbench.estimators.base import ConfigError, Estimate, apply_overrides
from slacbench.estimators.gtsam_smoothers import (
    BatchSmootherConfig,
    GtsamBatchSmoother,
    GtsamIsam2Smoother,
    Isam2SmootherConfig,
)

BUMP = (("bump.camera", 1), ("bump.time_s", 20.0), ("bump.translation_m", 0.1),
        ("bump.rotation_deg", 5.0))


def _load(source: str, *edits: tuple[str, object], duration: float, seed: int = 0) -> Recording:
    return SourceSpec(source, scenario_set=(("robot.duration", duration), *edits)).load(seed)


def _batch(recording: Recording, **settings: str) -> Estimate:
    config = apply_overrides(BatchSmootherConfig(), settings)
    return GtsamBatchSmoother(config).run(recording, np.random.default_rng(0))


def _isam2(recording: Recording, **settings: str) -> Estimate:
    config = apply_overrides(Isam2SmootherConfig(), settings)
    return GtsamIsam2Smoother(config).run(recording, np.random.default_rng(0))


def _camera_errors(estimate: Estimate, recording: Recording) -> np.ndarray:
    """Final camera position errors ``(n,)`` m against the truth."""
    assert estimate.cameras is not None and recording.ground_truth is not None
    truth = np.asarray(recording.ground_truth.cameras)
    return np.linalg.norm(estimate.cameras[-1, :, :2] - truth[:, :2], axis=1)


# -- factors -------------------------------------------------------------------------------------


def _numeric(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> np.ndarray:
    """Central differences of the whitened error along GTSAM's retraction of each variable."""
    cols = []
    for key in factor.keys():
        pose = chr(gtsam.Symbol(key).chr()) in "xc"
        dim = 3 if pose else values.atVector(key).shape[0]
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = 1e-6
            plus, minus = gtsam.Values(values), gtsam.Values(values)
            if pose:
                plus.update(key, values.atPose2(key).retract(d))
                minus.update(key, values.atPose2(key).retract(-d))
            else:
                plus.update(key, values.atVector(key) + d)
                minus.update(key, values.atVector(key) - d)
            cols.append((factor.whitenedError(plus) - factor.whitenedError(minus)) / 2e-6)
    return np.column_stack(cols)


@pytest.fixture(scope="module")
def tiny() -> Recording:
    return _load("tiny-2cam", duration=10.0)


def test_calibrated_odometry_factor_is_the_between_factor_at_unit_scale_with_exact_jacobians(
        tiny: Recording) -> None:
    k = 5
    factor = gf.calibrated_odometry_factor(tiny, k)
    values = gtsam.Values()
    values.insert(gf.robot_key(k - 1), gtsam.Pose2(1.0, 2.0, 0.3))
    values.insert(gf.robot_key(k), gtsam.Pose2(1.3, 2.1, 0.45))
    values.insert(gf.odometry_scale_key(), np.ones(2))
    np.testing.assert_allclose(factor.unwhitenedError(values),
                               gf.odometry_factor(tiny, k).unwhitenedError(values), atol=1e-12)
    values.update(gf.odometry_scale_key(), np.array([1.03, 0.97]))
    analytic, _ = factor.linearize(values).jacobian()
    np.testing.assert_allclose(analytic, _numeric(factor, values), rtol=1e-5, atol=1e-5)


def test_pixel_factor_with_a_clock_offset_has_exact_jacobians_and_no_offset_is_the_plain_one(
        tiny: Recording) -> None:
    rig = tiny.cameras
    assert rig is not None and tiny.ground_truth is not None
    k = int(np.flatnonzero(rig.detected[:, 0])[3])
    args = (gf.robot_key(k), gf.camera_key(0), rig.detections[k, 0], rig.pixel_cov[0],
            rig.intrinsics[0], float(rig.heights[0]))
    shifted = gf.pixel_factor(*args, offset_key=gf.time_offset_key(0),
                              velocity=np.array([0.4, 0.05, 0.3]))
    values = gtsam.Values()
    values.insert(gf.robot_key(k), gf.pose2(tiny.ground_truth.robot[k] + [0.02, -0.01, 0.05]))
    values.insert(gf.camera_key(0), gf.pose2(tiny.ground_truth.cameras[0] + [0.01, 0.02, 0.01]))
    values.insert(gf.time_offset_key(0), np.zeros(1))
    np.testing.assert_allclose(shifted.unwhitenedError(values),
                               gf.pixel_factor(*args).unwhitenedError(values), atol=1e-12)
    values.update(gf.time_offset_key(0), np.array([0.08]))
    analytic, _ = shifted.linearize(values).jacobian()
    np.testing.assert_allclose(analytic, _numeric(shifted, values), rtol=1e-5, atol=1e-4)


# -- defaults ------------------------------------------------------------------------------------


def test_defaults_on_a_clean_recording_run_todays_graph(tiny: Recording) -> None:
    assert not BatchSmootherConfig().models_faults(tiny)
    plain = _batch(tiny)
    assert "camera_changes" not in plain.diagnostics
    assert plain.odometry_scale is None and plain.camera_time_offset is None
    # The fault path with a change test that never fires builds the same graph.
    faulted = _batch(tiny, change_detection="true", change_chi2="1e9")
    assert faulted.cameras is not None and plain.cameras is not None
    np.testing.assert_allclose(faulted.cameras, plain.cameras, atol=1e-6)
    np.testing.assert_allclose(faulted.robot, plain.robot, atol=1e-6)
    np.testing.assert_array_equal(faulted.diagnostics["camera_changes"], 0.0)


def test_fault_settings_are_validated_in_one_line() -> None:
    with pytest.raises(ConfigError, match="change_count"):
        BatchSmootherConfig(change_window=4, change_count=5)
    with pytest.raises(ConfigError, match="estimate_time_offset"):
        Isam2SmootherConfig(formulation="builtin", estimate_time_offset=True)
    with pytest.raises(ConfigError, match="gate_chi2"):
        BatchSmootherConfig(gate_chi2=-1.0)


# -- people: association over blobs --------------------------------------------------------------


@pytest.fixture(scope="module")
def crowded() -> Recording:
    return _load("paper-3cam", ("people.count", 1), ("people.presence", 0.5),
                 ("people.visit_s", 2.0), duration=24.0)


@pytest.mark.parametrize("run", [_batch, _isam2], ids=["batch", "isam2"])
def test_association_keeps_people_out_of_the_cameras(crowded: Recording, run) -> None:
    rig = crowded.cameras
    assert rig is not None and rig.blobs is not None
    largest = run(crowded, associate="false")  # the paper's front end: the largest blob
    chosen = run(crowded, gate_chi2="13.8")
    assert chosen.cameras is not None and np.all(np.isfinite(chosen.cameras))
    assert _camera_errors(largest, crowded).max() > 0.3
    assert _camera_errors(chosen, crowded).max() < 0.05


# -- a bumped camera -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bumped() -> Recording:
    return _load("paper-3cam", *BUMP, duration=40.0)


def test_batch_splits_the_bumped_camera_and_reports_each_variable_where_it_applies(
        bumped: Recording) -> None:
    gt = bumped.ground_truth
    assert gt is not None and gt.camera_track is not None
    averaged = _batch(bumped, robust="cauchy")
    split = _batch(bumped, robust="cauchy", change_detection="true")
    assert split.cameras is not None
    changes = split.diagnostics["camera_changes"]
    assert changes[-1] == 1.0
    start = int(np.argmax(changes > 0))
    bump = int(np.argmax(np.any(gt.camera_track[:, 1] != gt.camera_track[0, 1], axis=1)))
    assert bump <= start <= bump + 50
    # before the split camera 1 is the old variable, from it the new one: both near the truth
    before = np.linalg.norm(split.cameras[bump - 1, 1, :2] - gt.camera_track[bump - 1, 1, :2])
    after = _camera_errors(split, bumped)
    assert before < 0.05 and after[1] < 0.08
    assert after[1] < 0.5 * _camera_errors(averaged, bumped)[1]
    np.testing.assert_array_equal(split.cameras[start, [0, 2]], split.cameras[-1, [0, 2]])


def test_isam2_splits_only_the_bumped_camera(bumped: Recording) -> None:
    online = _isam2(bumped, robust="cauchy", change_detection="true")
    assert online.diagnostics["camera_changes"][-1] == 1.0
    errors = _camera_errors(online, bumped)
    assert errors[1] < 0.06
    assert errors.max() < 0.1


# -- wheels and clocks -----------------------------------------------------------------------------


@pytest.mark.parametrize("run", [_batch, _isam2], ids=["batch", "isam2"])
def test_wheel_scale_is_estimated(run) -> None:
    recording = _load("paper-3cam", ("wheels.scale_error", 0.02),
                      ("wheels.wheelbase_error", 0.01), duration=60.0)
    gt = recording.ground_truth
    assert gt is not None and gt.odometry_scale is not None
    estimate = run(recording, calibrate_odometry="true")
    assert estimate.odometry_scale is not None
    assert estimate.odometry_scale.shape == (recording.n_frames, 2)
    assert abs(estimate.odometry_scale[-1, 0] - gt.odometry_scale[0]) < 0.005
    # the rotation scale is seen only through the heading's effect on the path: weaker
    assert abs(estimate.odometry_scale[-1, 1] - gt.odometry_scale[1]) < 0.03


def test_clock_offsets_are_estimated_on_a_back_and_forth_drive() -> None:
    recording = _load("hall-5cam", ("clocks.offset_s", 0.1), duration=40.0)
    gt = recording.ground_truth
    assert gt is not None and gt.camera_time_offset is not None
    estimate = _batch(recording, estimate_time_offset="true")
    assert estimate.camera_time_offset is not None
    seen = np.asarray(recording.cameras.detected).sum(axis=0) > 20  # type: ignore[union-attr]
    error = np.abs(estimate.camera_time_offset[-1] - gt.camera_time_offset)[seen]
    # A common offset of every camera is nearly a time shift of the whole path, which the
    # odometry cannot tell from the truth: 40 s pin each camera's offset to within a few
    # tens of ms of its 100 ms.
    assert error.max() < 0.07
    assert np.mean(error) < 0.05


# -- formulations and camera models ----------------------------------------------------------------


def test_builtin_formulation_takes_association_and_wheels(crowded: Recording) -> None:
    estimate = _batch(crowded, formulation="builtin", gate_chi2="13.8",
                      calibrate_odometry="true")
    assert estimate.cameras is not None and np.all(np.isfinite(estimate.cameras))
    assert _camera_errors(estimate, crowded).max() < 0.05
    assert estimate.odometry_scale is not None


def test_builtin_formulation_splits_the_bumped_camera(bumped: Recording) -> None:
    averaged = _isam2(bumped, formulation="builtin", robust="cauchy")
    estimate = _isam2(bumped, formulation="builtin", robust="cauchy", change_detection="true")
    assert estimate.diagnostics["camera_changes"][-1] == 1.0
    assert _camera_errors(estimate, bumped)[1] < 0.5 * _camera_errors(averaged, bumped)[1]


@pytest.mark.parametrize("run", [_batch, _isam2], ids=["batch", "isam2"])
def test_every_fault_model_runs_on_6dof_cameras(run) -> None:
    recording = _load("ceiling-4cam", ("clocks.offset_s", 0.05), ("wheels.scale_error", 0.02),
                      duration=12.0)
    assert recording.camera_dim == 6
    estimate = run(recording, robust="cauchy", change_detection="true",
                   calibrate_odometry="true", estimate_time_offset="true")
    assert estimate.cameras is not None and estimate.cameras.shape[-1] == 6
    assert np.all(np.isfinite(estimate.cameras))
    assert estimate.camera_time_offset is not None and estimate.odometry_scale is not None
    assert np.all(np.isfinite(estimate.camera_time_offset))
    assert np.all(np.isfinite(estimate.odometry_scale))
