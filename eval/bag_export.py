"""A run's estimate as a ROS 2 bag, to play back in RViz or Foxglove (``ros2 bag play DIR``).

:func:`write_estimate_bag` writes one rosbag2 directory (sqlite3 or MCAP storage, metadata
version 8) holding, with the frames of :mod:`slacbench.eval.export` (``world`` is the
recording's planar frame with z up; the robot at z = 0):

- ``/tf_static`` (``tf2_msgs/msg/TFMessage``): the cameras' final static transforms, exactly
  :func:`slacbench.eval.export.static_transforms` (``world -> camera{k}_link ->
  camera{k}_optical``; a 6-DOF camera's link carries its full rotation, roll and pitch
  included), once at the first frame; only when the estimate has camera poses.
- ``/tf`` (``tf2_msgs/msg/TFMessage``): ``world -> base_link``, the estimated robot pose, one
  per frame.
- ``/slacbench/odom_estimate`` (``nav_msgs/msg/Odometry``, optional): the same pose per frame,
  ``child_frame_id`` ``base_link``, with the estimate's ``(3, 3)`` covariance of ``[x, y, yaw]``
  expanded to ROS's ``(6, 6)`` order ``[x, y, z, rx, ry, rz]`` in the parent frame
  (:func:`slacbench.eval.export.pose_covariance_6d`; z, rx, ry are fixed by the planar model).
  Where the estimator gives no covariance, and for the twist (not estimated: zero), the
  covariance's first entry is -1, the ROS convention for "unknown".
- ``/slacbench/path`` (``nav_msgs/msg/Path``): the whole estimated trajectory, once, at the
  last frame; ``/slacbench/ground_truth_path`` likewise when the recording has the true path.

Header stamps and the bag's receive times are the recording's timestamps (s -> ``sec``,
``nanosec``, rounded to the nearest ns); a bag's clock cannot go before 0 s or past
``2**31 - 1`` s. ``/tf_static`` and the two paths are offered with transient-local ("latched")
QoS, as ``static_transform_publisher`` does, so a display that subscribes after they are played
still receives them.

The bag is written into a temporary directory beside the target and renamed into place when
complete; an existing bag directory at the target is replaced. A failed write (a full disk,
which rosbag2's SQLite storage reports as its own error) is an :class:`OSError` naming the bag
and leaves the earlier bag or nothing. Bad input (a NaN pose, a
covariance that is not symmetric, a clock a bag cannot hold) raises
:class:`slacbench.eval.export.ExportError` naming the field before anything is written.
"""

from __future__ import annotations

import errno
import functools
import math
import os
import shutil
import sqlite3
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from numpy.typing import NDArray

from slacbench.core.output import raise_named
from slacbench.core.recording import Recording
from slacbench.estimators.base import Estimate
from slacbench.eval import export
from slacbench.eval.export import ExportError

FloatArray = NDArray[np.float64]

PATH_TOPIC = "/slacbench/path"
ODOMETRY_TOPIC = "/slacbench/odom_estimate"
GROUND_TRUTH_PATH_TOPIC = "/slacbench/ground_truth_path"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
#: The robot's frame in ``/tf`` and the Odometry messages.
BASE_FRAME = "base_link"

PATH = "nav_msgs/msg/Path"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

#: Storage formats of :func:`write_bag` (rosbag2's storage identifiers).
STORAGES = ("sqlite3", "mcap")
#: rosbag2 metadata version written: the oldest rosbags writes (QoS profiles as a YAML string).
BAG_VERSION: Final[Literal[8]] = 8

