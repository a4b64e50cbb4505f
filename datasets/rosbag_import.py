"""ROS bags (ROS 2 directories, ROS 1 ``.bag`` files) into a :class:`~slacbench.core.recording.Recording`.

Read with ``rosbags`` (pure Python, no ROS install):

- **odometry**: ``nav_msgs/msg/Odometry`` on one topic, or the ``odom -> base_link`` transform on
  ``/tf`` (``tf2_msgs/msg/TFMessage``); header stamps, planar pose (x, y, yaw about z).
- **cameras**, one topic per camera in camera order, either images
  (``sensor_msgs/msg/Image`` or ``sensor_msgs/msg/CompressedImage``) through the MOG2 front end
  that ``slac detect`` uses (the first image of each camera primes its background model), or
  detections: ``vision_msgs/msg/Detection2DArray`` (the highest-scoring box's centre; an empty
  array is a frame without the robot) or ``geometry_msgs/msg/PointStamped`` (x, y in px; every
  message is a detection, a NaN coordinate none).
- **intrinsics** from ``sensor_msgs/msg/CameraInfo`` (default: the ``camera_info`` topic beside
  the camera's topic): K, or P for rectified topics. The planar model has no lens distortion and
  one focal length, so a non-zero D on an unrectified topic, or fx and fy more than
  :data:`MAX_FOCAL_ASPECT` apart, is an error.
- **camera mounts** from ``/tf_static``: the static transform from the world frame (``map``) to
  the frame the camera's messages name, an optical frame (z forward, y down) or a body frame
  (x forward, z up), which must look horizontally. A camera without one takes its mount from the
  rig file (a scenario TOML, as for ``slac detect --rig``), as does a camera without camera info
  its intrinsics. A static ``map -> odom`` transform places the odometry in the world frame;
  without one the two frames are taken as one.

Header stamps are the clock. Camera messages whose stamps lie within the sync tolerance (half
the shortest median camera period, by default) form one recording frame at the median of their
stamps; frames outside the odometry's time span are dropped; the odometry poses are
interpolated at the frame times and turned into increments (as for an odometry CSV). The
largest camera-to-frame and frame-to-odometry time mismatches are returned and kept in the
recording's metadata (``camera_sync_max_s``, ``odometry_gap_max_s``).
"""

from __future__ import annotations

import math
import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from slacbench.core.errors import InputError
from slacbench.core.models import CameraIntrinsics, se2_compose
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.datasets.detector import DetectorConfig, ForegroundCentroidDetector
from slacbench.datasets.footage import DetectionTable, recording_from_files
from slacbench.datasets.scenario import (
    MAX_IMAGE_SIDE,
    CameraMount,
    Scenario,
    SectionSettings,
    check_pinhole,
)

ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DETECTION_ARRAY = "vision_msgs/msg/Detection2DArray"
POINT = "geometry_msgs/msg/PointStamped"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
DETECTION_TYPES = (DETECTION_ARRAY, POINT)

#: The topic of the static transforms (camera mounts, ``map -> odom``).
TF_STATIC_TOPIC = "/tf_static"

#: Largest relative difference of fx and fy accepted; their mean is the model's one focal length.
MAX_FOCAL_ASPECT = 0.005

#: Largest tilt (deg) of a camera's optical axis or image rows from the horizontal: the planar
#: model has horizontal cameras only.
MAX_CAMERA_TILT_DEG = 2.0

#: vision_msgs 4.x (ROS 2 Humble and later) definitions, for ROS 2 bags that do not embed theirs:
#: the package is not in the stock typestores.
VISION_MSGS_DEFINITIONS: dict[str, str] = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose":
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/Detection2D":
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}


class BagError(InputError):
    """A bag cannot be read, or lacks or mistypes what the import needs."""


