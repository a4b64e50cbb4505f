"""``slac detect``: MOG2 robot detection on footage, and recordings built from it.

- ``slac detect VIDEO... --out det.csv``: one video file (anything OpenCV reads) or folder of
  images per camera, in camera order, -> a detections CSV.
- ``--odometry odo.csv --rig rig.toml --recording DIR`` (with VIDEO... or ``--from-csv``): also
  build a recording directory any estimator runs on.
- ``--simulate SCENARIO --seed S --recording DIR``: a simulated run whose detections come from
  rendered frames (``--frames DIR`` also writes each camera's video, the empty-room warm-up
  frames first, so detecting those videos reproduces the run's detections).

A rig or scenario with 6-DOF mounts gives a 6-DOF recording; ``--silhouette`` corrects its
detections for the robot's silhouette (:class:`~slacbench.datasets.centroid_bias.SilhouetteCorrection`).

Outputs follow :mod:`slacbench.core.output`: ``--out`` replaces only an earlier detections
CSV, ``--recording`` only an earlier recording, ``--frames`` only a folder of ``cam<k>.avi``
videos; none may be an input, hold one or lie inside one (nor hold another of the outputs),
each is refused before any detection runs, and each is written whole or not at all.

Footage that is usable with a caveat (a video that ends early, accepted with
``--allow-short``) prints one ``warning: ...`` line per caveat on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slacbench.core.output import (
    FileKind,
    FolderKind,
    check_apart,
    check_file,
    check_folder,
    first_line,
    staged_folder,
)
from slacbench.core.recording import Recording, check_recording_folder, save_recording
from slacbench.datasets.centroid_bias import CentroidBiasModel, SilhouetteCorrection
from slacbench.datasets.detector import DetectionError, DetectionTrack, DetectorConfig, detect_streams
from slacbench.datasets.footage import (
    DETECTION_COLUMNS,
    FootageWarning,
    detect_videos,
    read_detections_csv,
    read_odometry_csv,
    recording_from_files,
    table_areas,
    write_detections_csv,
)
from slacbench.datasets.image_pipeline import image_rng, simulated_frames, with_detections
from slacbench.datasets.render import Image, RenderConfig
from slacbench.datasets.scenario import Scenario, load_scenario
from slacbench.datasets.simulator import image_sizes, simulate
from slacbench.eval.commands import seed_value, start_pose_value

#: A detections CSV ``--out`` may replace: one whose first line is the detections header.
DETECTIONS_CSV = FileKind("detections CSV (header " + ",".join(DETECTION_COLUMNS) + ")",
                          lambda path: first_line(path).strip() == ",".join(DETECTION_COLUMNS))
_VIDEO = re.compile(r"cam\d+\.avi")
#: A ``--frames`` folder: the ``cam<k>.avi`` videos of an earlier ``--frames``, nothing else.
FRAMES_FOLDER = FolderKind("--frames run", "cam0.avi", lambda f: (f / "cam0.avi").is_file(),
                           lambda name: _VIDEO.fullmatch(name) is not None)


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse, before any work, an output that would replace data it did not make: each output
    against its kind and against the inputs, and the outputs against each other."""
    inputs = [*args.videos, args.from_csv, args.odometry, args.rig, args.simulate]
    if args.out:
        check_file(args.out, DETECTIONS_CSV)
        check_apart(args.out, inputs)
    if args.frames:
        check_folder(args.frames, FRAMES_FOLDER)
        check_apart(args.frames, [*inputs, args.out])
    if args.recording:
        check_recording_folder(args.recording, [*inputs, args.out, args.frames])


#: Options by what they apply to, with their defaults: ``VIDEO`` files read through the
#: detector, the detector itself (videos and ``--simulate``), ``--simulate`` alone, and the
#: recording built from a detections table and an odometry CSV (videos and ``--from-csv``).
_VIDEO_OPTIONS = {"fps": None, "background": "median", "allow_short": False}
_SIMULATE_OPTIONS = {"seed": 0, "frames": None, "warmup": 20}
_FILE_RECORDING_OPTIONS = {"odometry": None, "rig": None, "start": None}


