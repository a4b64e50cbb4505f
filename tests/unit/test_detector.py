"""MOG2 detector: centroids on synthetic frames, blob limits, shadows and settings."""

from __future__ import annotations

import numpy as np
import pytest

from slacbench.datasets.detector import (
    DetectionError,
    DetectorConfig,
    ForegroundCentroidDetector,
    median_background,
)
from slacbench.datasets.scenario import load_scenario


def _background(rng: np.random.Generator, shape=(120, 160)) -> np.ndarray:
    return rng.integers(60, 180, size=shape, dtype=np.uint8)


def _noisy(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.clip(img.astype(int) + rng.integers(-2, 3, img.shape), 0, 255).astype(np.uint8)


def _primed(config: DetectorConfig, bg: np.ndarray, rng: np.random.Generator):
    det = ForegroundCentroidDetector(config)
    det.prime(bg)
    for _ in range(10):
        det.update(_noisy(bg, rng))
    return det


def test_square_centroid_is_exact():
    rng = np.random.default_rng(0)
    bg = _background(rng)
    det = _primed(DetectorConfig(opening=3, closing=3), bg, rng)
    for x0, y0 in [(20, 30), (70, 60), (100, 20)]:
        frame = _noisy(bg, rng)
        frame[y0:y0 + 16, x0:x0 + 20] = 250
        m = det.measure(frame)
        assert m.detected
        assert m.u == pytest.approx(x0 + 9.5, abs=0.3)
        assert m.v == pytest.approx(y0 + 7.5, abs=0.3)
        assert m.area == pytest.approx(320, rel=0.05)


def test_blob_size_limits_and_flicker():
    rng = np.random.default_rng(1)
    bg = _background(rng)
    det = _primed(DetectorConfig(min_area=30, max_area=2000), bg, rng)
    tiny = _noisy(bg, rng)
    tiny[50:53, 50:53] = 250
    assert not det.measure(tiny).detected
    flicker = np.clip(_noisy(bg, rng).astype(int) * 1.6, 0, 255).astype(np.uint8)
    result = det.measure(flicker)
    assert not result.detected and result.area > 2000
    assert np.isnan(result.u) and np.isnan(result.v)


def test_all_pixels_versus_largest_component():
    rng = np.random.default_rng(2)
    bg = _background(rng)
    frame = _noisy(bg, rng)
    frame[20:40, 20:40] = 250  # 400 px
    frame[80:90, 120:130] = 250  # 100 px
    all_px = _primed(DetectorConfig(blob="all"), bg, rng).measure(frame)
    largest = _primed(DetectorConfig(blob="largest"), bg, rng).measure(frame)
    assert largest.u == pytest.approx(29.5, abs=0.3) and largest.v == pytest.approx(29.5, abs=0.3)
    assert all_px.u == pytest.approx((400 * 29.5 + 100 * 124.5) / 500, abs=0.5)
    assert all_px.area == pytest.approx(500, rel=0.05)


def test_every_blob_is_reported_with_its_area_largest_first():
    rng = np.random.default_rng(4)
    bg = _background(rng)
    frame = _noisy(bg, rng)
    frame[80:90, 120:130] = 250  # 100 px
    frame[20:40, 20:40] = 250  # 400 px
    frame[60:63, 60:63] = 250  # 9 px: under min_area
    frame[100:120, 140:160] = 250  # cut by the bottom and right borders
    for blob in ("all", "largest"):
        m = _primed(DetectorConfig(blob=blob, min_area=40), bg, rng).measure(frame)
        assert m.blobs.shape == (2, 3)
        np.testing.assert_allclose(m.blobs[:, :2], [[29.5, 29.5], [124.5, 84.5]], atol=0.3)
        np.testing.assert_allclose(m.blobs[:, 2], [400, 100], rtol=0.05)
    kept = _primed(DetectorConfig(reject_cut=False), bg, rng).measure(frame)
    assert kept.blobs.shape[0] == 3 and kept.blobs[0, 2] == pytest.approx(400, rel=0.05)
    empty = _primed(DetectorConfig(), bg, rng).measure(_noisy(bg, rng))
    assert empty.blobs.shape == (0, 3) and not empty.detected


def test_blob_cut_by_the_border_is_rejected():
    rng = np.random.default_rng(3)
    bg = _background(rng)
    frame = _noisy(bg, rng)
    frame[100:120, 60:80] = 250
    assert not _primed(DetectorConfig(), bg, rng).measure(frame).detected
    assert _primed(DetectorConfig(reject_cut=False), bg, rng).measure(frame).detected


def test_shadow_is_not_foreground():
    rng = np.random.default_rng(4)
    bg = np.full((120, 160, 3), 160, dtype=np.uint8)
    det = _primed(DetectorConfig(detect_shadows=True, opening=3, closing=3), bg, rng)
    frame = _noisy(bg, rng)
    frame[60:80, 40:100] = (frame[60:80, 40:100] * 0.7).astype(np.uint8)  # shadow
    frame[40:70, 60:80] = (20, 20, 200)  # the body
    m = det.measure(frame)
    assert m.detected and m.u == pytest.approx(69.5, abs=1.0) and m.v == pytest.approx(54.5, abs=1.0)


def test_config_validation_and_bad_frames():
    with pytest.raises(DetectionError, match="blob"):
        DetectorConfig(blob="biggest")  # type: ignore[arg-type]
    with pytest.raises(DetectionError, match="min_area"):
        DetectorConfig(min_area=100, max_area=10)
    with pytest.raises(DetectionError, match="opening must be an integer"):
        DetectorConfig(opening=2.5)
    with pytest.raises(DetectionError, match="history must be an integer"):
        DetectorConfig.from_mapping({"history": "long"})
    assert DetectorConfig.from_mapping({"history": 200.0}).history == 200
    with pytest.raises(DetectionError, match="learning_rate"):
        DetectorConfig(learning_rate=2.0)
    with pytest.raises(DetectionError, match="uint8"):
        ForegroundCentroidDetector().measure(np.zeros((10, 10), dtype=float))  # type: ignore[arg-type]


def test_detector_settings_from_a_table():
    cfg = DetectorConfig.from_mapping({"history": 50, "blob": "largest", "detect_shadows": False})
    assert (cfg.history, cfg.blob, cfg.detect_shadows) == (50, "largest", False)
    with pytest.raises(DetectionError, match="unknown key"):
        DetectorConfig.from_mapping({"histroy": 50})
    assert DetectorConfig.from_scenario(load_scenario("paper-3cam")) == DetectorConfig()


def test_median_background_is_the_room_behind_a_moving_robot():
    rng = np.random.default_rng(5)
    bg = _background(rng)
    frames = []
    for i in range(9):
        f = _noisy(bg, rng)
        f[50:66, 10 + 15 * i:30 + 15 * i] = 20  # the robot (dark: its ghost is no shadow), moving
        frames.append(f)
    median = median_background(frames)
    assert np.abs(median.astype(int) - bg).max() <= 2
    # Primed on the median, the first frame's robot is found where it is; primed on the
    # first frame itself, it is background and comes back as a ghost when the robot moves.
    on_median = ForegroundCentroidDetector()
    on_median.prime(median)
    assert on_median.measure(frames[0]).u == pytest.approx(19.5, abs=0.5)
    on_first = ForegroundCentroidDetector()
    on_first.prime(frames[0])
    m = on_first.measure(frames[4])
    assert m.area > 1.6 * 16 * 20 and m.u < 60.0  # ghost at u = 19.5, robot at u = 79.5
    with pytest.raises(DetectionError, match="one shape"):
        median_background([frames[0], frames[0][:10]])
    with pytest.raises(DetectionError, match="at least one frame"):
        median_background([])