@dataclass(frozen=True)
class BagTopics(SectionSettings):
    """What to read from a bag.

    odometry: an Odometry or TFMessage topic (None: the bag's one Odometry topic, else ``/tf``);
    images / detections: one topic per camera, in camera order (exactly one of the two);
    camera_info: one CameraInfo topic per camera (empty: the ``camera_info`` topic beside each
    camera topic, where it exists); odom_frame / base_frame: the transform read from a TF
    odometry topic (an Odometry topic names its own frame); world_frame: the frame of the camera
    mounts in ``/tf_static``; rectified: the camera topics are rectified, so intrinsics come
    from P and D is ignored;
    sync_tolerance: camera stamps (s) this close form one frame (None: half the shortest median
    camera period).
    """

    settings_error: ClassVar[type[InputError]] = BagError

    odometry: str | None = setting(None, doc="Odometry or TFMessage topic (none: found)")
    images: tuple[str, ...] = setting((), doc="image topics, one per camera")
    detections: tuple[str, ...] = setting((), doc="detection topics, one per camera")
    camera_info: tuple[str, ...] = setting((), doc="CameraInfo topics (none: beside each camera)")
    odom_frame: str = setting("odom", doc="parent frame of a TF odometry")
    base_frame: str = setting("base_link", doc="child frame of a TF odometry")
    world_frame: str = setting("map", doc="frame of the camera mounts in /tf_static")
    rectified: bool = setting(False, doc="intrinsics from P, D ignored")
    sync_tolerance: float | None = setting(None, unit="s", low=0,
                                           doc="camera stamps this close form one frame")

    def _check(self) -> None:
        if bool(self.images) == bool(self.detections):
            raise BagError("give the cameras' topics as images or as detections (one topic per camera)")
        if self.camera_info and len(self.camera_info) != len(self.cameras):
            raise BagError(f"{len(self.camera_info)} camera info topics for {len(self.cameras)} cameras")
        if len(set(self.cameras)) != len(self.cameras):
            raise BagError("a camera topic is named twice")
        for name in ("odom_frame", "base_frame", "world_frame"):
            if not _frame_name(getattr(self, name)):
                raise BagError(f"{name} must be a frame name")

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera topics, in camera order."""
        return self.images or self.detections


@dataclass(frozen=True)
class BagImport:
    """An imported bag: the recording and where each part came from.

    odometry_topic: the topic read; camera_topics: one per camera; mount_sources /
    intrinsics_sources: per camera, the topic (``/tf_static`` or a CameraInfo topic) or
    ``"rig"``; camera_sync_max: the largest |camera stamp - frame time| (s);
    odometry_gap_max: the largest distance from a frame time to the nearest odometry stamp (s);
    dropped_frames: camera frames outside the odometry's time span.
    """

    recording: Recording
    odometry_topic: str
    camera_topics: tuple[str, ...]
    mount_sources: tuple[str, ...]
    intrinsics_sources: tuple[str, ...]
    camera_sync_max: float
    odometry_gap_max: float
    dropped_frames: int

    def __post_init__(self) -> None:
        n = self.recording.n_cameras
        if not (len(self.camera_topics) == len(self.mount_sources) == len(self.intrinsics_sources) == n):
            raise BagError("one topic, mount source and intrinsics source per camera")
        if not (self.camera_sync_max >= 0 and self.odometry_gap_max >= 0 and self.dropped_frames >= 0):
            raise BagError("time mismatches and dropped frames are non-negative")


# ----------------------------------------------------------------------------------------------
# Rigid transforms
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Transform:
    """A 3-D rigid transform: rotation ``(3, 3)`` and translation ``(3,)`` m (parent <- child)."""

    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=float).reshape(3, 3)
        t = np.array(self.translation, dtype=float).reshape(3)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise BagError("a transform is not finite")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @classmethod
    def from_msg(cls, msg: Any, where: str) -> Transform:
        """From a ``geometry_msgs/msg/Transform`` (translation, unit quaternion rotation)."""
        q = msg.rotation
        return cls(_quaternion_matrix(q.x, q.y, q.z, q.w, where),
                   np.array([msg.translation.x, msg.translation.y, msg.translation.z]))

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.eye(3), np.zeros(3))

    def compose(self, other: Transform) -> Transform:
        """``self * other``: first ``other``, then ``self``."""
        return Transform(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)

    def inverse(self) -> Transform:
        return Transform(self.rotation.T, -self.rotation.T @ self.translation)

    def planar(self) -> NDArray[np.float64]:
        """``(3,)`` x, y (m) and yaw (rad) about z."""
        r = self.rotation
        return np.array([self.translation[0], self.translation[1], math.atan2(r[1, 0], r[0, 0])])


def _quaternion_matrix(x: float, y: float, z: float, w: float, where: str) -> NDArray[np.float64]:
    q = np.array([x, y, z, w], dtype=float)
    norm = float(np.linalg.norm(q))
    if not (math.isfinite(norm) and abs(norm - 1.0) < 1e-3):
        raise BagError(f"{where}: rotation is not a unit quaternion ({x}, {y}, {z}, {w})")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _frame_name(name: str) -> str:
    """TF frame ids without ROS 1's leading slash."""
    return str(name).strip().lstrip("/")