#: Largest header stamp (s): builtin_interfaces/Time's ``sec`` is an int32.
MAX_STAMP_SECONDS = 2**31 - 1
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag: name, message type, and whether it is offered latched
    (transient-local durability, last message kept for late subscribers)."""

    name: str
    msgtype: str
    latched: bool = False


@dataclass(frozen=True)
class BagMessages:
    """A bag's serialized messages, ready to write.

    topics: every topic, in the order their connections are made; messages: ``(topic, receive
    time ns, CDR bytes)`` in non-decreasing time.
    """

    topics: tuple[BagTopic, ...]
    messages: tuple[tuple[str, int, bytes], ...]

    def __post_init__(self) -> None:
        names = [t.name for t in self.topics]
        if len(set(names)) != len(names):
            raise ValueError("a bag topic is named twice")
        known = set(names)
        last = -1
        for topic, stamp, _ in self.messages:
            if topic not in known:
                raise ValueError(f"message on undeclared topic {topic!r}")
            if stamp < last:
                raise ValueError("bag messages must be in time order")
            last = stamp


# ----------------------------------------------------------------------------------------------
# Stamps and messages
# ----------------------------------------------------------------------------------------------


def ros_stamp(seconds: float) -> tuple[int, int]:
    """A time (s, 0 <= t <= :data:`MAX_STAMP_SECONDS`) as ``(sec, nanosec)``, the nearest ns.

    ``t - floor(t)`` is exact in floating point, so the rounding is to the ns nearest ``t``
    itself even at epoch-sized times.
    """
    t = float(seconds)
    sec = math.floor(t)
    nanosec = round((t - sec) * _NS_PER_S)
    if nanosec == _NS_PER_S:
        sec, nanosec = sec + 1, 0
    return sec, nanosec


def _checked_stamps(times: FloatArray) -> list[tuple[int, int]]:
    if times[0] < 0.0 or times[-1] > MAX_STAMP_SECONDS:
        raise ExportError(f"recording timestamps must lie in 0..{MAX_STAMP_SECONDS} s for a ROS "
                          f"bag, got {times[0]!r}..{times[-1]!r}")
    stamps = [ros_stamp(t) for t in times]
    for k in range(1, len(stamps)):
        if stamps[k] <= stamps[k - 1]:
            raise ExportError(f"recording timestamps {k - 1} and {k} are less than 1 ns apart: "
                              "their ROS stamps would coincide")
    return stamps


@functools.cache
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _checked_robot_cov(estimate: Estimate, n_frames: int) -> FloatArray | None:
    if estimate.robot_cov is None:
        return None
    cov = np.asarray(estimate.robot_cov, dtype=float)
    if cov.shape != (n_frames, 3, 3):
        raise ExportError(f"estimate.robot_cov must have shape {n_frames}x3x3, got "
                          f"{'x'.join(str(d) for d in cov.shape) or 'scalar'}")
    for k in range(n_frames):
        export.check_covariance(f"estimate.robot_cov: frame {k}", cov[k])
    return cov


class _Builder:
    """Builds ROS 2 Humble messages from plain values."""

    def __init__(self, store: Any) -> None:
        self.store = store

    @property
    def types(self) -> Any:
        return self.store.types

    def header(self, stamp: tuple[int, int], frame: str) -> Any:
        time = self.types["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1])
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def pose(self, translation: FloatArray, quaternion: FloatArray) -> Any:
        x, y, z = (float(v) for v in translation)
        qx, qy, qz, qw = (float(v) for v in quaternion)
        return self.types["geometry_msgs/msg/Pose"](
            position=self.types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=self.types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))

    def transform(self, stamp: tuple[int, int], parent: str, child: str,
                  translation: FloatArray, quaternion: FloatArray) -> Any:
        x, y, z = (float(v) for v in translation)
        qx, qy, qz, qw = (float(v) for v in quaternion)
        t = self.types
        return t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp, parent), child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))

    def tf_message(self, transforms: list[Any]) -> Any:
        return self.types[TF_MESSAGE](transforms=transforms)

    def path(self, stamps: list[tuple[int, int]], frame: str, poses: FloatArray) -> Any:
        pose_stamped = self.types["geometry_msgs/msg/PoseStamped"]
        items = [pose_stamped(header=self.header(s, frame), pose=self.pose(*planar_pose_3d(p)))
                 for s, p in zip(stamps, poses, strict=True)]
        return self.types[PATH](header=self.header(stamps[-1], frame), poses=items)

    def odometry(self, stamp: tuple[int, int], frame: str, pose: FloatArray,
                 cov: FloatArray | None) -> Any:
        t = self.types
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = t["geometry_msgs/msg/Twist"](linear=zero, angular=zero)
        return t[ODOMETRY](
            header=self.header(stamp, frame), child_frame_id=BASE_FRAME,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(*planar_pose_3d(pose)), covariance=_ros_covariance(cov)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=_ros_covariance(None)))

    def serialize(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))


def planar_pose_3d(pose: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A planar ``[x m, y m, yaw rad]`` as translation ``(3,)`` (z = 0) and quaternion
    ``(4,)`` ``[x, y, z, w]`` (the yaw about z)."""
    x, y, yaw = (float(v) for v in pose)
    return (np.array([x, y, 0.0]),
            np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)]))


