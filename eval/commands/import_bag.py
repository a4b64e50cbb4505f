"""``slac import-bag BAG --out DIR``: a ROS 2 bag directory or ROS 1 ``.bag`` file -> a recording.

Odometry from a ``nav_msgs/msg/Odometry`` topic (or ``odom -> base_link`` on ``/tf``), one camera
per ``--image`` topic (MOG2 detection) or ``--detections`` topic, intrinsics from CameraInfo,
camera mounts from ``/tf_static`` or the rig file; see :mod:`slacbench.datasets.rosbag_import`.
"""

from __future__ import annotations

import argparse

from slacbench.core.recording import check_recording_folder, save_recording
from slacbench.datasets.rosbag_import import BagTopics, import_bag
from slacbench.datasets.scenario import load_scenario
from slacbench.eval.commands import start_pose_value


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "import-bag", help="build a recording from a ROS 2 / ROS 1 bag (odometry, cameras, TF)",
        description="Read odometry, camera images (through MOG2) or detections, camera info and "
                    "static transforms from a ROS bag and write a recording directory any "
                    "estimator runs on. Header stamps are the clock; odometry is interpolated "
                    "at the camera frame times and the largest time mismatch is reported.")
    p.add_argument("bag", metavar="BAG", help="ROS 2 bag directory or ROS 1 .bag file")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="recording directory to write: new, empty, or an earlier recording "
                        "(replaced whole)")
    p.add_argument("--odom", metavar="TOPIC",
                   help="nav_msgs/msg/Odometry topic, or a tf2_msgs/msg/TFMessage topic such as /tf "
                        "(default: the bag's one Odometry topic, else /tf)")
    p.add_argument("--odom-frame", default="odom", help="parent frame of TF odometry (default odom)")
    p.add_argument("--base-frame", default="base_link",
                   help="child frame of TF odometry (default base_link)")
    p.add_argument("--world-frame", default="map",
                   help="frame of the camera mounts in /tf_static (default map)")
    p.add_argument("--image", nargs="+", default=[], metavar="TOPIC",
                   help="one sensor_msgs Image or CompressedImage topic per camera, in camera order")
    p.add_argument("--detections", nargs="+", default=[], metavar="TOPIC",
                   help="one vision_msgs/msg/Detection2DArray or geometry_msgs/msg/PointStamped (px) "
                        "topic per camera, in camera order")
    p.add_argument("--camera-info", nargs="+", default=[], metavar="TOPIC",
                   help="one sensor_msgs/msg/CameraInfo topic per camera (default: the camera_info "
                        "topic beside each camera topic)")
    p.add_argument("--rectified", action="store_true",
                   help="the camera topics are rectified: intrinsics from P, distortion ignored")
    p.add_argument("--rig", metavar="TOML",
                   help="scenario TOML (or built-in name): intrinsics and mounts the bag lacks, "
                        "pixel sigma, detected point height, odometry noise, prior sigmas, "
                        "[detection] settings")
    p.add_argument("--sync-tolerance", type=float, default=None, metavar="S",
                   help="camera stamps this close (s) form one frame (default: half the shortest "
                        "median camera period)")
    p.add_argument("--start", help="robot start pose X,Y,YAW_DEG in the world frame "
                                   "(default: the odometry's pose at the first frame)")
    p.add_argument("--no-prime", action="store_true",
                   help="do not reset each camera's background model to its first image")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    inputs = (args.bag, args.rig)
    check_recording_folder(args.out, inputs)  # refused before reading the bag, not after
    topics = BagTopics(odometry=args.odom, images=tuple(args.image), detections=tuple(args.detections),
                       camera_info=tuple(args.camera_info), odom_frame=args.odom_frame,
                       base_frame=args.base_frame, world_frame=args.world_frame,
                       rectified=args.rectified, sync_tolerance=args.sync_tolerance)
    rig = load_scenario(args.rig) if args.rig else None
    result = import_bag(args.bag, topics, rig, start=start_pose_value(args.start), prime=not args.no_prime)
    rec = result.recording
    assert rec.cameras is not None
    out = save_recording(rec, args.out, inputs=inputs)
    dropped = (f" ({result.dropped_frames} camera frames outside the odometry dropped)"
               if result.dropped_frames else "")
    print(f"wrote {out}: {rec.n_frames} frames{dropped}, {rec.n_cameras} cameras, "
          f"{int(rec.cameras.detected.sum())} detections")
    print(f"odometry: {result.odometry_topic}")
    for k, topic in enumerate(result.camera_topics):
        print(f"camera {k}: {topic}; intrinsics from {result.intrinsics_sources[k]}, "
              f"mount from {result.mount_sources[k]}")
    print(f"largest time mismatch: camera stamp to frame {1e3 * result.camera_sync_max:.3f} ms, "
          f"frame to nearest odometry stamp {1e3 * result.odometry_gap_max:.3f} ms")
    return 0
