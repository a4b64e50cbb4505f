"""Recordings with 6-DOF cameras: a hand-built one (tilted wall cameras and a ceiling camera
with distorting lenses, detections from ``project6`` of the truth), its validation, save/load,
windows, and planar estimators refusing it with one line."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.models import LensIntrinsics, OdometryNoise, StateLayout
from slacbench.core.occupancy import OCCUPIED, OccupancyGrid
from slacbench.core.recording import (
    FORMAT_VERSION,
    FORMAT_VERSION_6DOF,
    CameraRig,
    GroundTruth,
    LaserScans,
    Prior,
    RangeMeasurements,
    Recording,
    RecordingError,
    load_recording,
    save_recording,
)
from slacbench.estimators import registry
from slacbench.eval.cli import main
from slacbench.eval.commands import EXIT_INPUT

POINT_HEIGHT = 0.25  # m above the floor
PIXEL_SIGMA = 1.5  # px
#: [x, y, z, roll, pitch, yaw] (m, rad): two wall cameras tilted down, one on the ceiling.
TRUE_CAMERAS = np.array([
    [-3.0, -0.5, 2.2, math.radians(2.0), math.radians(25.0), math.radians(5.0)],
    [3.0, 2.0, 2.5, math.radians(-3.0), math.radians(40.0), math.radians(-150.0)],
    [0.3, -0.2, 2.8, math.radians(1.0), math.radians(80.0), math.radians(90.0)],
])
WIDE_BARREL = LensIntrinsics(fx=300.0, fy=302.0, cx=322.0, cy=238.0, k1=-0.25, k2=0.06,
                             p1=1e-3, p2=-5e-4, k3=-0.005)
LENSES = (LensIntrinsics(fx=420.0, fy=418.0, k1=-0.05, k2=0.01),
          LensIntrinsics(fx=400.0, fy=400.0), WIDE_BARREL)
#: Hand-measured priors: 0.3 m, 0.1 m in height, 5 deg on each angle (1-sigma).
PRIOR_SIGMAS = np.array([0.3, 0.3, 0.1, *np.radians([5.0, 5.0, 5.0])])


def circle_path(n_frames: int) -> np.ndarray:
    """A lap of radius 1.5 m about (0, 0.3) m, driving counter-clockwise: poses (T, 3)."""
    angle = np.linspace(0.0, 2.0 * np.pi, n_frames)
    return np.column_stack([1.5 * np.cos(angle), 0.3 + 1.5 * np.sin(angle),
                            models.wrap_angle(angle + 0.5 * np.pi)])


def build_recording(rng: np.random.Generator, n_frames: int = 60, **changes) -> Recording:
    """A small 6-DOF recording, everything random drawn from rng; ``changes`` replace fields of
    the rig (``rig_*``), the prior (``prior_*``) or the truth (``truth_*``) before validation."""
    truth = circle_path(n_frames)
    odometry = models.relative_increments(truth)
    odometry[1:] += rng.normal(0.0, [0.005, 0.005, 0.003], size=(n_frames - 1, 3))
    pixels, _, in_view = models.project6(truth, TRUE_CAMERAS, LENSES, POINT_HEIGHT)
    noisy = pixels + rng.normal(0.0, PIXEL_SIGMA, size=pixels.shape)
    size = np.array([[lens.width, lens.height] for lens in LENSES], dtype=float)
    detected = in_view & np.all((noisy >= 0) & (noisy < size), axis=-1)
    prior_cameras = TRUE_CAMERAS + rng.normal(0.0, PRIOR_SIGMAS, size=TRUE_CAMERAS.shape)
    pick = {prefix: {k[len(prefix):]: v for k, v in changes.items() if k.startswith(prefix)}
            for prefix in ("rig_", "prior_", "truth_")}
    rig = dict(camera_dim=6, lenses=LENSES, point_height=POINT_HEIGHT,
               pixel_cov=np.tile(PIXEL_SIGMA**2 * np.eye(2), (3, 1, 1)),
               detections=np.where(detected[..., None], noisy, np.nan), detected=detected)
    prior = dict(robot_mean=truth[0], robot_cov=np.diag([0.05, 0.05, math.radians(2.0)]) ** 2,
                 camera_mean=prior_cameras,
                 camera_cov=np.tile(np.diag(PRIOR_SIGMAS**2), (3, 1, 1)))
    gt = dict(robot=truth, cameras=TRUE_CAMERAS)
    return Recording(
        name="hand-6dof", timestamps=0.2 * np.arange(n_frames), odometry=odometry,
        odometry_noise=OdometryNoise(), prior=Prior(**(prior | pick["prior_"])),
        cameras=CameraRig(**(rig | pick["rig_"])), ground_truth=GroundTruth(**(gt | pick["truth_"])),
        metadata=(("source", "hand-built"),))


@pytest.fixture(scope="module")
def recording() -> Recording:
    return build_recording(np.random.default_rng(12))


def test_the_hand_built_recording_sees_the_path_through_every_camera(recording):
    rig = recording.cameras
    assert (rig.camera_dim, rig.n, recording.n_cameras, recording.camera_dim) == (6, 3, 3, 6)
    assert rig.intrinsics == () and rig.heights.shape == (0,)
    seen = rig.detected.sum(axis=0)
    assert np.all(seen >= 10), seen
    # The noise is what was added: detections sit within a few sigma of the true projection.
    truth = recording.ground_truth
    pixels, _, _ = models.project6(truth.robot, truth.cameras, rig.lenses, rig.point_height)
    residual = (rig.detections - pixels)[rig.detected]
    assert np.all(np.abs(residual) < 6 * PIXEL_SIGMA)
    assert 0.5 * PIXEL_SIGMA < residual.std() < 2.0 * PIXEL_SIGMA


def test_layout_of_6dof_cameras(recording):
    layout = recording.layout
    assert layout == StateLayout(n_cameras=3, camera_dim=6)
    assert layout.dim == 3 + 18
    assert layout.camera(1) == slice(9, 15) and layout.cameras == slice(3, 21)
    assert layout.angle_indices == (2, 6, 7, 8, 12, 13, 14, 18, 19, 20)
    beacons = StateLayout(n_cameras=2, n_beacons=2, range_calibration_groups=1, camera_dim=6)
    assert (beacons.beacon(0), beacons.beacons, beacons.range_calibration(1)) == (
        slice(15, 17), slice(15, 19), slice(19, 21))
    assert beacons.dim == 21
    # The planar layout is the default, index for index.
    assert StateLayout(n_cameras=2).angle_indices == (2, 5, 8)
    assert StateLayout(n_cameras=2, camera_dim=3) == StateLayout(n_cameras=2)
    with pytest.raises(ValueError, match="camera_dim must be 3"):
        StateLayout(n_cameras=1, camera_dim=4)


def test_a_straight_down_ceiling_camera_is_valid():
    down = TRUE_CAMERAS.copy()
    down[2, 4] = models.euler_from_rotation(models.rotation_from_euler(
        [0.0, 0.5 * np.pi, 0.3]))[1]  # pi/2 out of a rotation matrix, round-off included
    rec = build_recording(np.random.default_rng(1), truth_cameras=down)
    assert rec.ground_truth.cameras[2, 4] == pytest.approx(0.5 * np.pi)


def _bad(rng_seed: int = 3, **changes) -> str:
    with pytest.raises(RecordingError) as info:
        build_recording(np.random.default_rng(rng_seed), **changes)
    message = str(info.value)
    assert "\n" not in message
    return message


def _with(array: np.ndarray, index: tuple, value: float) -> np.ndarray:
    out = np.array(array, dtype=float)
    out[index] = value
    return out


@pytest.mark.parametrize(("changes", "expected"), [
    ({"prior_camera_mean": _with(TRUE_CAMERAS, (1, 2), -0.2)},
     "prior camera mean: camera 1 has z = -0.2 m"),
    ({"prior_camera_mean": _with(TRUE_CAMERAS, (0, 2), 0.0)}, "prior camera mean: camera 0 has z = 0"),
    ({"prior_camera_mean": _with(TRUE_CAMERAS, (2, 4), math.radians(95.0))},
     "prior camera mean: camera 2 has pitch 95 deg; pitch must lie within [-90, 90] deg"),
    ({"prior_camera_mean": _with(TRUE_CAMERAS, (0, 3), np.nan)},
     "prior camera mean contains NaN"),
    ({"prior_camera_mean": _with(TRUE_CAMERAS, (0, 5), np.inf)},
     "prior camera mean contains NaN or infinite"),
    ({"prior_camera_mean": TRUE_CAMERAS[:, :5]}, "prior camera mean must have shape ?x3 (planar"),
    ({"prior_camera_mean": TRUE_CAMERAS[:, [0, 1, 5]], "prior_camera_cov": np.tile(np.eye(3), (3, 1, 1))},
     "prior camera mean has 3 parameters per camera, the rig's cameras 6"),
    ({"prior_camera_cov": np.tile(np.eye(3), (3, 1, 1))}, "prior camera covariance must have shape 3x6x6"),
    ({"prior_camera_cov": _with(np.tile(np.eye(6), (3, 1, 1)), (1, 4, 4), -1.0)},
     "prior camera covariance 1 must be positive definite"),
    ({"prior_camera_cov": _with(np.tile(np.eye(6), (3, 1, 1)), (2, 0, 5), 0.5)},
     "prior camera covariance 2 must be symmetric"),
    ({"truth_cameras": _with(TRUE_CAMERAS, (2, 2), -2.8)}, "ground-truth cameras: camera 2 has z = -2.8 m"),
    ({"truth_cameras": _with(TRUE_CAMERAS, (0, 4), math.radians(-91.0))},
     "ground-truth cameras: camera 0 has pitch -91 deg"),
    ({"truth_cameras": _with(TRUE_CAMERAS, (1, 3), np.nan)}, "ground-truth cameras contains NaN"),
    ({"truth_cameras": TRUE_CAMERAS[:, [0, 1, 5]]}, "ground-truth cameras must have shape 3x6"),
    ({"rig_point_height": None}, "needs point_height"),
    ({"rig_point_height": -0.1}, "point_height (m above the floor of the robot's detected point)"),
    ({"rig_point_height": float("nan")}, "point_height"),
    ({"rig_point_height": "0.25"}, "point_height must be a number"),
    ({"rig_lenses": LENSES[:2]}, "pixel covariance must have shape 2x2x2"),
    ({"rig_lenses": (LENSES[0], "wide", LENSES[2])}, "camera 1 lens must be LensIntrinsics"),
    ({"rig_intrinsics": (models.CameraIntrinsics(),) * 3}, "intrinsics and heights must be empty"),
    ({"rig_heights": np.ones(3)}, "intrinsics and heights must be empty"),
    ({"rig_camera_dim": 4}, "camera_dim must be 3 (planar cameras) or 6"),
    ({"rig_camera_dim": True}, "camera_dim must be 3"),
    ({"rig_camera_dim": 3}, "lenses and point_height describe 6-DOF cameras"),
])
def test_bad_6dof_input_is_one_line_naming_the_field(changes, expected):
    assert expected in _bad(**changes)


def test_a_detection_outside_its_lens_image_is_refused(recording):
    rig = recording.cameras
    frame = int(np.flatnonzero(rig.detected[:, 1])[0])
    detections = _with(rig.detections, (frame, 1, 0), 700.0)
    message = _bad(rig_detections=detections, rig_detected=rig.detected)
    assert message.startswith(f"detections: camera 1 frame {frame} at (700,")
    assert "outside its 640x480 image" in message


def test_a_lens_that_folds_back_cannot_enter_a_rig():
    with pytest.raises(ValueError, match="folds back inside the image"):
        LensIntrinsics(fx=300.0, fy=300.0, k1=-0.6)


def _same_recording(a: Recording, b: Recording) -> None:
    assert a.name == b.name and a.metadata == b.metadata
    assert (a.cameras.camera_dim, a.cameras.lenses, a.cameras.point_height) == (
        b.cameras.camera_dim, b.cameras.lenses, b.cameras.point_height)
    for name in ("pixel_cov", "detections", "detected", "heights"):
        np.testing.assert_array_equal(getattr(a.cameras, name), getattr(b.cameras, name))
    for part in ("prior", "ground_truth"):
        for f in dataclasses.fields(getattr(a, part)):
            np.testing.assert_array_equal(getattr(getattr(a, part), f.name),
                                          getattr(getattr(b, part), f.name), err_msg=f.name)
    np.testing.assert_array_equal(a.timestamps, b.timestamps)
    np.testing.assert_array_equal(a.odometry, b.odometry)


def test_save_and_load_round_trip_as_format_version_2(recording, tmp_path):
    save_recording(recording, tmp_path / "rec")
    meta = json.loads((tmp_path / "rec" / "recording.json").read_text())
    assert (meta["format_version"], meta["camera_dof"], meta["point_height"]) == (
        FORMAT_VERSION_6DOF, 6, POINT_HEIGHT)
    assert meta["cameras"][2]["k1"] == WIDE_BARREL.k1
    with np.load(tmp_path / "rec" / "arrays.npz") as npz:
        assert "cameras.heights" not in npz.files
        assert npz["prior.camera_cov"].shape == (3, 6, 6)
    back = load_recording(tmp_path / "rec")
    _same_recording(recording, back)
    assert back.layout == recording.layout


def test_a_planar_recording_keeps_format_version_1(tmp_path):
    planar = load_recording(registry_recording_dir())
    save_recording(planar, tmp_path / "planar")
    meta = json.loads((tmp_path / "planar" / "recording.json").read_text())
    assert meta["format_version"] == FORMAT_VERSION and "camera_dof" not in meta
    # A version-2 file may say its cameras are planar.
    meta |= {"format_version": FORMAT_VERSION_6DOF, "camera_dof": 3}
    (tmp_path / "planar" / "recording.json").write_text(json.dumps(meta))
    again = load_recording(tmp_path / "planar")
    assert again.camera_dim == 3
    np.testing.assert_array_equal(again.cameras.heights, planar.cameras.heights)


def registry_recording_dir():
    from slacbench.estimators import testing

    return testing.RECORDINGS_DIR / "camera"


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda m: m.pop("point_height"), "lacks 'point_height'"),
    (lambda m: m.update(point_height="high"), "'point_height' must be a number"),
    (lambda m: m.pop("camera_dof"), "lacks 'camera_dof'"),
    (lambda m: m.update(camera_dof=5), "'camera_dof' must be 3 or 6, got 5"),
    (lambda m: m.update(camera_dof=3), "unknown key(s) in cameras[0]: 'fx'"),
    (lambda m: m["cameras"][1].pop("k2"), "lacks cameras[1].'k2'"),
    (lambda m: m["cameras"][0].update(k1="x"), "cameras[0].'k1' must be a number"),
    (lambda m: m["cameras"][0].update(f=400.0), "unknown key(s) in cameras[0]: 'f'"),
    (lambda m: m["cameras"][2].update(k1=-0.9), "folds back inside the image"),
    (lambda m: m.update(format_version=3), "unsupported recording format 3"),
    (lambda m: m.update(format_version=1), "unknown key(s) in cameras[0]"),
])
def test_malformed_6dof_files_are_one_line(recording, tmp_path, edit, expected):
    where = save_recording(recording, tmp_path / "rec")
    meta = json.loads((where / "recording.json").read_text())
    edit(meta)
    (where / "recording.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError) as info:
        load_recording(where)
    assert expected in str(info.value) and "\n" not in str(info.value)


def test_window_keeps_the_6dof_cameras(recording):
    part = recording.window(10, 40)
    assert part.n_frames == 30 and part.layout == recording.layout
    assert (part.cameras.camera_dim, part.cameras.lenses, part.cameras.point_height) == (
        6, LENSES, POINT_HEIGHT)
    np.testing.assert_array_equal(part.cameras.detections, recording.cameras.detections[10:40])
    np.testing.assert_array_equal(part.prior.camera_mean, recording.prior.camera_mean)
    np.testing.assert_array_equal(part.ground_truth.cameras, TRUE_CAMERAS)
    np.testing.assert_array_equal(part.prior.robot_mean, recording.ground_truth.robot[10])


def with_every_sensor(rec: Recording, rng: np.random.Generator) -> Recording:
    """rec plus two range beacons (surveyed), laser scans of an empty room and its map, so
    that no estimator refuses it for a missing sensor."""
    truth = rec.ground_truth.robot
    beacons = np.array([[-4.0, -3.0], [4.0, 3.0]])
    frame = np.repeat(np.arange(rec.n_frames), 2)
    beacon = np.tile([0, 1], rec.n_frames)
    value = np.linalg.norm(truth[frame, :2] - beacons[beacon], axis=1)
    ranges = RangeMeasurements(frame=frame, beacon=beacon,
                               value=value + rng.normal(0.0, 0.05, size=value.shape),
                               sigma=0.05, beacon_ids=("b0", "b1"), calibration_groups=0)
    laser = LaserScans(angles=np.linspace(-np.pi / 2, np.pi / 2, 9),
                       ranges=np.full((rec.n_frames, 9), 8.0), max_range=8.0)
    cells = np.zeros((100, 120), dtype=np.int8)
    cells[[0, -1], :] = cells[:, [0, -1]] = OCCUPIED
    prior = dataclasses.replace(rec.prior, beacon_mean=beacons,
                                beacon_cov=np.tile(0.01 * np.eye(2), (2, 1, 1)))
    return dataclasses.replace(
        rec, ranges=ranges, laser=laser, prior=prior,
        occupancy=OccupancyGrid(cells=cells, resolution=0.1, origin=np.array([-6.0, -5.0, 0.0])),
        ground_truth=dataclasses.replace(rec.ground_truth, beacons=beacons))


@pytest.mark.parametrize("name", registry.available())
def test_an_estimator_refuses_a_camera_model_it_does_not_handle_in_one_line(recording, name):
    everything = with_every_sensor(recording, np.random.default_rng(5))
    estimator = registry.create(name)
    reason = estimator.supports(everything)
    if "cameras" not in estimator.uses or 6 in estimator.camera_dof:
        # It runs beside 6-DOF cameras (or ignores cameras): any refusal is for another reason.
        assert reason is None or "6-DOF" not in reason, reason
        return
    assert reason is not None, f"{name} would run on 6-DOF cameras"
    assert "\n" not in reason and "6-DOF (x, y, z, roll, pitch, yaw)" in reason, reason
    assert reason.startswith(f"{name} handles planar (x, y, yaw) cameras only"), reason


def test_slac_run_refuses_a_6dof_recording_with_exit_2(recording, tmp_path, capsys, monkeypatch):
    # An estimator that handles planar cameras only, as a plugin may.
    monkeypatch.setattr(type(registry.create("ekf")), "camera_dof", (3,))
    save_recording(recording, tmp_path / "rec")
    code = main(["run", str(tmp_path / "rec"), "-e", "ekf", "--out", str(tmp_path / "out"),
                 "--no-plot", "-q"])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == EXIT_INPUT
    assert len(lines) == 1 and lines[0].startswith("error: ") and "ekf handles planar" in lines[0]
    assert not (tmp_path / "out").exists()