@dataclass(frozen=True)
class StaticTree:
    """The static transforms of a bag: child frame -> (parent frame, parent <- child)."""

    parents: dict[str, tuple[str, Transform]] = field(default_factory=dict)

    def _to_root(self, frame: str) -> tuple[str, Transform]:
        pose = Transform.identity()
        seen = {frame}
        while frame in self.parents:
            frame, step = self.parents[frame]
            if frame in seen:
                raise BagError(f"{TF_STATIC_TOPIC}: the transforms form a loop through {frame!r}")
            seen.add(frame)
            pose = step.compose(pose)
        return frame, pose

    def lookup(self, target: str, source: str) -> Transform | None:
        """target <- source, or None when the two frames are not connected."""
        root_t, t_root = self._to_root(target)
        root_s, s_root = self._to_root(source)
        if root_t != root_s:
            return None
        return t_root.inverse().compose(s_root)


def camera_pose(world_from_camera: Transform, where: str) -> tuple[float, float, float, float]:
    """The planar camera ``(x m, y m, yaw rad, height above the floor m)`` of a camera frame.

    An optical frame (z forward, x right, y down, as images are stamped in ROS) or a body frame
    (x forward, z up, REP 103); the forward axis and the image rows must be horizontal within
    :data:`MAX_CAMERA_TILT_DEG`.
    """
    r = world_from_camera.rotation
    level = math.cos(math.radians(MAX_CAMERA_TILT_DEG))
    if -r[2, 1] >= level:        # optical: the image's y axis points down
        forward = r[:, 2]
    elif r[2, 2] >= level:       # body: z up
        forward = r[:, 0]
    else:
        raise BagError(f"{where}: the camera is tilted or rolled by more than {MAX_CAMERA_TILT_DEG} deg "
                       "(the planar camera model needs horizontal cameras)")
    if abs(forward[2]) > math.sin(math.radians(MAX_CAMERA_TILT_DEG)):
        raise BagError(f"{where}: the camera looks {math.degrees(math.asin(abs(forward[2]))):.1f} deg "
                       "off the horizontal (the planar camera model needs horizontal cameras)")
    t = world_from_camera.translation
    return float(t[0]), float(t[1]), math.atan2(forward[1], forward[0]), float(t[2])


# ----------------------------------------------------------------------------------------------
# Messages
# ----------------------------------------------------------------------------------------------


def _stamp(msg: Any) -> float:
    """Header stamp (s)."""
    s = msg.header.stamp
    return float(s.sec) + 1e-9 * float(s.nanosec)