def _detector_defaults() -> dict[str, object]:
    d = DetectorConfig()
    return {"history": d.history, "var_threshold": d.var_threshold, "no_shadows": False,
            "learning_rate": d.learning_rate, "blob": d.blob, "min_area": d.min_area,
            "max_area": d.max_area, "opening": d.opening, "closing": d.closing,
            "keep_cut": False, "grayscale": False}


def check_mode_options(args: argparse.Namespace) -> None:
    """Refuse an option the chosen mode would ignore (``--fps`` with ``--from-csv``, ``--out``
    with ``--simulate``, ``--warmup`` on videos), naming it: nothing given is dropped unread."""
    unused: dict[str, object]
    if args.simulate:
        unused = {**_VIDEO_OPTIONS, **_FILE_RECORDING_OPTIONS, "out": None}
        mode = "--simulate"
    elif args.from_csv:
        unused = {**_VIDEO_OPTIONS, **_SIMULATE_OPTIONS, **_detector_defaults(), "out": None}
        mode = "--from-csv (the detections are read, not detected)"
    else:
        unused = dict(_SIMULATE_OPTIONS)
        mode = "VIDEO files"
    for name, default in unused.items():
        if getattr(args, name) != default:
            option = "--" + name.replace("_", "-")
            raise DetectionError(f"{option} does not apply to {mode}")
    if not args.recording:
        for option, given in (("--height-offset", args.height_offset != 0.0),
                              ("--silhouette", args.silhouette)):
            if given:
                raise DetectionError(f"{option} corrects the recording: give --recording DIR")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "detect", help="detect the robot in camera footage (MOG2) -> detections CSV / recording",
        description="Run MOG2 background subtraction and blob centroids on each camera's video "
                    "(one VIDEO per camera, in order; a video file or a folder of images) and "
                    "write a detections CSV; optionally build a recording from it and an "
                    "odometry CSV, or render a simulated scenario and detect on its frames.")
    p.add_argument("videos", nargs="*", metavar="VIDEO", help="video file or image folder per camera")
    p.add_argument("--out", help="detections CSV to write")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (Hz); default: the video's own (required for image folders)")
    p.add_argument("--from-csv", help="use this detections CSV instead of running on videos")
    p.add_argument("--odometry", help="odometry CSV (time_s,x_m,y_m,yaw_rad) for --recording")
    p.add_argument("--rig", help="scenario TOML (or built-in name) describing the cameras: "
                                 "intrinsics, hand-measured mounts (planar, or 6-DOF with z, "
                                 "roll/pitch/yaw and lens distortion, as in a scenario), priors, "
                                 "odometry noise")
    p.add_argument("--start", help="robot start pose X,Y,YAW_DEG in the world frame "
                                   "(default: the odometry's pose at the first frame)")
    p.add_argument("--recording", help="recording directory to write")
    p.add_argument("--simulate", metavar="SCENARIO",
                   help="render this scenario's run and detect on the rendered frames")
    p.add_argument("--seed", type=seed_value, default=0,
                   help="seed of --simulate, a non-negative integer (default 0)")
    p.add_argument("--frames", help="with --simulate: write cam<k>.avi videos (MJPG, warm-up "
                                    "frames first) into this folder")
    p.add_argument("--warmup", type=int, default=20,
                   help="with --simulate: empty-room frames shown before the run (default 20)")
    p.add_argument("--height-offset", type=float, default=0.0, metavar="M",
                   help="add M metres to every camera's height above the detected point in the "
                        "written recording (6-DOF cameras: lower the detected point by M): the "
                        "centroid bias correction (measured 0.021 m for the built-in robot and "
                        "wall cameras; see the README)")
    p.add_argument("--silhouette", action="store_true",
                   help="6-DOF cameras: move each detection from the centroid of the robot's "
                        "silhouette to its detected point's image, from the body's [robot] "
                        "radius and body_height and the hand-measured mounts (cameras that see "
                        "the robot from above), and drop a blob under 0.7 of the body's image "
                        "(furniture hides part of it; see the README)")
    p.add_argument("--background", choices=("median", "first-frame", "adaptive"), default="median",
                   help="how each video's background model starts: the per-pixel median of "
                        "25-50 frames spread over the video (default; right even when the robot "
                        "is in the first frame), the first frame (right only if it shows the "
                        "empty room), or MOG2's own start-up schedule")
    p.add_argument("--allow-short", action="store_true",
                   help="accept a video that decodes fewer frames than its container declares "
                        "(truncated) or has fewer frames than the other cameras: its missing "
                        "frames count as not detected, with a warning (default: an error)")
    g = p.add_argument_group("detector")
    d = DetectorConfig()
    g.add_argument("--history", type=int, default=d.history, help=f"MOG2 history (default {d.history})")
    g.add_argument("--var-threshold", type=float, default=d.var_threshold,
                   help=f"MOG2 varThreshold (default {d.var_threshold})")
    g.add_argument("--no-shadows", action="store_true", help="disable MOG2 shadow detection")
    g.add_argument("--learning-rate", type=float, default=d.learning_rate,
                   help="MOG2 learning rate per frame (-1 automatic, default)")
    g.add_argument("--blob", choices=("all", "largest"), default=d.blob,
                   help="centroid of all foreground pixels (paper, default) or the largest blob")
    g.add_argument("--min-area", type=int, default=d.min_area, help=f"px (default {d.min_area})")
    g.add_argument("--max-area", type=int, default=d.max_area, help=f"px (default {d.max_area})")
    g.add_argument("--opening", type=int, default=d.opening, help=f"px (default {d.opening})")
    g.add_argument("--closing", type=int, default=d.closing, help=f"px (default {d.closing})")
    g.add_argument("--keep-cut", action="store_true",
                   help="accept blobs that touch the image border")
    g.add_argument("--grayscale", action="store_true", help="model grey levels, not colour")
    p.set_defaults(func=run)


