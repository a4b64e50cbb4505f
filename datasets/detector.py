"""MOG2 robot detector: background subtraction and the blob centroid, as in the paper.

Each camera's frames go through OpenCV's adaptive Gaussian-mixture background subtractor
(``cv2.createBackgroundSubtractorMOG2``, the descendant of Stauffer-Grimson), a morphological
opening and closing, and then the centroid of either all foreground pixels (the paper's choice)
or the largest connected component. A blob smaller than ``min_area`` or larger than
``max_area`` (a lighting flicker floods the mask) gives no detection. Every frame also reports
each foreground blob on its own (the 8-connected components of the cleaned mask within those
areas and, with ``reject_cut``, not cut by the border) with its centroid and area: people in
view make blobs of their own, and an estimator that associates data chooses among them
(:attr:`DetectionTrack.blobs`, the recording's
:class:`~slacbench.core.recording.BlobDetections`).

The background model starts from an image of the empty scene (:meth:`ForegroundCentroidDetector.prime`):
a warm-up frame of the empty room, or, when every frame may show the robot,
:func:`median_background` of frames spread over the recording (the robot moves, the room does
not, so each pixel's median is the room's).

:class:`DetectionError` is the input error of the whole image front end: this module,
:mod:`slacbench.datasets.image_pipeline`, :mod:`slacbench.datasets.centroid_bias` and
:mod:`slacbench.datasets.footage`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TextIO

import cv2
import numpy as np
from numpy.typing import NDArray

from slacbench.core.config import build_section
from slacbench.core.errors import InputError
from slacbench.core.notice import SLOW_STEP_S
from slacbench.core.recording import BlobDetections
from slacbench.core.settings import setting
from slacbench.datasets.render import Image
from slacbench.datasets.scenario import Scenario, SectionSettings


class DetectionError(InputError):
    """Detector settings are invalid or the input cannot be processed."""


@dataclass(frozen=True)
class DetectorConfig(SectionSettings):
    """Background subtraction and blob settings.

    history (frames), var_threshold (squared Mahalanobis distance) and detect_shadows are
    MOG2's own parameters; learning_rate: MOG2's rate per frame (-1 = automatic: MOG2's own
    schedule, which starts fast and settles at 1/history, or 1/history at once after
    :meth:`ForegroundCentroidDetector.prime`);
    opening / closing: side (px) of the elliptical structuring elements (0 = skip); blob:
    ``"all"`` (centroid of every foreground pixel, the paper) or ``"largest"`` (largest
    8-connected component); min_area / max_area: accepted blob size (px); reject_cut: no
    detection when the blob touches the image border (the frame cuts the silhouette and pulls
    its centroid inward); grayscale: model grey levels instead of colour (a little faster,
    less discriminative).
    """

    toml_table: ClassVar[str] = "detection"
    settings_error: ClassVar[type[InputError]] = DetectionError

    # OpenCV takes the int fields as C ints: a whole float (a TOML 200.0) is the int, anything
    # else is refused here rather than a TypeError from inside OpenCV at the first frame.
    history: int = setting(200, unit="frames", low=1, doc="MOG2's history")
    var_threshold: float = setting(16.0, unit="1", low=0, low_open=True,
                                   doc="MOG2's squared Mahalanobis threshold")
    detect_shadows: bool = setting(True, doc="MOG2 marks shadows (and they are not foreground)")
    learning_rate: float = setting(-1.0, unit="1", low=-1, high=1,
                                   doc="MOG2's rate a frame: -1 automatic, else in [0, 1]")
    opening: int = setting(3, unit="px", low=0, doc="opening's structuring element (0: none)")
    closing: int = setting(7, unit="px", low=0, doc="closing's structuring element (0: none)")
    blob: str = setting("all", choices=("all", "largest"),
                        doc="centroid of all foreground, or of the largest component")
    min_area: int = setting(40, unit="px", low=1, doc="smallest blob accepted")
    max_area: int = setting(60000, unit="px", low=1, doc="largest blob accepted")
    reject_cut: bool = setting(True, doc="no detection when the blob touches the border")
    grayscale: bool = setting(False, doc="model grey levels instead of colour")

    def _check(self) -> None:
        if -1.0 < self.learning_rate < 0.0:
            raise DetectionError("learning_rate must be -1 (automatic) or in [0, 1]")
        if not self.min_area <= self.max_area:
            raise DetectionError("need 0 < min_area <= max_area (px)")

    @classmethod
    def from_mapping(cls, table: dict[str, Any]) -> DetectorConfig:
        """Settings from a TOML table; unknown keys raise :class:`DetectionError`."""
        return build_section(cls, table, "detection", DetectionError)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> DetectorConfig:
        """The scenario's ``[detection]`` table, defaults for what it leaves out."""
        return cls.from_mapping(scenario.section("detection"))