def _yaw(q: Any) -> float:
    """Rotation about z (rad) of a quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def decode_image(msg: Any, msgtype: str, topic: str) -> NDArray[np.uint8]:
    """A ``sensor_msgs`` Image or CompressedImage as a BGR or grey ``(H, W[, 3])`` uint8 array."""
    if msgtype == COMPRESSED_IMAGE:
        if "compresseddepth" in str(msg.format).lower():
            raise BagError(f"{topic}: compressedDepth images are not camera frames")
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise BagError(f"{topic}: an image ({msg.format!r}) OpenCV cannot decode")
        return np.asarray(img, dtype=np.uint8)
    channels = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}
    enc = str(msg.encoding).lower()
    if enc not in channels:
        raise BagError(f"{topic}: image encoding {msg.encoding!r} not supported "
                       f"({', '.join(channels)})")
    h, w, c, step = int(msg.height), int(msg.width), channels[enc], int(msg.step)
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < w * c or data.size < step * h:
        raise BagError(f"{topic}: image data ({data.size} bytes) does not hold {w}x{h} {enc}")
    rows = data[: step * h].reshape(h, step)[:, : w * c]
    img = rows.reshape(h, w, c) if c > 1 else rows.reshape(h, w)
    if enc in ("rgb8", "rgba8"):
        img = img[:, :, 2::-1]
    elif enc == "bgra8":
        img = img[:, :, :3]
    return np.ascontiguousarray(img, dtype=np.uint8)


def _field(msg: Any, name: str) -> Any:
    """A CameraInfo field by its ROS 2 (lower-case) or ROS 1 (upper-case) name."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def intrinsics_from_camera_info(msg: Any, topic: str, rectified: bool) -> CameraIntrinsics:
    """The planar model's intrinsics from a CameraInfo: K (or P's left 3x3 when rectified)."""
    size = (int(msg.width), int(msg.height))
    if rectified:
        p = np.asarray(_field(msg, "p"), dtype=float)
        if p.size != 12:
            raise BagError(f"{topic}: P must have 12 entries, has {p.size}")
        a = p.reshape(3, 4)[:, :3]
    else:
        k = np.asarray(_field(msg, "k"), dtype=float)
        if k.size != 9:
            raise BagError(f"{topic}: K must have 9 entries, has {k.size}")
        a = k.reshape(3, 3)
        d = np.asarray(_field(msg, "d"), dtype=float)
        if np.any(d != 0.0):
            raise BagError(f"{topic}: non-zero distortion D = {np.round(d, 6).tolist()}; the planar "
                           "camera model has none: use a rectified topic (image_rect) with --rectified")
    if not np.all(np.isfinite(a)) or a[0, 0] <= 0 or a[1, 1] <= 0:
        raise BagError(f"{topic}: the camera matrix is not calibrated (fx, fy must be positive)")
    if a[1, 0] != 0 or a[2, 0] != 0 or a[2, 1] != 0 or a[2, 2] != 1:
        raise BagError(f"{topic}: the camera matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    fx, fy = float(a[0, 0]), float(a[1, 1])
    if abs(fx - fy) > MAX_FOCAL_ASPECT * max(fx, fy):
        raise BagError(f"{topic}: fx = {fx:g} and fy = {fy:g} px differ; the planar camera model has "
                       "one focal length")
    if size[0] <= 0 or size[1] <= 0:
        raise BagError(f"{topic}: the image size {size[0]}x{size[1]} is not set")
    if max(size) > MAX_IMAGE_SIDE:
        raise BagError(f"{topic}: the image size {size[0]}x{size[1]} is no camera's (a side "
                       f"above {MAX_IMAGE_SIDE} px)")
    check_pinhole(f"{topic}:", fx, fy, float(a[0, 2]), float(a[1, 2]), float(a[0, 1]), *size,
                  error=BagError)
    return CameraIntrinsics(f=0.5 * (fx + fy), skew=float(a[0, 1]), cx=float(a[0, 2]), cy=float(a[1, 2]),
                            width=size[0], height=size[1])


def detection_from_msg(msg: Any, msgtype: str) -> tuple[bool, float, float, int]:
    """(detected, u px, v px, area px) of a Detection2DArray or PointStamped message.

    A Detection2DArray gives its highest-scoring box's centre (its first box among equals) and
    the box's area; an empty array is no detection. A PointStamped is a detection at (x, y)
    unless either is NaN.
    """
    if msgtype == POINT:
        u, v = float(msg.point.x), float(msg.point.y)
        if not (math.isfinite(u) and math.isfinite(v)):
            return False, math.nan, math.nan, 0
        return True, u, v, 0
    boxes = list(msg.detections)
    if not boxes:
        return False, math.nan, math.nan, 0

    def score(det: Any) -> float:
        # vision_msgs 4.x nests the score in a hypothesis; ROS 1's 1.x has it on the result.
        scores = [float(r.hypothesis.score if hasattr(r, "hypothesis") else r.score) for r in det.results]
        return max(scores, default=0.0)

    best = max(boxes, key=score)
    centre = best.bbox.center
    point = centre.position if hasattr(centre, "position") else centre
    area = int(round(float(best.bbox.size_x) * float(best.bbox.size_y)))
    u, v = float(point.x), float(point.y)
    if not (math.isfinite(u) and math.isfinite(v)):
        return False, math.nan, math.nan, 0
    return True, u, v, area


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------


def _read_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    # What a truncated or corrupt file raises from inside the readers and deserializers.
    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError, sqlite3.DatabaseError,
            struct.error, EOFError, IndexError, KeyError, UnicodeDecodeError, ValueError, AssertionError,
            OSError)