def detector_config(args: argparse.Namespace) -> DetectorConfig:
    return DetectorConfig(
        history=args.history, var_threshold=args.var_threshold, detect_shadows=not args.no_shadows,
        learning_rate=args.learning_rate, opening=args.opening, closing=args.closing,
        blob=args.blob, min_area=args.min_area, max_area=args.max_area,
        reject_cut=not args.keep_cut, grayscale=args.grayscale)


def _corrected(recording: Recording, height_offset: float, silhouette: Scenario | None,
               area: NDArray[np.float64]) -> Recording:
    """The recording with the centroid corrections asked for: the silhouette's (the body of the
    scenario's robot; blobs of ``area`` ``(T, n)`` px too small for the whole body dropped),
    then the height offset."""
    if not math.isfinite(height_offset):
        raise DetectionError("--height-offset must be finite")
    if silhouette is not None:
        if recording.camera_dim != 6:
            raise DetectionError("--silhouette corrects 6-DOF cameras; planar ones take "
                                 "--height-offset")
        robot = silhouette.robot
        recording = SilhouetteCorrection(robot.radius, robot.body_height).apply(recording, area)
    if height_offset == 0.0:
        return recording
    model = CentroidBiasModel("height", ((height_offset,),) * recording.n_cameras)
    return model.apply(recording)