def _ros_covariance(planar_cov: FloatArray | None) -> FloatArray:
    """``(36,)`` row-major ROS covariance; unknown (None) is a -1 first entry."""
    if planar_cov is None:
        out = np.zeros(36)
        out[0] = -1.0
        return out
    return export.pose_covariance_6d(planar_cov).reshape(36)


def _ns(stamp: tuple[int, int]) -> int:
    return stamp[0] * _NS_PER_S + stamp[1]


# ----------------------------------------------------------------------------------------------
# The bag
# ----------------------------------------------------------------------------------------------


def estimate_messages(recording: Recording, estimate: Estimate, *, parent_frame: str = "world",
                      odometry: bool = True, with_link: bool = True,
                      point_height: float | None = None) -> BagMessages:
    """The serialized messages of a run's bag (topics as in the module docstring).

    parent_frame: the world frame's name; odometry: include ``/slacbench/odom_estimate``;
    with_link, point_height: as for :func:`slacbench.eval.export.static_transforms` and
    :func:`slacbench.eval.export.rig_export`. Raises :class:`ExportError` naming the field.
    """
    export.check_frame_name(parent_frame)
    times, robot, truth = export.run_paths(recording, estimate)
    robot_cov = _checked_robot_cov(estimate, robot.shape[0]) if odometry else None
    stamps = _checked_stamps(times)
    build = _Builder(_typestore())
    topics: list[BagTopic] = []
    messages: list[tuple[str, int, bytes]] = []
    if export.has_camera_estimates(recording, estimate):
        rig = export.rig_export(recording, estimate, point_height=point_height)
        statics = export.static_transforms(rig, parent_frame=parent_frame, with_link=with_link)
        msg = build.tf_message([build.transform(stamps[0], tf.parent, tf.child, tf.translation,
                                                tf.quaternion) for tf in statics])
        topics.append(BagTopic(TF_STATIC_TOPIC, TF_MESSAGE, latched=True))
        messages.append((TF_STATIC_TOPIC, _ns(stamps[0]), build.serialize(msg)))
    topics.append(BagTopic(TF_TOPIC, TF_MESSAGE))
    if odometry:
        topics.append(BagTopic(ODOMETRY_TOPIC, ODOMETRY))
    for k, stamp in enumerate(stamps):
        tf = build.transform(stamp, parent_frame, BASE_FRAME, *planar_pose_3d(robot[k]))
        messages.append((TF_TOPIC, _ns(stamp), build.serialize(build.tf_message([tf]))))
        if odometry:
            cov = None if robot_cov is None else robot_cov[k]
            odo = build.odometry(stamp, parent_frame, robot[k], cov)
            messages.append((ODOMETRY_TOPIC, _ns(stamp), build.serialize(odo)))
    end = _ns(stamps[-1])
    topics.append(BagTopic(PATH_TOPIC, PATH, latched=True))
    messages.append((PATH_TOPIC, end, build.serialize(build.path(stamps, parent_frame, robot))))
    if truth is not None:
        topics.append(BagTopic(GROUND_TRUTH_PATH_TOPIC, PATH, latched=True))
        messages.append((GROUND_TRUTH_PATH_TOPIC, end,
                         build.serialize(build.path(stamps, parent_frame, truth))))
    return BagMessages(topics=tuple(topics), messages=tuple(messages))