def default_typestore() -> Any:
    """ROS 2 Humble's message types plus vision_msgs', for bags that embed no definitions."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in VISION_MSGS_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@dataclass
class _CameraStream:
    """Per-camera accumulation while the bag is read (mutable, private to one import)."""

    topic: str
    msgtype: str
    detector: ForegroundCentroidDetector | None
    prime: bool
    frame_id: str = ""
    shape: tuple[int, ...] | None = None
    times: list[float] = field(default_factory=list)
    rows: list[tuple[bool, float, float, int]] = field(default_factory=list)

    def add(self, msg: Any) -> None:
        t = _stamp(msg)
        if self.times and t <= self.times[-1]:
            raise BagError(f"{self.topic}: header stamps are not strictly increasing "
                           f"({t:.9f} s after {self.times[-1]:.9f} s)")
        if not self.frame_id:
            self.frame_id = _frame_name(msg.header.frame_id)
        if self.detector is None:
            self.rows.append(detection_from_msg(msg, self.msgtype))
        else:
            img = decode_image(msg, self.msgtype, self.topic)
            if self.shape is not None and img.shape[:2] != self.shape:
                raise BagError(f"{self.topic}: image size changes from {self.shape[1]}x{self.shape[0]} "
                               f"to {img.shape[1]}x{img.shape[0]}")
            self.shape = img.shape[:2]
            if not self.times and self.prime:
                self.detector.prime(img)
                self.rows.append((False, math.nan, math.nan, 0))
            else:
                m = self.detector.measure(img)
                self.rows.append((m.detected, m.u, m.v, m.area))
        self.times.append(t)


def _sibling_camera_info(topic: str) -> str:
    """ROS's convention: ``/ns/image_raw[/compressed]`` has its CameraInfo on ``/ns/camera_info``."""
    parts = topic.rstrip("/").split("/")
    if parts[-1] in ("compressed", "theora", "compressedDepth") and len(parts) > 2:
        parts = parts[:-1]
    return "/".join([*parts[:-1], "camera_info"])


def _check_type(topics: dict[str, Any], topic: str, allowed: tuple[str, ...], what: str, bag: Path) -> str:
    if topic not in topics:
        raise BagError(f"{topic}: no such topic in {bag} (topics: {', '.join(sorted(topics)) or 'none'})")
    msgtype = topics[topic].msgtype
    if msgtype not in allowed:
        raise BagError(f"{topic}: {what} needs {' or '.join(allowed)}, the topic has {msgtype}")
    return str(msgtype)


def _choose_odometry(topics: dict[str, Any], requested: str | None, bag: Path) -> str:
    if requested is not None:
        _check_type(topics, requested, (ODOMETRY, TF), "odometry", bag)
        return requested
    odom = sorted(t for t, info in topics.items() if info.msgtype == ODOMETRY)
    if len(odom) > 1:
        raise BagError(f"{bag}: several odometry topics ({', '.join(odom)}): choose one with --odom")
    if odom:
        return odom[0]
    if "/tf" in topics and topics["/tf"].msgtype == TF:
        return "/tf"
    raise BagError(f"{bag}: no odometry: no {ODOMETRY} topic and no /tf")


def _frames(times: list[list[float]], tolerance: float | None) -> tuple[list[list[int]], float]:
    """Group camera stamps into frames: per camera, each message's frame index; and the tolerance.

    Greedy in time order: a stamp joins the open frame while it is within the tolerance of the
    frame's first stamp and its camera is not yet in it.
    """
    if tolerance is None:
        periods = [float(np.median(np.diff(t))) for t in times if len(t) >= 2]
        tolerance = 0.5 * min(periods) if periods else 0.0
    events = sorted((t, k, i) for k, ts in enumerate(times) for i, t in enumerate(ts))
    index: list[list[int]] = [[0] * len(ts) for ts in times]
    frame, start = -1, -math.inf
    members: set[int] = set()
    for t, k, i in events:
        if t - start > tolerance or k in members:
            frame, start, members = frame + 1, t, set()
        members.add(k)
        index[k][i] = frame
    return index, tolerance


