"""The joint SLAC state's layout: every block of the state vector, declared once.

One state vector holds, in this order::

    [ robot(3) | camera_1(d) .. camera_n(d) | beacon_1(2) .. beacon_m(2)
      | range_calibration_1(2) .. range_calibration_g(2)
      | wheel_scale(2) | clock_offset_1 .. clock_offset_n
      | camera_before_1(d) .. camera_before_b(d) ]

- the robot's pose ``[x, y, yaw]`` (m, rad);
- each camera's pose: d = 3 for a planar camera ``[x, y, yaw]``, d = 6 for a 6-DOF one
  ``[x, y, z, roll, pitch, yaw]`` (m, rad);
- each beacon's position ``[x, y]`` (m);
- the range calibration ``[scale, offset]`` (1, m) of each group: none, one shared by every
  beacon, or one per beacon;
- optional calibration states: the wheels' scale ``[s_t, s_r]`` (1; measured over true
  translation and rotation) and one clock offset per camera (s, camera minus odometry);
- optional bump segments (the Cramér-Rao bound's): a camera that moved at frame b is two
  parameter blocks, its usual block (its pose from b on) and one more at the end for its pose
  before b.

The robot through the range calibration is the joint SLAC state proper (:attr:`StateLayout.
slac_dim`); a layout without calibration states and bump segments is exactly it, index for
index, so the calibration states never move an entry of the joint state. Everything after the
robot is the static state (:attr:`StateLayout.static`), the part a smoother or the bound keeps
beside the robot's poses.

Every estimator, the bound and the scores take their blocks from :class:`StateLayout`; a
recording's own layout is :attr:`slacbench.core.recording.Recording.layout`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from slacbench.core.errors import InputError

#: Entries of the robot's pose ``[x, y, yaw]`` at the start of every layout.
ROBOT_DIM = 3

#: Entries of a beacon ``[x, y]`` and of a range calibration group ``[scale, offset]``.
BEACON_DIM = CALIBRATION_DIM = 2

#: Entries of the wheels' scale ``[s_t, s_r]``.
WHEEL_SCALE_DIM = 2


@dataclass(frozen=True)
class StateLayout:
    """Index map of the joint state (module docstring): slices of every block and the total
    dimension :attr:`dim`.

    n_cameras n, n_beacons m: sensor counts. range_calibration_groups g: 0 (no range
    calibration estimated), 1 (one ``[scale, offset]`` shared by all beacons) or m (one per
    beacon). camera_dim d: 3 (planar ``[x, y, yaw]``) or 6 (``[x, y, z, roll, pitch, yaw]``).
    wheel_scale: the wheels' ``[s_t, s_r]`` (2 entries) follow the range calibration.
    clock_offsets: one clock offset per camera (n entries) follows. split_cameras,
    split_frames: bump segments, camera ``split_cameras[i]`` moved at frame ``split_frames[i]``
    (>= 1): its frames before that measure the block :meth:`camera_before`, the later ones its
    usual :meth:`camera` (:meth:`camera_segment`).
    """

    n_cameras: int = 0
    n_beacons: int = 0
    range_calibration_groups: int = 0
    camera_dim: int = 3
    wheel_scale: bool = False
    clock_offsets: bool = False
    split_cameras: tuple[int, ...] = ()
    split_frames: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("n_cameras", "n_beacons", "range_calibration_groups"):
            if isinstance(getattr(self, name), bool) or not isinstance(
                    getattr(self, name), (int, np.integer)):
                raise InputError(f"{name} must be an integer, got {getattr(self, name)!r}")
        if self.n_cameras < 0 or self.n_beacons < 0:
            raise InputError("sensor counts must be non-negative")
        if self.range_calibration_groups not in (0, 1, self.n_beacons):
            raise InputError("range_calibration_groups must be 0, 1 or the number of beacons")
        if isinstance(self.camera_dim, bool) or self.camera_dim not in (3, 6):
            raise InputError(f"camera_dim must be 3 (planar camera) or 6 (6-DOF camera), got "
                             f"{self.camera_dim!r}")
        for name in ("wheel_scale", "clock_offsets"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"{name} must be true or false, got {getattr(self, name)!r}")
        cams, frames = tuple(self.split_cameras), tuple(self.split_frames)
        if (len(cams) != len(frames) or len(set(cams)) != len(cams)
                or any(isinstance(j, bool) or not isinstance(j, (int, np.integer))
                       or not 0 <= j < self.n_cameras for j in cams)
                or any(isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 1
                       for b in frames)):
            raise InputError(f"split cameras must be distinct cameras, each with a bump frame "
                             f"after the first, got cameras {cams!r} at frames {frames!r}")
        object.__setattr__(self, "split_cameras", tuple(int(j) for j in cams))
        object.__setattr__(self, "split_frames", tuple(int(b) for b in frames))

    def with_calibration(self, wheel_scale: bool = False,
                         clock_offsets: bool = False) -> StateLayout:
        """This layout with the calibration states ``wheel_scale`` and ``clock_offsets``
        (each one's flag replaced)."""
        return replace(self, wheel_scale=wheel_scale, clock_offsets=clock_offsets)

    # -- sizes ------------------------------------------------------------------------------

    @property
    def dim(self) -> int:
        """Total state dimension: every block, calibration states and bump segments included."""
        return self.splits.stop

    @property
    def slac_dim(self) -> int:
        """Entries of the joint SLAC state proper: robot, cameras, beacons, range calibration
        (the calibration states and bump segments follow)."""
        return self.range_calibrations.stop

    @property
    def static(self) -> slice:
        """Every entry after the robot's pose (the static state, ``dim - 3`` entries)."""
        return slice(ROBOT_DIM, self.dim)

    def in_static(self, block: slice) -> slice:
        """``block`` (a slice of this layout) counted from the static state's first entry, as
        a smoother or the bound that keep the robot's poses apart index it."""
        return slice(block.start - ROBOT_DIM, block.stop - ROBOT_DIM)

    # -- the joint SLAC state ---------------------------------------------------------------

    @property
    def robot(self) -> slice:
        """Slice of the robot's ``[x, y, yaw]``."""
        return slice(0, ROBOT_DIM)

    def camera(self, k: int) -> slice:
        """Slice of camera k's ``[x, y, yaw]`` (or ``[x, y, z, roll, pitch, yaw]``); for a
        bumped camera its pose from the bump on."""
        if not 0 <= k < self.n_cameras:
            raise IndexError(f"camera index {k} out of range")
        start = ROBOT_DIM + self.camera_dim * k
        return slice(start, start + self.camera_dim)

    @property
    def cameras(self) -> slice:
        """Slice of every camera's block, ``(n d,)``: camera k at ``d k .. d k + d`` of it."""
        return slice(ROBOT_DIM, ROBOT_DIM + self.camera_dim * self.n_cameras)

    def beacon(self, j: int) -> slice:
        """Slice of beacon j's ``[x, y]``."""
        if not 0 <= j < self.n_beacons:
            raise IndexError(f"beacon index {j} out of range")
        start = self.cameras.stop + BEACON_DIM * j
        return slice(start, start + BEACON_DIM)

    @property
    def beacons(self) -> slice:
        """Slice of every beacon's block, ``(2 m,)``."""
        start = self.cameras.stop
        return slice(start, start + BEACON_DIM * self.n_beacons)

    def range_calibration(self, j: int) -> slice:
        """Slice of the ``[scale, offset]`` pair that applies to beacon j."""
        if self.range_calibration_groups == 0:
            raise IndexError("this layout estimates no range calibration")
        return self.range_calibration_group(0 if self.range_calibration_groups == 1 else j)

    def range_calibration_group(self, g: int) -> slice:
        """Slice of calibration group g's ``[scale, offset]``."""
        if not 0 <= g < self.range_calibration_groups:
            raise IndexError(f"range calibration group {g} out of range")
        start = self.beacons.stop + CALIBRATION_DIM * g
        return slice(start, start + CALIBRATION_DIM)

    @property
    def range_calibrations(self) -> slice:
        """Slice of every calibration group's block, ``(2 g,)``."""
        start = self.beacons.stop
        return slice(start, start + CALIBRATION_DIM * self.range_calibration_groups)

    # -- calibration states -----------------------------------------------------------------

    @property
    def scale_slice(self) -> slice | None:
        """Slice of the wheels' scale ``[s_t, s_r]``; None when not estimated."""
        if not self.wheel_scale:
            return None
        start = self.range_calibrations.stop
        return slice(start, start + WHEEL_SCALE_DIM)

    @property
    def offset_slice(self) -> slice | None:
        """Slice of the clock offsets ``(n,)`` s, camera k's at ``start + k``; None when not
        estimated (empty when estimated without cameras)."""
        if not self.clock_offsets:
            return None
        return slice(self._offsets_start, self._offsets_start + self.n_cameras)

    def clock_offset(self, k: int) -> int:
        """Index of camera k's clock offset."""
        sl = self.offset_slice
        if sl is None:
            raise IndexError("this layout estimates no clock offsets")
        if not 0 <= k < self.n_cameras:
            raise IndexError(f"camera index {k} out of range")
        return sl.start + k

    @property
    def _offsets_start(self) -> int:
        return self.range_calibrations.stop + (WHEEL_SCALE_DIM if self.wheel_scale else 0)

    @property
    def calibration_states(self) -> slice:
        """Slice of the calibration states (wheel scale, then clock offsets), empty without."""
        stop = self._offsets_start + (self.n_cameras if self.clock_offsets else 0)
        return slice(self.range_calibrations.stop, stop)

    # -- bump segments ----------------------------------------------------------------------

    def camera_before(self, k: int) -> slice:
        """Slice of bumped camera k's pose before its bump (``camera_dim`` entries)."""
        if k not in self.split_cameras:
            raise IndexError(f"camera {k} has no bump segment")
        start = self.calibration_states.stop + self.camera_dim * self.split_cameras.index(k)
        return slice(start, start + self.camera_dim)

    @property
    def splits(self) -> slice:
        """Slice of every bump segment's block, ``(d b,)``, in ``split_cameras`` order."""
        start = self.calibration_states.stop
        return slice(start, start + self.camera_dim * len(self.split_cameras))

    def camera_segment(self, k: int, frame: int) -> slice:
        """The block camera k's measurement at ``frame`` informs: its pose before the bump
        for a frame before its bump frame, else its usual block."""
        if k in self.split_cameras and frame < self.split_frames[self.split_cameras.index(k)]:
            return self.camera_before(k)
        return self.camera(k)

    # -- derived ----------------------------------------------------------------------------

    def blocks(self) -> tuple[slice, ...]:
        """Every block in state order, tiling ``0..dim``: the robot, each camera, each beacon,
        each calibration group, the wheel scale, the clock offsets (one block) and each bump
        segment; empty blocks left out."""
        out = [self.robot, *(self.camera(k) for k in range(self.n_cameras)),
               *(self.beacon(j) for j in range(self.n_beacons)),
               *(self.range_calibration_group(g) for g in range(self.range_calibration_groups))]
        out += [sl for sl in (self.scale_slice, self.offset_slice) if sl is not None]
        out += [self.camera_before(k) for k in self.split_cameras]
        return tuple(sl for sl in out if sl.stop > sl.start)

    @property
    def angle_indices(self) -> tuple[int, ...]:
        """Indices of the state entries that are angles (need wrapping and circular means): the
        robot's yaw and each camera's (and bump segment's) yaw, or its roll, pitch and yaw. A
        6-DOF camera's pitch stays within [-pi/2, pi/2], where wrapping leaves it unchanged."""
        own = (2,) if self.camera_dim == 3 else (3, 4, 5)
        starts = [self.camera(k).start for k in range(self.n_cameras)]
        starts += [self.camera_before(k).start for k in self.split_cameras]
        return (2, *(start + i for start in starts for i in own))
