"""Image-derived detections of a simulated run: frames rendered by
:mod:`slacbench.datasets.render`, the robot found by :mod:`slacbench.datasets.detector`.

:func:`image_detections` renders a simulated recording's true trajectory from every camera and
runs the detector on each, and :func:`with_image_detections` returns the same
:class:`~slacbench.core.recording.Recording` type with those detections in place of the ideal
ones, so every estimator runs on either unchanged. :func:`simulate_with_images` is
``simulate(scenario, seed)`` with image-derived detections.

The faults of a simulated recording are rendered as the simulator drew them
(:func:`simulated_motion`): its ``[people]`` walk through every camera's frames (the same
paths and visits as the ideal detections', from the recording's seed), a camera whose clock is
off shows the robot and the people where they were when it really took the frame, a bumped
camera renders from its moved pose after the bump, and a dropped camera frame is not measured.
MOG2 then reports every blob (:attr:`~slacbench.datasets.detector.DetectionTrack.blobs`), and
the recording keeps them where its ideal detections had a blob table (a scenario with people).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from slacbench.core.recording import Recording
from slacbench.core.resources import check_memory
from slacbench.datasets.detector import (
    DetectionError,
    DetectionTrack,
    DetectorConfig,
    Progress,
    detect_streams,
    terminal_progress,
)
from slacbench.datasets.faults import (
    fault_streams,
    person_paths,
    person_presence,
    positions_at,
    stamp_times,
)
from slacbench.datasets.render import (
    Image,
    RenderConfig,
    RenderScene,
    SceneMotion,
    canvas_pinhole,
    has_distortion,
    render_motion,
)
from slacbench.datasets.scenario import Scenario
from slacbench.datasets.simulator import (
    camera_lenses,
    image_sizes,
    is_6dof,
    pixel_covariances,
    simulate,
    tracked_pixels,
    true_camera_params,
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


def _simulated_seed(recording: Recording, scenario: Scenario, what: str) -> int:
    """The seed ``recording`` was simulated from (its metadata), checked to be a whole run of
    ``scenario``: ``what`` is redrawn from it."""
    meta = dict(recording.metadata)
    frames = scenario.robot.n_frames
    whole = (recording.n_frames == frames and meta.get("scenario") == scenario.name
             and np.array_equal(recording.timestamps, np.arange(frames) / scenario.robot.rate))
    if "seed" not in meta or not whole:
        raise DetectionError(f"rendering {what} needs the whole recording simulate({scenario.name!r}, "
                             "seed) made (its seed and frames), not a window or another recording")
    return int(meta["seed"])


def simulated_motion(recording: Recording, scenario: Scenario
                     ) -> tuple[SceneMotion, NDArray[np.bool_]]:
    """What each camera of a recording simulated from ``scenario`` saw, as the simulator drew
    it, and which camera frames never arrived ``(T, n)`` (dropped, or taken outside the
    recorded time).

    The robot (and the people) are where each camera saw them at the instant it really took
    the frame (``[clocks]`` offsets and jitter); the cameras are at their poses of
    ``GroundTruth.camera_track`` (a bump); the ``[people]`` walk the paths and visits the
    ideal detections' people walk. Clock stamps and people are redrawn with the simulator's
    own functions from their streams of the recording's seed.
    """
    truth, t = _timed_poses(recording)
    n = recording.n_cameras
    track = recording.ground_truth.camera_track if recording.ground_truth is not None else None
    lost = np.zeros((t.shape[0], n), dtype=bool)
    when = np.repeat(t[:, None], n, axis=1)
    seen = np.repeat(truth[:, None, :2], n, axis=1)
    if scenario.clocks.enabled:
        streams = fault_streams(_simulated_seed(recording, scenario, "[clocks]"))
        when, dropped, _ = stamp_times(t, scenario.clocks, n, streams["clocks"])
        seen, recorded = positions_at(truth, t, when)
        lost = dropped | ~recorded
    people = np.zeros((0, t.shape[0], n, 2))
    present = np.zeros((0, t.shape[0]), dtype=bool)
    cfg = scenario.people
    if cfg.enabled:
        rng = fault_streams(_simulated_seed(recording, scenario, "[people]"))["people"]
        # The simulator's order of draws from this stream: paths, then visits.
        paths = person_paths(cfg, scenario.room, t.shape[0], scenario.robot.rate, rng)
        present = person_presence(cfg, t.shape[0], scenario.robot.rate, rng)
        people = np.stack([positions_at(path, t, when)[0] for path in paths])
    motion = SceneMotion(robot=seen, camera_track=track, people=people, present=present,
                         person_radius=cfg.radius, person_height=cfg.height)
    return motion, lost


def robot_pixels(recording: Recording, scenario: Scenario, motion: SceneMotion
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Noise-free pixels ``(T, n, 2)`` px of the robot's detected point where each camera saw
    it (``motion``, from :func:`simulated_motion`) and whether it projects into the image
    ``(T, n)`` (furniture and people in front are not considered)."""
    n = recording.n_cameras
    track = motion.camera_track
    if track is None:
        cams = true_camera_params(scenario)
        track = np.broadcast_to(cams[None], (motion.n_frames, *cams.shape))
    pixels, in_view = tracked_pixels(motion.robot, track, scenario)
    sizes = np.array(image_sizes(scenario), dtype=float).reshape(n, 2)
    inside = np.all((pixels >= 0) & (pixels < sizes[None]), axis=-1)
    return pixels, in_view & inside