def is_bag(path: str | Path) -> bool:
    """True for what :func:`import_bag` reads: a ROS 2 bag directory (with ``metadata.yaml``)
    or a ROS 1 ``.bag`` / an ``.mcap`` file."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or (
        p.is_file() and p.suffix in (".bag", ".mcap"))


def discover_topics(bag: str | Path) -> BagTopics:
    """The cameras of a bag as :func:`import_bag` reads them without being told: every image
    topic (sorted by name: camera k is the k-th), or, in a bag without images, every detection
    topic; odometry as :class:`BagTopics` finds it. A bag with neither is a :class:`BagError`."""
    from rosbags.highlevel import AnyReader

    path = Path(bag)
    errors = _read_errors()
    try:
        with AnyReader([path], default_typestore=default_typestore()) as reader:
            kinds = {name: info.msgtype for name, info in reader.topics.items()}
    except errors as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BagError(f"{path}: cannot read the bag ({text})") from None
    images = tuple(sorted(t for t, k in kinds.items() if k in IMAGE_TYPES))
    if images:
        return BagTopics(images=images)
    detections = tuple(sorted(t for t, k in kinds.items() if k in DETECTION_TYPES))
    if detections:
        return BagTopics(detections=detections)
    raise BagError(f"{path}: no image or detection topic to take the cameras from "
                   f"(topics: {', '.join(sorted(kinds)) or 'none'})")


def import_bag(
    bag: str | Path, topics: BagTopics, rig: Scenario | None = None,
    detector: DetectorConfig | None = None, start: NDArray[np.float64] | None = None,
    prime: bool = True, name: str | None = None,
) -> BagImport:
    """Read a ROS 2 bag directory or ROS 1 ``.bag`` file into a recording (see the module docstring).

    rig: scenario giving what the bag lacks (intrinsics, mounts) and what it never holds: pixel
    sigma, the detected point's height, the odometry noise estimators assume, the prior sigmas
    (default: the scenario defaults). detector: MOG2 settings (default: the rig's
    ``[detection]``); prime: reset each camera's background model to its first image. start: the
    robot's start pose ``(3,)`` (m, m, rad) in the world frame (default: the odometry's pose at
    the first frame, through a static ``world -> odom`` transform where there is one).
    Any problem with the bag is a one-line :class:`BagError` naming the topic.
    """
    from rosbags.highlevel import AnyReader

    path = Path(bag)
    if not path.exists():
        raise BagError(f"{path}: no such bag (a ROS 2 bag directory or a ROS 1 .bag file)")
    errors = _read_errors()
    config = detector if detector is not None else (
        DetectorConfig.from_scenario(rig) if rig is not None else DetectorConfig())
    try:
        with AnyReader([path], default_typestore=default_typestore()) as reader:
            return _import(reader, path, topics, rig, config, start, prime, name or path.stem)
    except BagError:
        raise
    except errors as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BagError(f"{path}: cannot read the bag ({text})") from None


def _import(reader: Any, bag: Path, request: BagTopics, rig: Scenario | None, config: DetectorConfig,
            start: NDArray[np.float64] | None, prime: bool, name: str) -> BagImport:
    topics = reader.topics
    odom_topic = _choose_odometry(topics, request.odometry, bag)
    odom_is_tf = topics[odom_topic].msgtype == TF
    kinds = IMAGE_TYPES if request.images else DETECTION_TYPES
    what = "--image" if request.images else "--detections"
    streams = [
        _CameraStream(t, _check_type(topics, t, kinds, what, bag),
                      ForegroundCentroidDetector(config) if request.images else None, prime)
        for t in request.cameras]
    info_topics: list[str | None] = []
    for k, cam in enumerate(request.cameras):
        if request.camera_info:
            _check_type(topics, request.camera_info[k], (CAMERA_INFO,), "--camera-info", bag)
            info_topics.append(request.camera_info[k])
        else:
            sibling = _sibling_camera_info(cam)
            has = sibling in topics and topics[sibling].msgtype == CAMERA_INFO
            info_topics.append(sibling if has else None)
    has_static = TF_STATIC_TOPIC in topics
    if has_static:
        _check_type(topics, TF_STATIC_TOPIC, (TF,), "static transforms", bag)

    wanted = {odom_topic, *request.cameras, *(t for t in info_topics if t), *([TF_STATIC_TOPIC] * has_static)}
    by_topic = {s.topic: s for s in streams}
    infos: dict[str, Any] = {}
    static = StaticTree()
    odo_t: list[float] = []
    odo_pose: list[tuple[float, float, float]] = []
    pair = (_frame_name(request.odom_frame), _frame_name(request.base_frame))
    odom_frame = pair[0]   # an Odometry topic names its own frame
    tf_pairs: set[tuple[str, str]] = set()
    connections = [c for c in reader.connections if c.topic in wanted]
    for conn, _, raw in reader.messages(connections=connections):
        topic = conn.topic
        msg = reader.deserialize(raw, conn.msgtype)
        if topic in by_topic:
            by_topic[topic].add(msg)
        if topic == odom_topic:
            if not odom_is_tf and not odo_t:
                odom_frame = _frame_name(msg.header.frame_id) or odom_frame
            for t, pose in _odometry_samples(msg, odom_is_tf, pair, tf_pairs):
                if odo_t and t <= odo_t[-1]:
                    raise BagError(f"{topic}: header stamps are not strictly increasing "
                                   f"({t:.9f} s after {odo_t[-1]:.9f} s)")
                odo_t.append(t)
                odo_pose.append(pose)
        if topic == TF_STATIC_TOPIC:
            for tf in msg.transforms:
                child = _frame_name(tf.child_frame_id)
                static.parents[child] = (_frame_name(tf.header.frame_id),
                                         Transform.from_msg(tf.transform, f"{topic} {child}"))
        if topic in info_topics:
            _check_camera_info(infos, topic, msg)

    if len(odo_t) < 2:
        links = ", ".join(f"{a} -> {b}" for a, b in sorted(tf_pairs))
        found = f"; transforms on it: {links}" if links else ""
        detail = f" ({pair[0]} -> {pair[1]}{found})" if odom_is_tf else ""
        raise BagError(f"{odom_topic}: needs at least two odometry messages{detail}")
    for s in streams:
        if not s.times:
            raise BagError(f"{s.topic}: no messages")

    intrinsics, intrinsics_src = _intrinsics(streams, info_topics, infos, request.rectified, rig)
    mounts, mount_src = _mounts(streams, info_topics, infos, static, request.world_frame, rig)

    index, _ = _frames([s.times for s in streams], request.sync_tolerance)
    cam_col = np.concatenate([np.full(len(s.times), k, dtype=np.int64) for k, s in enumerate(streams)])
    frame_col = np.concatenate([np.array(ix, dtype=np.int64) for ix in index])
    time_col = np.concatenate([np.array(s.times) for s in streams])
    rows = [r for s in streams for r in s.rows]
    n_frames = int(frame_col.max()) + 1
    frame_time = np.array([np.median(time_col[frame_col == f]) for f in range(n_frames)])
    t_odo = np.array(odo_t)
    keep = (frame_time >= t_odo[0]) & (frame_time <= t_odo[-1])
    if keep.sum() < 2:
        raise BagError(f"{odom_topic}: the odometry ({t_odo[0]:.3f}..{t_odo[-1]:.3f} s) covers "
                       f"{int(keep.sum())} of the {n_frames} camera frames "
                       f"({frame_time[0]:.3f}..{frame_time[-1]:.3f} s); a recording needs two")
    renumber = np.cumsum(keep) - 1
    sel = keep[frame_col]
    table = DetectionTable(
        camera=cam_col[sel], frame=renumber[frame_col[sel]], time=time_col[sel],
        detected=np.array([r[0] for r in rows], dtype=bool)[sel],
        pixels=np.array([(r[1], r[2]) for r in rows], dtype=float).reshape(-1, 2)[sel],
        area=np.array([r[3] for r in rows], dtype=np.int64)[sel])
    kept_time = frame_time[keep]
    sync_max = float(np.max(np.abs(table.time - kept_time[table.frame])))
    nearest = np.clip(np.searchsorted(t_odo, kept_time), 1, t_odo.size - 1)
    gap_max = float(np.max(np.minimum(np.abs(kept_time - t_odo[nearest - 1]),
                                      np.abs(t_odo[nearest] - kept_time))))

    base = rig if rig is not None else Scenario(name="rosbag")
    rig_for_bag = replace(base, cameras=replace(base.cameras, mounts=tuple(mounts)))
    poses = np.array(odo_pose)
    world_from_odom = static.lookup(request.world_frame, odom_frame)
    rec = recording_from_files(table, t_odo, poses, rig_for_bag, start=start, name=name)
    assert rec.cameras is not None
    prior = rec.prior
    if start is None and world_from_odom is not None:
        # recording_from_files starts the robot at its odometry pose: put it in the world frame.
        prior = replace(prior, robot_mean=se2_compose(world_from_odom.planar(), prior.robot_mean))
    rec = replace(
        rec, prior=prior, cameras=replace(rec.cameras, intrinsics=tuple(intrinsics)),
        metadata=(("source", "rosbag"), ("bag", str(bag)),
                  ("detections", "images" if request.images else "detections"),
                  ("odometry_topic", odom_topic), ("camera_topics", ",".join(request.cameras)),
                  ("camera_sync_max_s", f"{sync_max:.9f}"), ("odometry_gap_max_s", f"{gap_max:.9f}"),
                  ("rig", rig.name if rig is not None else "")))
    return BagImport(recording=rec, odometry_topic=odom_topic, camera_topics=request.cameras,
                     mount_sources=tuple(mount_src), intrinsics_sources=tuple(intrinsics_src),
                     camera_sync_max=sync_max, odometry_gap_max=gap_max,
                     dropped_frames=int(n_frames - keep.sum()))


def _odometry_samples(msg: Any, is_tf: bool, pair: tuple[str, str],
                      seen: set[tuple[str, str]]) -> Iterator[tuple[float, tuple[float, float, float]]]:
    """(stamp s, (x m, y m, yaw rad)) of an Odometry message, or of the odometry transforms in a
    TFMessage (``seen`` collects every parent -> child pair met, for the error message)."""
    if not is_tf:
        p = msg.pose.pose
        yield _stamp(msg), (float(p.position.x), float(p.position.y), _yaw(p.orientation))
        return
    for tf in msg.transforms:
        link = (_frame_name(tf.header.frame_id), _frame_name(tf.child_frame_id))
        seen.add(link)
        if link == pair:
            tr = tf.transform
            yield _stamp(tf), (float(tr.translation.x), float(tr.translation.y), _yaw(tr.rotation))


def _check_camera_info(infos: dict[str, Any], topic: str, msg: Any) -> None:
    """Keep a topic's first CameraInfo; a later one with other values is an error."""
    if topic not in infos:
        infos[topic] = msg
        return
    first = infos[topic]
    same = all(np.array_equal(np.asarray(_field(first, f)), np.asarray(_field(msg, f)))
               for f in ("k", "d", "p")) and (first.width, first.height) == (msg.width, msg.height)
    if not same:
        raise BagError(f"{topic}: the camera calibration changes during the bag")


