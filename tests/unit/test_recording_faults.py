"""The recording fields faults need: every blob a detector found, and truth that moves."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from slacbench.core.recording import (
    BlobDetections,
    RecordingError,
    load_recording,
    save_recording,
)
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate


@pytest.fixture(scope="module")
def recording():
    return simulate(load_scenario("tiny-2cam"), 3).window(0, 30)


def _blobs(rec, per_frame=2):
    """Two blobs per camera and frame: the robot's detection (where it has one) and a
    person's at a fixed pixel."""
    frames, cams, pixels, areas = [], [], [], []
    for k in range(rec.n_frames):
        for c in range(rec.n_cameras):
            if rec.cameras.detected[k, c]:
                frames.append(k), cams.append(c), pixels.append(rec.cameras.detections[k, c])
                areas.append(900.0)
            if per_frame > 1:
                frames.append(k), cams.append(c), pixels.append([100.0, 50.0]), areas.append(400.0)
    return BlobDetections(frame=np.array(frames), camera=np.array(cams),
                          pixel=np.array(pixels), area=np.array(areas))


def test_blobs_round_trip_and_window(recording, tmp_path):
    rig = dataclasses.replace(recording.cameras, blobs=_blobs(recording))
    rec = dataclasses.replace(recording, cameras=rig)
    back = load_recording(save_recording(rec, tmp_path / "rec"))
    for name in ("frame", "camera", "pixel", "area"):
        np.testing.assert_array_equal(getattr(back.cameras.blobs, name),
                                      getattr(rig.blobs, name))
    part = rec.window(10, 20)
    want = rig.blobs.frame[(rig.blobs.frame >= 10) & (rig.blobs.frame < 20)] - 10
    np.testing.assert_array_equal(part.cameras.blobs.frame, want)
    sl = part.cameras.blobs.at_frame(0)
    assert set(part.cameras.blobs.camera[sl]) == set(range(rec.n_cameras))


def test_a_recording_without_blobs_is_stored_as_before(recording, tmp_path):
    save_recording(recording, tmp_path / "rec")
    with np.load(tmp_path / "rec" / "arrays.npz") as npz:
        assert not any(k.startswith("cameras.blobs") for k in npz.files)
    assert load_recording(tmp_path / "rec").cameras.blobs is None


@pytest.mark.parametrize(("change", "message"), [
    (lambda b: dataclasses.replace(b, frame=b.frame[::-1].copy()), "blobs must be sorted by frame"),
    (lambda b: dataclasses.replace(b, camera=b.camera + 5), "blob camera index"),
    (lambda b: dataclasses.replace(b, frame=b.frame + 100), "is past the last of 30 frames"),
    (lambda b: dataclasses.replace(b, area=-b.area), "blob area (px^2) must be positive"),
    (lambda b: dataclasses.replace(b, pixel=b.pixel + 1e4), "lies outside its camera's image"),
    (lambda b: dataclasses.replace(b, pixel=np.full_like(b.pixel, np.nan)), "blob pixel"),
])
def test_bad_blobs_are_refused_in_one_line(recording, change, message):
    with pytest.raises(RecordingError, match=None) as info:
        dataclasses.replace(recording.cameras, blobs=change(_blobs(recording)))
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_moving_camera_truth_is_checked_and_windowed(recording, tmp_path):
    truth = recording.ground_truth
    track = np.repeat(truth.cameras[None], recording.n_frames, axis=0)
    track[15:, 0, :2] += 0.1  # camera 0 is knocked 10 cm at frame 15
    gt = dataclasses.replace(truth, camera_track=track, cameras=track[-1],
                             camera_time_offset=np.array([0.1, -0.05]),
                             odometry_scale=np.array([1.02, 0.99]))
    rec = dataclasses.replace(recording, ground_truth=gt)
    back = load_recording(save_recording(rec, tmp_path / "rec"))
    np.testing.assert_array_equal(back.ground_truth.camera_track, track)
    np.testing.assert_array_equal(back.ground_truth.camera_time_offset, [0.1, -0.05])
    before = rec.window(0, 10)
    np.testing.assert_array_equal(before.ground_truth.cameras, truth.cameras)
    with pytest.raises(RecordingError, match="must equal the last row of camera_track"):
        dataclasses.replace(recording, ground_truth=dataclasses.replace(gt, cameras=truth.cameras))
    with pytest.raises(RecordingError, match="camera_time_offset"):
        dataclasses.replace(recording, ground_truth=dataclasses.replace(
            gt, camera_time_offset=np.zeros(3)))
    with pytest.raises(RecordingError, match="odometry_scale must be positive"):
        dataclasses.replace(recording, ground_truth=dataclasses.replace(
            gt, odometry_scale=np.array([1.0, 0.0])))