def off_robot_rate(track: DetectionTrack, pixels: NDArray[np.float64],
                   tolerance_px: float = 10.0) -> float:
    """Fraction of detected camera frames of ``track`` whose detection lies more than
    ``tolerance_px`` from the robot's noise-free pixel ``pixels`` ``(T, n, 2)`` px (NaN where
    it is not in view): the image counterpart of the simulator's
    :func:`~slacbench.datasets.simulator.false_detection_rate` (10 px is about twice the
    clean MOG2 centroid's largest offset from the robot's point, +5.3 px at 2 m)."""
    off = ~(np.linalg.norm(track.pixels - pixels, axis=-1) <= tolerance_px)
    total = int(track.detected.sum())
    return float((track.detected & off).sum() / total) if total else 0.0


def robot_imaged(track: DetectionTrack, pixels: NDArray[np.float64],
                 tolerance_px: float = 10.0) -> NDArray[np.bool_]:
    """Which camera frames ``(T, n)`` of ``track`` have a blob (its detection, without a blob
    table) within ``tolerance_px`` of the robot's noise-free pixel ``pixels`` ``(T, n, 2)`` px
    (NaN where it is not in view): the frames that imaged the robot itself, as
    :func:`off_robot_rate` tells a detection of the robot from one of anything else."""
    if track.blobs is None:
        return np.asarray(track.detected & (np.linalg.norm(track.pixels - pixels, axis=-1)
                                            <= tolerance_px))
    b = track.blobs
    near = np.linalg.norm(b.pixel - pixels[b.frame, b.camera], axis=1) <= tolerance_px
    seen = np.zeros(track.detected.shape, dtype=bool)
    seen[b.frame[near], b.camera[near]] = True
    return seen


def _frames(recording: Recording, scenario: Scenario, motion: SceneMotion,
            rng: np.random.Generator, render: RenderConfig | None, warmup_frames: int,
            ) -> tuple[Iterator[tuple[Image, ...]], Iterator[tuple[Image, ...]]]:
    if warmup_frames < 0:
        raise DetectionError("warmup_frames must be non-negative")
    _, t = _timed_poses(recording)
    if warmup_frames and t.shape[0] < 2:
        raise DetectionError("a warm-up needs a recording of at least two frames (its frame rate)")
    scene = RenderScene.from_scenario(scenario)
    cfg = render if render is not None else RenderConfig.from_scenario(scenario)
    dt = float(np.median(np.diff(t)))
    t_all = np.concatenate([t[0] - dt * np.arange(warmup_frames, 0, -1), t])
    n, w, p = recording.n_cameras, warmup_frames, motion.n_people
    # The warm-up is the empty room seen by the cameras as they stand at the first frame.
    track = motion.camera_track
    everything = SceneMotion(
        robot=np.concatenate([np.full((w, n, 2), np.nan), motion.robot]),
        camera_track=None if track is None else np.concatenate([np.repeat(track[:1], w, 0), track]),
        people=np.concatenate([np.zeros((p, w, n, 2)), motion.people], axis=1),
        present=np.concatenate([np.zeros((p, w), dtype=bool), motion.present], axis=1),
        person_radius=motion.person_radius, person_height=motion.person_height)
    stream = render_motion(scene, everything, t_all, cfg, rng)

    def take(count: int) -> Iterator[tuple[Image, ...]]:
        for _ in range(count):
            yield next(stream)

    return take(warmup_frames), take(t.shape[0])


def _check_cameras(recording: Recording, scenario: Scenario) -> None:
    if recording.n_cameras != len(scenario.cameras.mounts):
        raise DetectionError(f"recording has {recording.n_cameras} cameras, scenario "
                             f"{scenario.name!r} {len(scenario.cameras.mounts)}")


def simulated_frames(
    recording: Recording, scenario: Scenario, rng: np.random.Generator,
    render: RenderConfig | None = None, warmup_frames: int = 20,
) -> tuple[Iterator[tuple[Image, ...]], Iterator[tuple[Image, ...]]]:
    """Streams of rendered frames for a simulated recording: (warm-up, run).

    The warm-up shows the empty room for ``warmup_frames`` frames before the run (the cameras
    watched the room before the robot came in); both streams share one lighting sequence and
    one underlying generator, so consume the warm-up stream before the run. The run shows the
    recording's faults as :func:`simulated_motion` says (every camera frame is rendered; a
    dropped one is left out by the detector, see :func:`image_detections`).
    """
    check_renderable(scenario)
    _check_cameras(recording, scenario)
    motion, _ = simulated_motion(recording, scenario)
    return _frames(recording, scenario, motion, rng, render, warmup_frames)