def _intrinsics(streams: list[_CameraStream], info_topics: list[str | None], infos: dict[str, Any],
                rectified: bool, rig: Scenario | None) -> tuple[list[CameraIntrinsics], list[str]]:
    out: list[CameraIntrinsics] = []
    sources: list[str] = []
    for s, info in zip(streams, info_topics, strict=True):
        if info is not None and info in infos:
            intr = intrinsics_from_camera_info(infos[info], info, rectified)
            sources.append(info)
        elif rig is not None:
            c = rig.cameras
            intr = CameraIntrinsics(f=c.f, skew=c.skew, cx=c.cx, cy=c.cy, width=c.width, height=c.height)
            sources.append("rig")
        else:
            where = f"no messages on {info}" if info is not None else f"no {_sibling_camera_info(s.topic)}"
            raise BagError(f"{s.topic}: no intrinsics ({where}; give --camera-info TOPIC or --rig)")
        if s.shape is not None and s.shape != (intr.height, intr.width):
            raise BagError(f"{s.topic}: images are {s.shape[1]}x{s.shape[0]}, the intrinsics "
                           f"({sources[-1]}) {intr.width}x{intr.height}")
        out.append(intr)
    return out, sources


def _mounts(streams: list[_CameraStream], info_topics: list[str | None], infos: dict[str, Any],
            static: StaticTree, world: str, rig: Scenario | None) -> tuple[list[CameraMount], list[str]]:
    out: list[CameraMount] = []
    sources: list[str] = []
    world = _frame_name(world)
    for k, (s, info) in enumerate(zip(streams, info_topics, strict=True)):
        frame = s.frame_id or (_frame_name(infos[info].header.frame_id) if info in infos else "")
        pose = static.lookup(world, frame) if frame else None
        if pose is not None:
            x, y, yaw, z = camera_pose(pose, f"{TF_STATIC_TOPIC} {world} -> {frame}")
            if not z > 0:
                raise BagError(f"{TF_STATIC_TOPIC} {world} -> {frame}: the camera is at height {z:.3f} m")
            out.append(CameraMount(x=x, y=y, yaw_deg=math.degrees(yaw), mount_height=z))
            sources.append(TF_STATIC_TOPIC)
        elif rig is not None and k < len(rig.cameras.mounts):
            out.append(rig.cameras.mounts[k])
            sources.append("rig")
        else:
            why = f"frame {frame!r} not connected to {world!r}" if frame else "its messages name no frame"
            extra = f"; the rig has {len(rig.cameras.mounts)} mounts" if rig is not None else "; give --rig"
            raise BagError(f"{s.topic}: no camera mount ({TF_STATIC_TOPIC}: {why}{extra})")
    return out, sources