@dataclass(frozen=True)
class BlobMeasurement:
    """One frame's result: the detection's centroid (u, v) px (NaN if not detected) and blob
    area (px), and every accepted blob ``(B, 3)``: centroid u, v (px) and area (px), largest
    first."""

    detected: bool
    u: float
    v: float
    area: int
    blobs: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))


def _kernel(size: int) -> NDArray[np.uint8] | None:
    if size <= 1:
        return None
    return np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)), dtype=np.uint8)


class ForegroundCentroidDetector:
    """Stateful per-camera detector: feed frames in time order to :meth:`measure`."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config if config is not None else DetectorConfig()
        c = self.config
        self._subtractor = cv2.createBackgroundSubtractorMOG2(
            history=c.history, varThreshold=c.var_threshold, detectShadows=c.detect_shadows)
        self._open = _kernel(c.opening)
        self._close = _kernel(c.closing)
        self._rate = c.learning_rate
        self.foreground: NDArray[np.uint8] | None = None
        """The cleaned foreground mask (255 = foreground) of the last frame."""

    def prime(self, frame: Image) -> None:
        """Reset the background model to ``frame`` (an empty scene, e.g. :func:`median_background`).

        A frame that shows the robot leaves a ghost: the robot's pixels are background until
        MOG2 relearns them (about 0.1 x history frames), and the blob there pulls the centroid
        toward where the robot was.

        Afterwards an automatic learning rate is 1/history at once: the model behaves like one
        that has watched the room for a long time, instead of MOG2's fast start-up schedule,
        which absorbs a slowly moving robot within a few frames.
        """
        self._subtractor.apply(self._prepare(frame), learningRate=1.0)
        if self.config.learning_rate == -1.0:
            self._rate = 1.0 / self.config.history

    def _prepare(self, frame: Image) -> NDArray[np.uint8]:
        img = np.asarray(frame)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3)):
            raise DetectionError(f"frames must be uint8 grey or BGR images, got {img.dtype} {img.shape}")
        if self.config.grayscale and img.ndim == 3 and img.shape[2] == 3:
            return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        return img

    def update(self, frame: Image) -> None:
        """Feed a frame to the background model without measuring (e.g. an empty-room warm-up)."""
        self._subtractor.apply(self._prepare(frame), learningRate=self._rate)

    def measure(self, frame: Image) -> BlobMeasurement:
        """Update the background model with ``frame`` ``(H, W[, 3])`` uint8 and measure the
        detection and every blob."""
        c = self.config
        raw = self._subtractor.apply(self._prepare(frame), learningRate=self._rate)
        # MOG2 marks shadows 127 and foreground 255: keep only the foreground.
        _, mask = cv2.threshold(raw, 200, 255, cv2.THRESH_BINARY)
        if self._open is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._open)
        if self._close is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._close)
        fg: NDArray[np.uint8] = np.asarray(mask, dtype=np.uint8)
        self.foreground = fg
        area, centroids, accepted = self._components(fg)
        keep = np.flatnonzero(accepted)
        keep = keep[np.argsort(-area[keep], kind="stable")]
        blobs = np.column_stack([centroids[keep], area[keep]]).astype(float)
        if c.blob == "all":
            m = cv2.moments(fg, binaryImage=True)
            total = int(round(m["m00"]))
            if not c.min_area <= total <= c.max_area or (c.reject_cut and _touches_border(fg)):
                return BlobMeasurement(False, math.nan, math.nan, total, blobs)
            return BlobMeasurement(True, m["m10"] / m["m00"], m["m01"] / m["m00"], total, blobs)
        if not area.size:
            return BlobMeasurement(False, math.nan, math.nan, 0, blobs)
        best = int(np.argmax(area))
        if not accepted[best]:
            return BlobMeasurement(False, math.nan, math.nan, int(area[best]), blobs)
        return BlobMeasurement(True, float(centroids[best, 0]), float(centroids[best, 1]),
                               int(area[best]), blobs)

    def _components(self, fg: NDArray[np.uint8]
                    ) -> tuple[NDArray[np.int32], NDArray[np.float64], NDArray[np.bool_]]:
        """The 8-connected components of the mask ``(H, W)``: areas ``(C,)`` px, centroids
        ``(C, 2)`` px and which are accepted as blobs ``(C,)`` (within the areas and, with
        ``reject_cut``, not touching the border)."""
        c = self.config
        # Only the foreground's bounding box is labelled: the mask is mostly empty.
        bx, by, bw, bh = cv2.boundingRect(fg)
        if bw == 0 or bh == 0:
            return np.zeros(0, dtype=np.int32), np.zeros((0, 2)), np.zeros(0, dtype=bool)
        _, _, stats, centroids = cv2.connectedComponentsWithStats(
            np.ascontiguousarray(fg[by:by + bh, bx:bx + bw]), connectivity=8)
        area = stats[1:, cv2.CC_STAT_AREA]
        x, y = stats[1:, cv2.CC_STAT_LEFT] + bx, stats[1:, cv2.CC_STAT_TOP] + by
        cut = ((x == 0) | (y == 0) | (x + stats[1:, cv2.CC_STAT_WIDTH] == fg.shape[1])
               | (y + stats[1:, cv2.CC_STAT_HEIGHT] == fg.shape[0]))
        accepted = (c.min_area <= area) & (area <= c.max_area) & ~(c.reject_cut & cut)
        return (np.asarray(area, dtype=np.int32), np.asarray(centroids[1:] + [bx, by], dtype=float),
                np.asarray(accepted, dtype=bool))


def median_background(frames: Sequence[Image]) -> Image:
    """Per-pixel median of ``frames`` (each ``(H, W[, 3])`` uint8, same shape): the empty scene.

    The frames should be spread over a recording in which the robot moves: each pixel shows
    the room in most of them, so the median is the room's colour wherever the robot is not
    in the same place in half the frames or more (a robot parked for half the recording stays
    in the background). An odd count gives an exact median, an even one the rounded mean of the
    two middle values.
    """
    if not frames:
        raise DetectionError("a median background needs at least one frame")
    shape = np.asarray(frames[0]).shape
    for f in frames:
        img = np.asarray(f)
        if img.dtype != np.uint8 or img.shape != shape:
            raise DetectionError(f"median background frames must be uint8 of one shape {shape}, "
                                 f"got {img.dtype} {img.shape}")
    stack = np.stack([np.asarray(f) for f in frames])
    return np.asarray(np.round(np.median(stack, axis=0)), dtype=np.uint8)


def _touches_border(mask: NDArray[np.uint8]) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


@dataclass(frozen=True)
class DetectionTrack:
    """Per-frame detections of several cameras: pixels ``(T, n, 2)`` px (NaN where none),
    detected ``(T, n)`` bool, area ``(T, n)`` px; blobs: every accepted blob of every camera
    frame (sorted by frame, then camera, largest first), where the detector reported them."""

    pixels: NDArray[np.float64]
    detected: NDArray[np.bool_]
    area: NDArray[np.int64]
    blobs: BlobDetections | None = None


#: A progress callback: ``(frames done, frames total)``; total 0 when unknown.
Progress = Callable[[int, int], None]


class SlowProgressLines:
    """A :data:`Progress` that stays quiet for a step shorter than ``after`` s and otherwise
    prints ``label: done/total frames (p %), elapsed s`` on ``stream`` (default stderr) then,
    every ``every`` s and at the last frame. clock: seconds (a test passes its own)."""

    def __init__(self, label: str, stream: TextIO | None = None, after: float = SLOW_STEP_S,
                 every: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.label, self.stream, self.after, self.every, self.clock = (label, stream, after,
                                                                       every, clock)
        self.started = clock()
        self.printed: float | None = None

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        last = total > 0 and done >= total
        if self.printed is None:
            if now - self.started < self.after:
                return
        elif not last and now - self.printed < self.every:
            return
        self.printed = now
        share = f"/{total} frames ({100.0 * done / total:.0f} %)" if total > 0 else " frames"
        print(f"{self.label}: {done}{share}, {now - self.started:.0f} s",
              file=self.stream if self.stream is not None else sys.stderr, flush=True)


def terminal_progress(label: str) -> Progress | None:
    """:class:`SlowProgressLines` on stderr when it is a terminal, else None (a log, a test, a
    sweep's worker: quiet)."""
    return SlowProgressLines(label) if sys.stderr.isatty() else None


def detect_streams(
    frames: Iterable[tuple[Image, ...]], n_cameras: int, config: DetectorConfig | None = None,
    warmup: Iterable[tuple[Image, ...]] = (), lost: NDArray[np.bool_] | None = None,
    progress: Progress | None = None,
) -> DetectionTrack:
    """Run one detector per camera over a stream of frame tuples (one frame per camera).

    warmup: frame tuples of the empty scene fed to the background models before the measured
    stream; the first primes them (see :meth:`ForegroundCentroidDetector.prime`). lost:
    ``(T, n)`` camera frames that never arrived (dropped): not measured (no detection, no
    blob) and not learned by that camera's background model. progress: called after every
    measured frame tuple with the frames done and their total (known from ``lost``, else 0);
    None: quiet.
    """
    total = 0 if lost is None else lost.shape[0]
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    if lost is not None and (lost.ndim != 2 or lost.shape[1] != n_cameras):
        raise DetectionError(f"lost frames must be (T, {n_cameras}), got {lost.shape}")
    detectors = [ForegroundCentroidDetector(config) for _ in range(n_cameras)]
    for i, group in enumerate(warmup):
        for det, frame in zip(detectors, group, strict=True):
            if i == 0:
                det.prime(frame)
            else:
                det.update(frame)
    missing = BlobMeasurement(False, math.nan, math.nan, 0)
    pix: list[list[tuple[float, float]]] = []
    seen: list[list[bool]] = []
    area: list[list[int]] = []
    blobs: list[tuple[int, int, NDArray[np.float64]]] = []
    for i, group in enumerate(frames):
        if lost is not None and i >= lost.shape[0]:
            raise DetectionError(f"the stream has more frames than the {lost.shape[0]} of the "
                                 "lost-frame mask")
        results = [missing if lost is not None and lost[i, k] else det.measure(frame)
                   for k, (det, frame) in enumerate(zip(detectors, group, strict=True))]
        pix.append([(r.u, r.v) for r in results])
        seen.append([r.detected for r in results])
        area.append([r.area for r in results])
        blobs.extend((i, k, r.blobs) for k, r in enumerate(results) if r.blobs.shape[0])
        tick()
    table = np.concatenate([b for _, _, b in blobs]) if blobs else np.zeros((0, 3))
    counts = [b.shape[0] for _, _, b in blobs]
    return DetectionTrack(pixels=np.array(pix, dtype=float).reshape(-1, n_cameras, 2),
                          detected=np.array(seen, dtype=bool).reshape(-1, n_cameras),
                          area=np.array(area, dtype=np.int64).reshape(-1, n_cameras),
                          blobs=BlobDetections(
                              frame=np.repeat([f for f, _, _ in blobs], counts).astype(np.int64),
                              camera=np.repeat([k for _, k, _ in blobs], counts).astype(np.int64),
                              pixel=table[:, :2], area=table[:, 2]))