def run(args: argparse.Namespace) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("always", FootageWarning)  # every frame's, not the first only
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    config = detector_config(args)
    check_mode_options(args)
    check_outputs(args)
    if args.simulate:
        return _run_simulated(args, config)
    if args.from_csv and args.videos:
        raise DetectionError("give either VIDEO files or --from-csv, not both")
    if args.from_csv:
        if not args.recording:
            raise DetectionError("--from-csv reads a detections CSV into a recording: give "
                                 "--recording DIR (with --odometry FILE and --rig SCENARIO)")
        table = read_detections_csv(args.from_csv)
    elif args.videos:
        if not args.out:
            raise DetectionError("--out FILE is required when detecting on videos")
        table = detect_videos(args.videos, config, fps=args.fps, background=args.background,
                              allow_short=args.allow_short)
        write_detections_csv(args.out, table)
        n = int(table.detected.sum())
        print(f"wrote {args.out}: {table.camera.size} frames over {table.n_cameras} camera(s), "
              f"{n} detections")
    else:
        raise DetectionError("nothing to do: give VIDEO files, --from-csv or --simulate")
    if args.recording:
        if not (args.odometry and args.rig):
            raise DetectionError("--recording needs --odometry FILE and --rig SCENARIO")
        times, poses = read_odometry_csv(args.odometry)
        rig = load_scenario(args.rig)
        name = Path(args.from_csv or args.videos[0]).stem
        rec = recording_from_files(table, times, poses, rig, start=start_pose_value(args.start), name=name)
        area = table_areas(table, rec.n_frames, rec.n_cameras)
        out = save_recording(_corrected(rec, args.height_offset, rig if args.silhouette else None,
                                        area), args.recording,
                             inputs=[args.from_csv, *args.videos, args.odometry, args.rig, args.out])
        print(f"wrote {out}: {rec.n_frames} frames, {rec.n_cameras} cameras")
    elif args.odometry or args.rig:
        raise DetectionError("--odometry and --rig only make sense with --recording DIR")
    return 0


def _run_simulated(args: argparse.Namespace, config: DetectorConfig) -> int:
    if args.videos or args.from_csv:
        raise DetectionError("--simulate renders its own frames: give no VIDEO or --from-csv")
    if not args.recording:
        raise DetectionError("--simulate needs --recording DIR")
    scenario = load_scenario(args.simulate)
    recording = simulate(scenario, args.seed)
    rng = image_rng(args.seed)
    warm, stream = simulated_frames(recording, scenario, rng, RenderConfig.from_scenario(scenario),
                                    args.warmup)
    with contextlib.ExitStack() as stack:
        folder = None
        if args.frames:  # written whole beside --frames, swapped in after the recording is saved
            folder = stack.enter_context(staged_folder(args.frames, FRAMES_FOLDER,
                                                       [args.simulate]))
        track = _detect_rendered(stream, warm, recording, scenario, config, folder, args.frames)
        out = save_recording(_corrected(with_detections(recording, track), args.height_offset,
                                        scenario if args.silhouette else None,
                                        track.area.astype(float)), args.recording,
                             inputs=[args.simulate, args.frames])
    print(f"wrote {out}: {recording.n_frames} frames, {recording.n_cameras} cameras, "
          f"{int(track.detected.sum())} image-derived detections")
    if folder is not None:
        print(f"wrote {recording.n_cameras} videos into {args.frames}: {args.warmup} warm-up "
              f"frames, then the run's {recording.n_frames} (recording frame k is video frame "
              f"{args.warmup} + k)")
    return 0


def _detect_rendered(stream: Iterator[tuple[Image, ...]], warm: Iterator[tuple[Image, ...]],
                     recording: Recording, scenario: Scenario, config: DetectorConfig,
                     folder: Path | None, shown: str | None) -> DetectionTrack:
    """Detect on the rendered frames, writing each camera's video into ``folder`` too (the
    staged ``--frames`` folder, ``shown`` in messages)."""
    writers: list = []
    if folder is not None:
        import cv2

        fourcc = cv2.VideoWriter.fourcc(*"MJPG")
        for k, size in enumerate(image_sizes(scenario)):
            writers.append(cv2.VideoWriter(str(folder / f"cam{k}.avi"), fourcc,
                                           scenario.robot.rate, size))
            if not writers[-1].isOpened():
                for w in writers:
                    w.release()
                raise DetectionError(f"cannot open a video writer for {shown}/cam{k}.avi")

    def tee(frames: Iterator[tuple[Image, ...]]) -> Iterator[tuple[Image, ...]]:
        for group in frames:
            for w, f in zip(writers, group, strict=False):
                w.write(f)
            yield group

    try:
        return detect_streams(tee(stream), recording.n_cameras, config, warmup=tee(warm))
    finally:
        for w in writers:
            w.release()
