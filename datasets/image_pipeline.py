"""Image-derived detections of a simulated run: frames rendered by
:mod:`slacbench.datasets.render`, the robot found by :mod:`slacbench.datasets.detector`.

:func:`image_detections` renders a simulated recording's true trajectory from every camera and
runs the detector on each, and :func:`with_image_detections` returns the same
:class:`~slacbench.core.recording.Recording` type with those detections in place of the ideal
ones, so every estimator runs on either unchanged. :func:`simulate_with_images` is
``simulate(scenario, seed)`` with image-derived detections.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from slacbench.core.recording import Recording
from slacbench.core.resources import check_memory
from slacbench.datasets.detector import DetectionError, DetectionTrack, DetectorConfig, detect_streams
from slacbench.datasets.render import (
    Image,
    RenderConfig,
    RenderScene,
    canvas_pinhole,
    has_distortion,
    render_frames,
)
from slacbench.datasets.scenario import Scenario
from slacbench.datasets.simulator import (
    camera_lenses,
    image_sizes,
    is_6dof,
    pixel_covariances,
    simulate,
)

#: Estimated bytes per pixel of each camera while rendering and detecting: the background
#: (3) and its float32 grain (16), the frame and its noise copies (12) and the MOG2 model
#: (5 Gaussians of 5 float32 each, 100).
RENDER_BYTES_PER_PIXEL = 131

#: Bytes per pixel of a distorting lens's canvas (:func:`~slacbench.datasets.render.lens_canvas`):
#: its background (3), grain (16), the frame drawn on it (3) and the robot mask (1); its
#: resampling table adds 4 bytes per image pixel.
CANVAS_BYTES_PER_PIXEL = 23


def render_bytes(scenario: Scenario) -> float:
    """Estimated memory (bytes) of rendering and detecting every camera of the scenario."""
    total = float(sum(w * h for w, h in image_sizes(scenario))) * RENDER_BYTES_PER_PIXEL
    lenses = camera_lenses(scenario) if is_6dof(scenario) else ()
    for lens in filter(has_distortion, lenses):
        canvas = canvas_pinhole(lens)
        total += float(canvas.width) * canvas.height * CANVAS_BYTES_PER_PIXEL
        total += 4.0 * lens.width * lens.height
    return total


def check_renderable(scenario: Scenario) -> None:
    """Raise :class:`DetectionError` when the scenario has no camera to render, and
    :class:`~slacbench.core.resources.ResourceError` when its images would exceed the memory
    limit; called before anything is simulated or rendered."""
    cams = scenario.cameras
    n = len(cams.mounts)
    if n == 0:
        raise DetectionError(f"scenario {scenario.name!r} has no cameras to render; image "
                             "detections need a scenario with cameras")
    sizes = sorted({f"{w} x {h}" for w, h in image_sizes(scenario)})
    what = f"{n} cameras of {' / '.join(sizes)} px"
    check_memory(f"rendering scenario {scenario.name!r}: {what}", render_bytes(scenario))


def _timed_poses(recording: Recording) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if recording.ground_truth is None or recording.ground_truth.robot is None:
        raise DetectionError("rendering needs a recording with the true robot trajectory")
    return np.asarray(recording.ground_truth.robot), np.asarray(recording.timestamps)


def simulated_frames(
    recording: Recording, scenario: Scenario, rng: np.random.Generator,
    render: RenderConfig | None = None, warmup_frames: int = 20,
) -> tuple[Iterator[tuple[Image, ...]], Iterator[tuple[Image, ...]]]:
    """Streams of rendered frames for a simulated recording: (warm-up, run).

    The warm-up shows the empty room for ``warmup_frames`` frames before the run (the cameras
    watched the room before the robot came in); both streams share one lighting sequence and
    one underlying generator, so consume the warm-up stream before the run.
    """
    if warmup_frames < 0:
        raise DetectionError("warmup_frames must be non-negative")
    check_renderable(scenario)
    truth, t = _timed_poses(recording)
    if warmup_frames and t.shape[0] < 2:
        raise DetectionError("a warm-up needs a recording of at least two frames (its frame rate)")
    if recording.n_cameras != len(scenario.cameras.mounts):
        raise DetectionError(f"recording has {recording.n_cameras} cameras, scenario "
                             f"{scenario.name!r} {len(scenario.cameras.mounts)}")
    scene = RenderScene.from_scenario(scenario)
    cfg = render if render is not None else RenderConfig.from_scenario(scenario)
    dt = float(np.median(np.diff(t)))
    t_all = np.concatenate([t[0] - dt * np.arange(warmup_frames, 0, -1), t])
    poses = np.concatenate([np.full((warmup_frames, 3), np.nan), truth])
    stream = render_frames(scene, poses, t_all, cfg, rng)

    def take(n: int) -> Iterator[tuple[Image, ...]]:
        for _ in range(n):
            yield next(stream)

    return take(warmup_frames), take(truth.shape[0])


def image_detections(
    recording: Recording, scenario: Scenario, rng: np.random.Generator,
    render: RenderConfig | None = None, detector: DetectorConfig | None = None,
    warmup_frames: int = 20,
) -> DetectionTrack:
    """Render the recording's true trajectory from every camera and detect the robot.

    recording: simulated from ``scenario`` (its ground-truth robot poses drive the renderer).
    render / detector default to the scenario's ``[render]`` / ``[detection]`` tables.
    Returns the image-derived detections, frame for frame with the recording.
    """
    warm, run = simulated_frames(recording, scenario, rng, render, warmup_frames)
    config = detector if detector is not None else DetectorConfig.from_scenario(scenario)
    return detect_streams(run, recording.n_cameras, config, warmup=warm)


def with_detections(recording: Recording, track: DetectionTrack,
                    pixel_sigma: float | None = None, source: str = "images") -> Recording:
    """The recording with its camera detections replaced by ``track``.

    pixel_sigma: the pixel noise std (px) estimators should assume (default: keep the rig's).
    """
    if recording.cameras is None:
        raise DetectionError("the recording has no cameras")
    rig = recording.cameras
    if track.pixels.shape != (recording.n_frames, rig.n, 2):
        raise DetectionError(f"detections {track.pixels.shape} do not match the recording "
                             f"({recording.n_frames} frames, {rig.n} cameras)")
    cov = rig.pixel_cov if pixel_sigma is None else pixel_covariances(pixel_sigma, rig.n)
    # The same cameras (planar or 6-DOF, with their lenses and point height); the blobs of
    # the replaced detections do not belong to the new ones.
    new_rig = replace(rig, pixel_cov=cov, detections=track.pixels, detected=track.detected,
                      blobs=None)
    meta = tuple((k, v) for k, v in recording.metadata if k != "detections")
    return replace(recording, cameras=new_rig, metadata=meta + (("detections", source),))


def with_image_detections(
    recording: Recording, scenario: Scenario, rng: np.random.Generator,
    render: RenderConfig | None = None, detector: DetectorConfig | None = None,
    warmup_frames: int = 20, pixel_sigma: float | None = None,
) -> Recording:
    """:func:`image_detections` put into the recording (see :func:`with_detections`)."""
    track = image_detections(recording, scenario, rng, render, detector, warmup_frames)
    return with_detections(recording, track, pixel_sigma)


#: Second entry of the seed sequence of the rendering stream, apart from the simulator's.
IMAGE_STREAM_KEY = 0x1A6E


def image_rng(seed: int) -> np.random.Generator:
    """The generator that renders a simulated run's frames for ``simulate(scenario, seed)``."""
    return np.random.default_rng(np.random.SeedSequence([seed, IMAGE_STREAM_KEY]))


def simulate_with_images(
    scenario: Scenario, seed: int, render: RenderConfig | None = None,
    detector: DetectorConfig | None = None, warmup_frames: int = 20,
    pixel_sigma: float | None = None,
) -> Recording:
    """``simulate(scenario, seed)`` with its detections taken from rendered frames.

    Deterministic in the seed: the renderer's noise comes from a stream spawned from it, apart
    from the simulator's own streams (trajectory, odometry and priors equal the ideal run's).
    """
    check_renderable(scenario)
    recording = simulate(scenario, seed)
    rng = image_rng(seed)
    return with_image_detections(recording, scenario, rng, render, detector, warmup_frames,
                                 pixel_sigma)
