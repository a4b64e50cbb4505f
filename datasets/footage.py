"""Real footage: videos and image folders through the detector, the detections and odometry
CSV files, and a recording built from them.

:func:`detect_videos` runs one :class:`~slacbench.datasets.detector.ForegroundCentroidDetector`
per camera over a video file or folder of images (:func:`open_footage`) into a
:class:`DetectionTable`, checking that the cameras are frame-synchronous and no video ends
early (:func:`check_camera_timing`, :class:`FootageWarning`);
:func:`write_detections_csv` and :func:`read_detections_csv` keep the table as CSV;
:func:`recording_from_files` joins it with an odometry log (:func:`read_odometry_csv`) and a
rig scenario into a :class:`~slacbench.core.recording.Recording`.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import relative_increments, wrap_angle
from slacbench.core.output import write_text
from slacbench.core.recording import Recording
from slacbench.datasets.detector import (
    DetectionError,
    DetectorConfig,
    ForegroundCentroidDetector,
    median_background,
)
from slacbench.datasets.render import Image
from slacbench.datasets.scenario import Scenario
from slacbench.datasets.simulator import (
    camera_rig_of,
    odometry_noise_of,
    scenario_prior,
    true_camera_params,
)

#: Image suffixes read from a folder of frames (sorted by file name).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")

#: Columns of the detections CSV, in order.
DETECTION_COLUMNS = ("camera", "frame", "time_s", "detected", "u_px", "v_px", "area_px")

#: Columns of the odometry CSV.
ODOMETRY_COLUMNS = ("time_s", "x_m", "y_m", "yaw_rad")


class FootageWarning(UserWarning):
    """Footage that is usable, with a caveat the user must hear: a video that ends early."""


#: How the background model starts on footage (see :func:`detect_videos`).
BackgroundStart = Literal["median", "first-frame", "adaptive"]

#: Frames spread over a video whose median is its background: between this and twice this.
MEDIAN_FRAMES = 25


@dataclass(frozen=True)
class Footage:
    """One camera's video file or folder of images, opened and checked.

    path: the file or folder; fps: frame rate (Hz), frame i is at ``i / fps`` s;
    declared_frames: the frame count the container declares (OpenCV's ``CAP_PROP_FRAME_COUNT``;
    a folder's image count; 0 when a container declares none); files: a folder's images,
    sorted by name (empty for a video file).
    """

    path: Path
    fps: float
    declared_frames: int
    files: tuple[Path, ...] = ()

    def frames(self) -> Iterator[Image]:
        """Decode the frames in order; a file that cannot be read raises DetectionError."""
        if self.files:
            yield from _folder_frames(self.files)
            return
        cap = _capture(self.path)
        try:
            while True:
                ok, img = cap.read()
                if not ok or img is None:
                    return
                yield np.asarray(img, dtype=np.uint8)
        finally:
            cap.release()


def _folder_frames(files: tuple[Path, ...]) -> Iterator[Image]:
    shape: tuple[int, ...] | None = None
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise DetectionError(f"{f}: not an image OpenCV can read")
        if shape is not None and img.shape != shape:
            raise DetectionError(f"{f}: size {img.shape[1]}x{img.shape[0]} differs from the "
                                 f"first image's {shape[1]}x{shape[0]}")
        shape = img.shape
        yield np.asarray(img, dtype=np.uint8)


def _capture(path: Path) -> cv2.VideoCapture:
    # FFmpeg would print its own complaint about a corrupt file beside our one-line error.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise DetectionError(f"{path}: not a video OpenCV can read (corrupt or unknown format)")
    return cap


def open_footage(source: str | Path, fps: float | None = None) -> Footage:
    """Open a video file OpenCV reads, or a folder of images (:data:`IMAGE_SUFFIXES`).

    fps defaults to the video's own rate (required for a folder, or a video that reports none).
    Unreadable input raises :class:`DetectionError` (one line).
    """
    path = Path(source)
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise DetectionError(f"fps must be positive, got {fps}")
    if path.is_dir():
        files = tuple(sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES))
        if not files:
            raise DetectionError(f"{path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        if fps is None:
            raise DetectionError(f"{path}: a folder of images needs --fps")
        return Footage(path, fps, len(files), files)
    if not path.is_file():
        raise DetectionError(f"{path}: no such video file or image folder")
    cap = _capture(path)
    try:
        rate = fps if fps is not None else float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        declared = cap.get(cv2.CAP_PROP_FRAME_COUNT)
    finally:
        cap.release()
    if not (math.isfinite(rate) and rate > 0):
        raise DetectionError(f"{path}: the video reports no frame rate; pass --fps")
    count = int(declared) if math.isfinite(declared) and declared > 0 else 0
    return Footage(path, rate, count)


def spread_frames(frames: Iterable[Image], n: int = MEDIAN_FRAMES) -> tuple[list[Image], int]:
    """Frames evenly spread over a stream of unknown length, and the stream's length.

    Keeps every stride-th frame, doubling the stride (and dropping every other kept frame)
    whenever more than 2n are kept: between n and 2n frames (all of a shorter stream), the
    first included, in one pass and bounded memory.
    """
    if n < 1:
        raise DetectionError("need at least one background frame")
    kept: list[Image] = []
    stride = 1
    count = 0
    for i, img in enumerate(frames):
        count = i + 1
        if i % stride:
            continue
        kept.append(img)
        if len(kept) > 2 * n:
            kept = kept[::2]
            stride *= 2
    return kept, count


@dataclass(frozen=True)
class DetectionTable:
    """Detections of footage, one row per (camera, frame): camera ``(M,)`` int, frame ``(M,)``
    int, time ``(M,)`` s, detected ``(M,)`` bool, pixels ``(M, 2)`` px (NaN if not detected),
    area ``(M,)`` px."""

    camera: NDArray[np.int64]
    frame: NDArray[np.int64]
    time: NDArray[np.float64]
    detected: NDArray[np.bool_]
    pixels: NDArray[np.float64]
    area: NDArray[np.int64]

    @property
    def n_cameras(self) -> int:
        return int(self.camera.max()) + 1 if self.camera.size else 0


def detect_videos(sources: Iterable[str | Path], config: DetectorConfig | None = None,
                  fps: float | None = None, background: BackgroundStart = "median",
                  allow_short: bool = False) -> DetectionTable:
    """Run the detector over each source (one per camera, in order: camera 0, 1, ...).

    background: how each camera's background model starts. ``"median"`` (default):
    :func:`~slacbench.datasets.detector.median_background` of 25-50 frames spread over the
    whole video (an extra decoding pass), then every frame is measured: right whether or not
    the robot is in the first frame, as long as it does not stand still for half the video.
    ``"first-frame"``: the first frame (no detection on it), right only when it shows the empty
    room: a robot in it leaves a ghost that pulls the centroid for tens of frames.
    ``"adaptive"``: MOG2's own start-up schedule, which learns a slow robot into the background.

    The cameras are checked against each other (:func:`check_camera_timing`): one frame rate,
    and the same frame count. A video that decodes fewer frames than its container declares
    (truncated or damaged), or a camera with fewer frames than another, is an error unless
    ``allow_short``: then its frames are used, its missing ones count as not detected, and a
    :class:`FootageWarning` gives the numbers.
    """
    if background not in ("median", "first-frame", "adaptive"):
        raise DetectionError(f"background must be median, first-frame or adaptive, not {background!r}")
    videos = [open_footage(src, fps) for src in sources]
    if not videos:
        raise DetectionError("no video given")
    rates = [v.fps for v in videos]
    for k in range(1, len(videos)):
        if not _same_rate(rates[k], rates[0]):
            raise DetectionError(f"camera {k} ({videos[k].path.name}) runs at {_fps(rates[k])} fps, "
                                 f"camera 0 ({videos[0].path.name}) at {_fps(rates[0])} fps: the "
                                 "cameras must be frame-synchronous")
    rows: list[tuple[int, int, float, bool, float, float, int]] = []
    counts: list[int] = []
    truncated: set[int] = set()
    for k, video in enumerate(videos):
        det = ForegroundCentroidDetector(config)
        skip_first = background == "first-frame"
        if background == "median":
            sample, _ = spread_frames(video.frames())
            det.prime(median_background(sample))
        n = 0
        for i, img in enumerate(video.frames()):
            n = i + 1
            if i == 0 and skip_first:
                det.prime(img)
                rows.append((k, i, i / video.fps, False, math.nan, math.nan, 0))
                continue
            m = det.measure(img)
            rows.append((k, i, i / video.fps, m.detected, m.u, m.v, m.area))
        if n == 0:
            raise DetectionError(f"{video.path}: no frame could be decoded (corrupt video?)")
        counts.append(n)
        if video.declared_frames and n < video.declared_frames:
            message = (f"camera {k} ({video.path.name}): OpenCV decoded {n} of the "
                       f"{video.declared_frames} frames the container declares (truncated or "
                       "damaged video)")
            if not allow_short:
                raise DetectionError(f"{message}; --allow-short uses the {n} frames")
            warnings.warn(message, FootageWarning, stacklevel=2)
            truncated.add(k)
    longest = int(np.argmax(counts))
    for k, n in enumerate(counts):
        if n < counts[longest] and k not in truncated:
            message = (f"camera {k} ({videos[k].path.name}) has {n} frames "
                       f"(0..{(n - 1) / videos[k].fps:.3f} s), camera {longest} "
                       f"({videos[longest].path.name}) {counts[longest]} "
                       f"(0..{(counts[longest] - 1) / videos[longest].fps:.3f} s)")
            if not allow_short:
                raise DetectionError(f"{message}: frame-synchronous cameras record the same span; "
                                     "--allow-short counts the missing frames as not detected")
            warnings.warn(message, FootageWarning, stacklevel=2)
    cols = list(zip(*rows, strict=True))
    return DetectionTable(camera=np.array(cols[0], dtype=np.int64),
                          frame=np.array(cols[1], dtype=np.int64),
                          time=np.array(cols[2], dtype=float), detected=np.array(cols[3], dtype=bool),
                          pixels=np.column_stack([cols[4], cols[5]]).astype(float),
                          area=np.array(cols[6], dtype=np.int64))


def table_areas(table: DetectionTable, n_frames: int, n_cameras: int) -> NDArray[np.float64]:
    """Blob areas ``(n_frames, n_cameras)`` px of the table's detections, frame by camera (0
    where a camera detected nothing), for the recording :func:`recording_from_files` builds."""
    area = np.zeros((n_frames, n_cameras))
    ok = table.detected
    area[table.frame[ok], table.camera[ok]] = table.area[ok]
    return area


#: Relative frame-rate difference below which two cameras run at one rate.
RATE_TOLERANCE = 1e-3


def _same_rate(a: float, b: float) -> bool:
    return abs(a - b) <= RATE_TOLERANCE * max(a, b)


def _fps(rate: float) -> str:
    """A frame rate as people write it: 5.0, 10.0, 29.970."""
    return f"{rate:.1f}" if abs(rate - round(rate, 1)) < 1e-6 else f"{rate:.3f}"


def check_camera_timing(table: DetectionTable) -> None:
    """Refuse detections whose cameras are not frame-synchronous, with a one-line error.

    Each camera's times must increase with its frame index; every camera must run at one
    frame rate (the median frame interval, within :data:`RATE_TOLERANCE`); and the cameras'
    times of one frame index must agree within half a frame interval (a camera whose clock is
    shifted, or that started late, would otherwise be matched to the wrong robot poses).
    """
    rates: dict[int, float] = {}
    for k in np.unique(table.camera):
        sel = table.camera == k
        order = np.argsort(table.frame[sel], kind="stable")
        frames, times = table.frame[sel][order], table.time[sel][order]
        if np.any(np.diff(frames) <= 0):
            raise DetectionError(f"camera {k} lists frame {int(frames[np.argmax(np.diff(frames) <= 0)])} "
                                 "twice")
        if np.any(np.diff(times) <= 0):
            bad = int(np.argmax(np.diff(times) <= 0))
            raise DetectionError(f"camera {k}'s times must increase with the frame: frame "
                                 f"{int(frames[bad + 1])} is at {times[bad + 1]:.3f} s, frame "
                                 f"{int(frames[bad])} at {times[bad]:.3f} s")
        if frames.size >= 2:
            rates[int(k)] = 1.0 / float(np.median(np.diff(times) / np.diff(frames)))
    if rates:
        first = min(rates)
        for k, r in rates.items():
            if not _same_rate(r, rates[first]):
                raise DetectionError(f"camera {k} runs at {_fps(r)} fps, camera {first} at "
                                     f"{_fps(rates[first])} fps: the cameras must be frame-synchronous")
    if len(np.unique(table.camera)) < 2:
        return
    half = 0.5 / max(rates.values()) if rates else math.inf
    order = np.lexsort((table.camera, table.frame))
    frame, time, cam = table.frame[order], table.time[order], table.camera[order]
    starts = np.flatnonzero(np.r_[True, np.diff(frame) > 0])
    lo = np.minimum.reduceat(time, starts)
    hi = np.maximum.reduceat(time, starts)
    apart = np.flatnonzero(hi - lo > half)
    if apart.size:
        s = starts[apart[0]]
        e = starts[apart[0] + 1] if apart[0] + 1 < starts.size else frame.size
        i_lo = s + int(np.argmin(time[s:e]))
        i_hi = s + int(np.argmax(time[s:e]))
        raise DetectionError(
            f"camera {cam[i_hi]}'s frame {frame[s]} is at {time[i_hi]:.3f} s, camera {cam[i_lo]}'s "
            f"at {time[i_lo]:.3f} s ({time[i_hi] - time[i_lo]:.3f} s apart, more than half a frame "
            f"interval, {half:.3f} s): the cameras must be frame-synchronous")


def write_detections_csv(path: str | Path, table: DetectionTable) -> None:
    """Write a :class:`DetectionTable` as CSV with the :data:`DETECTION_COLUMNS` header."""
    lines = [",".join(DETECTION_COLUMNS)]
    for i in range(table.camera.size):
        u, v = table.pixels[i]
        seen = bool(table.detected[i])
        lines.append(f"{table.camera[i]},{table.frame[i]},{table.time[i]:.6f},{int(seen)},"
                     f"{f'{u:.3f}' if seen else ''},{f'{v:.3f}' if seen else ''},{table.area[i]}")
    try:  # whole or not at all: a temporary beside it, renamed in
        write_text(path, "\n".join(lines) + "\n")
    except OSError as exc:
        raise DetectionError(f"cannot write {path}: {exc.strerror}") from None


def _read_csv(path: str | Path, columns: tuple[str, ...]) -> list[list[str]]:
    """The rows of a CSV file whose header is ``columns``. A byte-order mark (a spreadsheet's
    UTF-8) is dropped; a path that is no regular file (a folder, a FIFO, a device that never
    ends) is an error naming the file, refused before anything is read from it."""
    p = Path(path)
    if not p.is_file():
        what = "a folder" if p.is_dir() else "not a regular file" if p.exists() else "no such file"
        raise DetectionError(f"cannot read {p}: {what}")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DetectionError(f"cannot read {p}: {exc}") from None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines:
        raise DetectionError(f"{p}: empty file")
    header = [h.strip() for h in lines[0].split(",")]
    if tuple(header) != columns:
        raise DetectionError(f"{p}: header must be {','.join(columns)}, got {lines[0]}")
    rows = [[c.strip() for c in ln.split(",")] for ln in lines[1:]]
    for n, row in enumerate(rows, start=2):
        if len(row) != len(columns):
            raise DetectionError(f"{p}: row {n} has {len(row)} fields, expected {len(columns)}")
    return rows


def _flag(text: str) -> bool:
    """A CSV boolean: 1/0 or true/false; anything else is a ValueError, not a silent False."""
    value = {"1": True, "true": True, "0": False, "false": False}.get(text.lower())
    if value is None:
        raise ValueError(f"detected must be 0 or 1, got {text!r}")
    return value


def _count(text: str) -> int:
    """A whole number of pixels (``12`` or ``12.0``); ``1.5`` is a ValueError, not 1."""
    value = float(text)
    if not value.is_integer():
        raise ValueError(f"area_px must be a whole number of pixels, got {text!r}")
    return int(value)


def read_detections_csv(path: str | Path) -> DetectionTable:
    """Read a detections CSV (see :data:`DETECTION_COLUMNS`); malformed -> DetectionError.

    Besides the values' types, the rows must describe frame-synchronous footage
    (:func:`check_camera_timing`): no (camera, frame) row twice, each camera's times increasing
    with its frames. Whether a detected pixel lies in its camera's image is checked when a rig
    gives the image size (:func:`recording_from_files`)."""
    rows = _read_csv(path, DETECTION_COLUMNS)
    if not rows:
        raise DetectionError(f"{path}: no detections")
    try:
        cam = np.array([int(r[0]) for r in rows], dtype=np.int64)
        frame = np.array([int(r[1]) for r in rows], dtype=np.int64)
        time = np.array([float(r[2]) for r in rows])
        seen = np.array([_flag(r[3]) for r in rows])
        pix = np.array([[float(r[4]) if r[4] else math.nan, float(r[5]) if r[5] else math.nan]
                        for r in rows])
        area = np.array([_count(r[6]) if r[6] else 0 for r in rows], dtype=np.int64)
    except (ValueError, OverflowError) as exc:
        raise DetectionError(f"{path}: bad value ({exc})") from None
    stray = np.flatnonzero(~seen & np.array([bool(r[4] or r[5]) for r in rows]))
    if stray.size:
        raise DetectionError(f"{path}: row {int(stray[0]) + 2}: a row with detected 0 must leave "
                             "u_px and v_px empty (is the robot detected or not?)")
    if cam.min() < 0 or frame.min() < 0:
        raise DetectionError(f"{path}: camera and frame indices must be non-negative")
    if not np.all(np.isfinite(time)):
        raise DetectionError(f"{path}: times must be finite")
    if np.any(seen & ~np.all(np.isfinite(pix), axis=1)):
        raise DetectionError(f"{path}: a detected row needs finite u_px and v_px")
    if area.min() < 0:
        row = int(np.argmin(area)) + 2
        raise DetectionError(f"{path}: row {row}: area_px must be non-negative, got {area[row - 2]}")
    table = DetectionTable(camera=cam, frame=frame, time=time, detected=seen, pixels=pix, area=area)
    try:
        check_camera_timing(table)
    except DetectionError as exc:
        raise DetectionError(f"{path}: {exc}") from None
    return table


def read_odometry_csv(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Read an odometry CSV (see :data:`ODOMETRY_COLUMNS`): times ``(T,)`` s and the robot's
    dead-reckoned poses ``(T, 3)`` (m, m, rad) in the odometry frame."""
    rows = _read_csv(path, ODOMETRY_COLUMNS)
    try:
        a = np.array([[float(c) for c in r] for r in rows]).reshape(-1, 4)
    except ValueError as exc:
        raise DetectionError(f"{path}: bad value ({exc})") from None
    if a.shape[0] < 2:
        raise DetectionError(f"{path}: needs at least two odometry rows")
    if not np.all(np.isfinite(a)):
        raise DetectionError(f"{path}: values must be finite")
    if np.any(np.diff(a[:, 0]) <= 0):
        raise DetectionError(f"{path}: time_s must be strictly increasing")
    return a[:, 0], a[:, 1:]