def image_detections(
    recording: Recording, scenario: Scenario, rng: np.random.Generator,
    render: RenderConfig | None = None, detector: DetectorConfig | None = None,
    warmup_frames: int = 20, progress: Progress | bool | None = None,
) -> DetectionTrack:
    """Render the recording's true trajectory from every camera and detect the robot.

    recording: simulated from ``scenario`` (its ground-truth robot poses drive the renderer,
    its faults as :func:`simulated_motion` redraws them). render / detector default to the
    scenario's ``[render]`` / ``[detection]`` tables. Returns the image-derived detections,
    frame for frame with the recording, and every blob; a dropped camera frame has none.
    progress: a ``(frames done, total)`` callback; None (default): a line on stderr every few
    seconds once rendering has run for 2 s, when stderr is a terminal; False: quiet.
    """
    check_renderable(scenario)
    _check_cameras(recording, scenario)
    motion, lost = simulated_motion(recording, scenario)
    warm, run = _frames(recording, scenario, motion, rng, render, warmup_frames)
    config = detector if detector is not None else DetectorConfig.from_scenario(scenario)
    return detect_streams(run, recording.n_cameras, config, warmup=warm, lost=lost,
                          progress=_progress_of(progress, recording, scenario))


def _progress_of(progress: Progress | bool | None, recording: Recording,
                 scenario: Scenario) -> Progress | None:
    if progress is None or progress is True:
        return terminal_progress(f"rendering {recording.n_cameras} cameras of {scenario.name} "
                                 f"and detecting the robot (MOG2)")
    return progress or None


def with_detections(recording: Recording, track: DetectionTrack,
                    pixel_sigma: float | None = None, source: str = "images") -> Recording:
    """The recording with its camera detections replaced by ``track``.

    pixel_sigma: the pixel noise std (px) estimators should assume (default: keep the rig's).
    Where the recording has a blob table (its ideal detections' people), the track's blobs
    (if any) replace it; a recording without one gets none.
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
    blobs = track.blobs if rig.blobs is not None else None
    new_rig = replace(rig, pixel_cov=cov, detections=track.pixels, detected=track.detected,
                      blobs=blobs)
    meta = tuple((k, v) for k, v in recording.metadata if k != "detections")
    return replace(recording, cameras=new_rig, metadata=meta + (("detections", source),))


def with_image_detections(
    recording: Recording, scenario: Scenario, rng: np.random.Generator,
    render: RenderConfig | None = None, detector: DetectorConfig | None = None,
    warmup_frames: int = 20, pixel_sigma: float | None = None,
    progress: Progress | bool | None = None,
) -> Recording:
    """:func:`image_detections` put into the recording (see :func:`with_detections`;
    progress as there). Where
    the truth says which camera frames imaged the robot itself (``GroundTruth.robot_seen``,
    people in view), it says so of the images: the frames with a blob on the robot
    (:func:`robot_imaged`)."""
    track = image_detections(recording, scenario, rng, render, detector, warmup_frames,
                             progress)
    out = with_detections(recording, track, pixel_sigma)
    gt = out.ground_truth
    if gt is None or gt.robot_seen is None:
        return out
    pixels, in_view = robot_pixels(recording, scenario, simulated_motion(recording, scenario)[0])
    seen = robot_imaged(track, np.where(in_view[..., None], pixels, np.nan))
    return replace(out, ground_truth=replace(gt, robot_seen=seen))


#: Second entry of the seed sequence of the rendering stream, apart from the simulator's.
IMAGE_STREAM_KEY = 0x1A6E


def image_rng(seed: int) -> np.random.Generator:
    """The generator that renders a simulated run's frames for ``simulate(scenario, seed)``."""
    return np.random.default_rng(np.random.SeedSequence([seed, IMAGE_STREAM_KEY]))


def simulate_with_images(
    scenario: Scenario, seed: int, render: RenderConfig | None = None,
    detector: DetectorConfig | None = None, warmup_frames: int = 20,
    pixel_sigma: float | None = None, progress: Progress | bool | None = None,
) -> Recording:
    """``simulate(scenario, seed)`` with its detections taken from rendered frames.

    Deterministic in the seed: the renderer's noise comes from a stream spawned from it, apart
    from the simulator's own streams (trajectory, odometry and priors equal the ideal run's).
    progress: as :func:`image_detections`'s.
    """
    check_renderable(scenario)
    recording = simulate(scenario, seed)
    rng = image_rng(seed)
    return with_image_detections(recording, scenario, rng, render, detector, warmup_frames,
                                 pixel_sigma, progress)