def _qos(latched: bool) -> Any:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    # Zero is rmw's "unspecified" duration: the default, no deadline, lifespan or lease.
    unset = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 10,
               reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=unset, lifespan=unset, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=unset, avoid_ros_namespace_conventions=False)


def write_bag(path: str | Path, messages: BagMessages, *, storage: str = "sqlite3") -> Path:
    """Write ``messages`` as a ROS 2 bag directory at ``path``; returns ``path``.

    storage: ``sqlite3`` or ``mcap``. Written into a temporary directory beside ``path`` and
    renamed into place when complete (an existing bag directory there is replaced; any other
    existing file or directory is an :class:`ExportError`). Nothing is left behind on failure;
    a failed write (a full disk) is an :class:`OSError` naming ``path``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    _check_storage(storage)
    target = Path(path)
    _check_replaceable(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(target)) from exc
    try:
        # rosbag2 names the storage file after its directory: write under the final name.
        staged = work / target.name
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        store = _typestore()
        with Writer(staged, version=BAG_VERSION, storage_plugin=plugin) as writer:
            connections = {t.name: writer.add_connection(t.name, t.msgtype, typestore=store,
                                                         offered_qos_profiles=[_qos(t.latched)])
                           for t in messages.topics}
            for topic, stamp, data in messages.messages:
                writer.write(connections[topic], stamp, data)
        if target.exists():
            os.replace(target, work / "replaced")
        try:
            os.replace(staged, target)
        except OSError:
            if (work / "replaced").exists():
                os.replace(work / "replaced", target)  # put the earlier bag back
            raise
    except sqlite3.Error as exc:
        raise _storage_error(exc, target) from exc
    except OSError as exc:
        raise_named(exc, staged, target)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return target


def _storage_error(exc: sqlite3.Error, target: Path) -> OSError:
    """The SQLite storage's failure as the file error it is (a full disk, or an I/O error)."""
    code = errno.ENOSPC if getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL \
        else errno.EIO
    return OSError(code, f"{os.strerror(code)} (the bag's database: {exc})", str(target))


def _check_storage(storage: str) -> None:
    if storage not in STORAGES:
        raise ExportError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")


def _check_replaceable(target: Path) -> None:
    """Refuse to replace anything but a bag directory (or an empty one)."""
    if not target.exists():
        return
    if not target.is_dir():
        raise ExportError(f"{target} exists and is not a bag directory")
    if any(target.iterdir()) and not (target / "metadata.yaml").is_file():
        raise ExportError(f"{target} exists and is not a bag directory (no metadata.yaml)")


def write_estimate_bag(path: str | Path, recording: Recording, estimate: Estimate, *,
                       parent_frame: str = "world", storage: str = "sqlite3",
                       odometry: bool = True, with_link: bool = True,
                       point_height: float | None = None) -> Path:
    """Write a run's estimate as a ROS 2 bag directory at ``path`` (see the module docstring).

    Returns ``path``. Keywords as for :func:`estimate_messages` and :func:`write_bag`; bad
    input raises :class:`ExportError` naming the field and writes nothing.
    """
    _check_storage(storage)
    messages = estimate_messages(recording, estimate, parent_frame=parent_frame,
                                 odometry=odometry, with_link=with_link,
                                 point_height=point_height)
    return write_bag(path, messages, storage=storage)