def recording_from_files(
    detections: DetectionTable, odometry_times: NDArray[np.float64],
    odometry_poses: NDArray[np.float64], rig: Scenario, start: NDArray[np.float64] | None = None,
    name: str = "footage",
) -> Recording:
    """Build a recording from detections and an odometry log.

    The cameras are taken as frame-synchronous: recording frame k is video frame k of every
    camera, at the median of their times; :func:`check_camera_timing` refuses cameras at
    different frame rates or clocks, and the odometry must cover every frame time. A camera
    that ends early (:func:`detect_videos` with ``allow_short``) gets a :class:`FootageWarning`;
    its later frames count as not detected. The odometry poses are interpolated (linearly, yaw
    unwrapped) at those times and turned into increments. ``rig`` is a scenario whose
    ``[cameras]`` gives the intrinsics, pixel_sigma and the hand-measured mounts (the camera
    prior; 6-DOF mounts with their lenses give a 6-DOF recording, the scenario's rule),
    ``[robot] detected_point_height`` the height of the detected point, ``[odometry]``
    the noise estimators assume and ``[prior]`` the sigmas. start: the robot's start pose
    ``(3,)`` (m, m, rad) in the world frame (default: the odometry pose at the first frame).
    """
    n = len(rig.cameras.mounts)
    if detections.n_cameras > n:
        raise DetectionError(f"detections name {detections.n_cameras} cameras, the rig has {n}")
    check_camera_timing(detections)
    numbers = np.unique(detections.frame)
    if numbers.size == 0 or numbers[0] != 0 or numbers[-1] != numbers.size - 1:
        # Checked before anything is allocated per frame: a frame index of 10**12 is a typo.
        gap = int(np.flatnonzero(numbers != np.arange(numbers.size))[0]) if numbers.size else 0
        raise DetectionError(f"detection frames must be numbered 0..T-1: frame {gap} is missing")
    n_frames = int(numbers.size)
    times = np.full(n_frames, np.nan)
    for f in range(n_frames):
        sel = detections.frame == f
        if sel.any():
            times[f] = float(np.median(detections.time[sel]))
    if np.any(np.isnan(times)) or np.any(np.diff(times) <= 0):
        raise DetectionError("detection frames must be numbered 0..T-1 with increasing times")
    for k in np.unique(detections.camera):
        last = int(detections.frame[detections.camera == k].max())
        if last < n_frames - 1:
            warnings.warn(f"camera {k}'s last frame is {last} ({times[last]:.3f} s), the others run "
                          f"to frame {n_frames - 1} ({times[-1]:.3f} s): its later frames count as "
                          "not detected", FootageWarning, stacklevel=2)
    t_odo = np.asarray(odometry_times, dtype=float)
    poses = np.asarray(odometry_poses, dtype=float)
    if times[0] < t_odo[0] - 1e-6 or times[-1] > t_odo[-1] + 1e-6:
        raise DetectionError(f"the odometry log ({t_odo[0]:.3f}..{t_odo[-1]:.3f} s) does not cover "
                             f"the video frames ({times[0]:.3f}..{times[-1]:.3f} s): the cameras "
                             "and the odometry must share one clock")
    yaw = np.unwrap(poses[:, 2])
    at = np.column_stack([np.interp(times, t_odo, poses[:, 0]), np.interp(times, t_odo, poses[:, 1]),
                          wrap_angle(np.interp(times, t_odo, yaw))])
    increments = relative_increments(at)
    start_pose = at[0] if start is None else np.asarray(start, dtype=float)
    if start is not None:
        x, y = float(start_pose[0]), float(start_pose[1])
        if not (0.0 <= x <= rig.room.width and 0.0 <= y <= rig.room.depth):
            raise DetectionError(f"the start pose ({x:g}, {y:g}) m lies outside the rig's "
                                 f"{rig.room.width:g} x {rig.room.depth:g} m room")
    pix = np.full((n_frames, n, 2), np.nan)
    seen = np.zeros((n_frames, n), dtype=bool)
    ok = detections.detected
    pix[detections.frame[ok], detections.camera[ok]] = detections.pixels[ok]
    seen[detections.frame[ok], detections.camera[ok]] = True
    # The rig's mounts are hand-measured: the mean of the camera prior, not a ground truth.
    prior = scenario_prior(rig, start_pose, true_camera_params(rig))
    return Recording(name=name, timestamps=times, odometry=increments,
                     odometry_noise=odometry_noise_of(rig), prior=prior,
                     cameras=camera_rig_of(rig, pix, seen),
                     metadata=(("source", "footage"), ("detections", "images"), ("rig", rig.name)))
