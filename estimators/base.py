"""The estimator interface every built-in and plugin estimator implements.

An estimator is a class with a registry ``name``, a frozen config dataclass ``config_type`` and
``run(recording, rng) -> Estimate``. ``__init__`` only stores the config. Online estimators
subclass :class:`OnlineEstimator` and implement ``initialize``, ``step`` and ``snapshot`` (and,
for work after the last frame, ``finalize``); the base class loops over the frames, times every
update and assembles the :class:`Estimate`.

A config's fields are declared once (:mod:`slacbench.core.settings`): type, unit, bounds or
choices and doc, from which validation, ``--set`` parsing and the reference docs come.
A config class may name complete configs as presets (:meth:`EstimatorConfig.presets`); the
override ``preset=NAME`` then starts from that config (:func:`apply_overrides`).
"""

from __future__ import annotations

import dataclasses
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Self, TypeVar

import numpy as np
from numpy.typing import NDArray

from slacbench.core.errors import InputError
from slacbench.core.resources import check_memory
from slacbench.core.settings import Settings, replace_from_text

if TYPE_CHECKING:
    from slacbench.core.recording import Recording


class ConfigError(InputError):
    """An estimator config value is invalid or an override names no field."""


class UnsupportedRecordingError(InputError):
    """The estimator cannot use this recording (no map for MCL, no beacons for beacon localization)."""


@dataclass(frozen=True)
class EstimatorConfig(Settings):
    """Base of all estimator configs: frozen, each field declared once with
    :func:`~slacbench.core.settings.setting` (or a plain annotated field). ``__post_init__``
    validates every field from its declaration; a subclass writes only the rules between
    fields, in ``_check``. Errors are :class:`ConfigError`.
    """

    settings_error: ClassVar[type[InputError]] = ConfigError

    @classmethod
    def presets(cls) -> Mapping[str, EstimatorConfig]:
        """Named complete configs of this type (none unless a subclass defines some)."""
        return {}

    @classmethod
    def from_preset(cls, name: str) -> Self:
        """The preset config called ``name``; :class:`ConfigError` listing the valid names."""
        presets = cls.presets()
        if name not in presets:
            raise ConfigError(f"preset must be one of {', '.join(presets) or 'none'}, "
                              f"not {name!r}")
        preset = presets[name]
        if not isinstance(preset, cls):  # a subclass's presets are of its own type
            raise TypeError(f"preset {name!r} of {cls.__name__} is a {type(preset).__name__}")
        return preset


#: The override key that selects a preset (for configs with presets and no field of that name).
PRESET_KEY = "preset"


def apply_overrides(config: Any, overrides: Mapping[str, Any]) -> Any:
    """A copy of a config dataclass with ``key=value`` strings (or Python values, read as their
    text) read as the fields' declared types (:func:`slacbench.core.settings.parse`).

    For a config type with :meth:`EstimatorConfig.presets`, ``preset=NAME`` (wherever it is in
    ``overrides``) replaces ``config`` by that preset first; the other keys then override its
    fields. Unknown keys raise :class:`ConfigError` naming the key and the valid ones; a value
    that does not read as its field's type or breaks its declaration raises
    :class:`ConfigError` naming the field.
    """
    if not overrides:
        return config
    names = {f.name for f in dataclasses.fields(config)}
    remaining = dict(overrides)
    presets = getattr(type(config), "presets", None)
    has_presets = PRESET_KEY not in names and callable(presets) and bool(presets())
    if has_presets and PRESET_KEY in remaining:
        config = type(config).from_preset(str(remaining.pop(PRESET_KEY)).strip())
    return replace_from_text(config, remaining, ConfigError,
                             extra_keys=(PRESET_KEY,) if has_presets else ())


FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Estimate:
    """What an estimator returns. T frames, n cameras, m beacons, g range-calibration groups.

    robot: ``(T, 3)`` pose at every frame (m, m, rad) -- for a smoother the smoothed trajectory,
    for a filter the filtered one; robot_cov ``(T, 3, 3)`` or None.
    cameras: ``(T, n, 3)`` camera extrinsics as estimated after each update; cameras_cov
    ``(T, n, 3, 3)`` or None. beacons ``(T, m, 2)``, beacons_cov ``(T, m, 2, 2)``;
    range_calibration ``(T, g, 2)`` (scale, offset m). odometry_scale ``(T, 2)``: the estimated
    ratio of measured to true odometry translation and rotation, where the estimator calibrates
    the wheels; camera_time_offset ``(T, n)`` s: each camera's estimated clock offset (camera
    minus odometry), where it estimates them. update_seconds: ``(T,)`` wall time of each update
    (s). diagnostics: named per-frame arrays (e.g. particle counts).
    """

    timestamps: FloatArray
    robot: FloatArray
    update_seconds: FloatArray
    robot_cov: FloatArray | None = None
    cameras: FloatArray | None = None
    cameras_cov: FloatArray | None = None
    beacons: FloatArray | None = None
    beacons_cov: FloatArray | None = None
    range_calibration: FloatArray | None = None
    odometry_scale: FloatArray | None = None
    camera_time_offset: FloatArray | None = None
    diagnostics: Mapping[str, FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.timestamps).shape[0]
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray) and v.shape[:1] != (t,):
                raise ValueError(f"estimate {f.name} has {v.shape[0]} rows, expected {t}")

    @property
    def final_cameras(self) -> FloatArray | None:
        """``(n, 3)`` camera estimates after the last update."""
        return None if self.cameras is None else self.cameras[-1]


ConfigT = TypeVar("ConfigT", bound=EstimatorConfig)

#: How :meth:`Estimator.supports` names a camera model by its dimension.
_CAMERA_MODELS = {3: "planar (x, y, yaw)", 6: "6-DOF (x, y, z, roll, pitch, yaw)"}


class Estimator(ABC, Generic[ConfigT]):
    """Abstract estimator. Subclasses set ``name`` and ``config_type`` and implement ``run``."""

    name: ClassVar[str]
    config_type: ClassVar[type[EstimatorConfig]]
    #: Sensor kinds the estimator can use; it must cope with recordings lacking any of them.
    uses: ClassVar[tuple[str, ...]] = ("odometry",)
    #: Camera models the estimator handles (``CameraRig.camera_dim``): 3 for the planar camera
    #: ``[x, y, yaw]``, 6 for the 6-DOF one ``[x, y, z, roll, pitch, yaw]``. An estimator that
    #: handles 6-DOF cameras says so here.
    camera_dof: ClassVar[tuple[int, ...]] = (3,)

    def __init__(self, config: ConfigT | None = None) -> None:
        self.config: ConfigT = config if config is not None else self.config_type()  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config!r})"

    @abstractmethod
    def run(self, recording: Recording, rng: np.random.Generator) -> Estimate:
        """Estimate robot trajectory and sensor calibration from the recording."""

    def supports(self, recording: Recording) -> str | None:
        """None if the estimator can run on this recording, else the reason it cannot.

        By default an estimator that uses cameras needs them to be of a model in
        :attr:`camera_dof` (one that does not use them runs beside any camera model); an
        estimator with conditions of its own adds them to ``super().supports(recording)``.
        """
        if ("cameras" in self.uses and recording.n_cameras
                and recording.camera_dim not in self.camera_dof):
            handled = " or ".join(_CAMERA_MODELS[d] for d in self.camera_dof)
            return (f"{self.name} handles {handled} cameras only; this recording's "
                    f"{recording.n_cameras} cameras are {_CAMERA_MODELS[recording.camera_dim]}")
        return None

    def memory_needs(self, recording: Recording) -> dict[str, float]:
        """Estimated peak memory (bytes) of ``run(recording)`` by what needs it: by default
        the per-frame estimate arrays (snapshots and their stacked copy); an estimator holding
        more (a particle cloud) adds its own entries."""
        layout = recording.layout
        per_frame = 21 + 12 * layout.n_cameras + 6 * layout.n_beacons \
            + 2 * layout.range_calibration_groups
        return {f"estimate of {recording.n_frames} frames": 16.0 * per_frame * recording.n_frames}

    def check_resources(self, recording: Recording) -> None:
        """:class:`~slacbench.core.resources.ResourceError` naming the sizes when
        :meth:`memory_needs` exceeds the memory limit; called before :meth:`run`."""
        needs = self.memory_needs(recording)
        check_memory(f"{self.name} ({', '.join(needs)})", sum(needs.values()))


@dataclass
class Snapshot:
    """What an online estimator reports after one update (shapes as in :class:`Estimate`,
    without the leading T)."""

    robot: FloatArray
    robot_cov: FloatArray | None = None
    cameras: FloatArray | None = None
    cameras_cov: FloatArray | None = None
    beacons: FloatArray | None = None
    beacons_cov: FloatArray | None = None
    range_calibration: FloatArray | None = None
    odometry_scale: FloatArray | None = None
    camera_time_offset: FloatArray | None = None
    diagnostics: dict[str, float] = field(default_factory=dict)


StateT = TypeVar("StateT")


class OnlineEstimator(Estimator[ConfigT], Generic[ConfigT, StateT]):
    """A filter: ``initialize`` builds the state for frame 0, ``step`` consumes frame k >= 1,
    ``snapshot`` reports the estimate a state represents, ``finalize`` (optional) revises the
    assembled estimate once every frame is in (a smoothing pass, diagnostics over the run)."""

    #: Optional progress callback (frames done, frames total); set by the CLI, not the config.
    progress: Callable[[int, int], None] | None = None

    @abstractmethod
    def initialize(self, recording: Recording, rng: np.random.Generator) -> StateT:
        """State after frame 0 (the prior, updated with frame 0's measurements if any)."""

    @abstractmethod
    def step(self, state: StateT, k: int, recording: Recording,
             rng: np.random.Generator) -> StateT:
        """State after frame k, from the state after frame k-1."""

    @abstractmethod
    def snapshot(self, state: StateT) -> Snapshot:
        """The estimate the state represents."""

    def finalize(self, state: StateT, estimate: Estimate, recording: Recording) -> Estimate:
        """The estimate to return, from the state after the last frame and the per-frame
        estimate; by default that estimate unchanged."""
        return estimate

    def run(self, recording: Recording, rng: np.random.Generator) -> Estimate:
        """Every frame through ``initialize`` / ``step`` and ``snapshot``, each frame's update
        timed (s) into ``Estimate.update_seconds``; the time ``finalize`` takes belongs to no
        single frame and is charged to the last one."""
        n_frames = recording.n_frames
        snaps: list[Snapshot] = []
        seconds = np.zeros(n_frames)
        t0 = time.perf_counter()
        state = self.initialize(recording, rng)
        snaps.append(self.snapshot(state))
        seconds[0] = time.perf_counter() - t0
        for k in range(1, n_frames):
            t0 = time.perf_counter()
            state = self.step(state, k, recording, rng)
            snaps.append(self.snapshot(state))
            seconds[k] = time.perf_counter() - t0
            if self.progress is not None:
                self.progress(k + 1, n_frames)
        per_frame = stack_snapshots(recording.timestamps, snaps, seconds)
        t0 = time.perf_counter()
        estimate = self.finalize(state, per_frame, recording)
        charged = np.array(estimate.update_seconds, dtype=float)
        charged[-1] += time.perf_counter() - t0
        return dataclasses.replace(estimate, update_seconds=charged)


def stack_snapshots(timestamps: FloatArray, snaps: list[Snapshot], seconds: FloatArray) -> Estimate:
    """Assemble per-frame snapshots into an :class:`Estimate`."""

    def stack(name: str) -> FloatArray | None:
        vals = [getattr(s, name) for s in snaps]
        return None if any(v is None for v in vals) else np.stack(vals)

    diag_keys = set().union(*(s.diagnostics.keys() for s in snaps)) if snaps else set()
    diagnostics = {k: np.array([s.diagnostics.get(k, np.nan) for s in snaps]) for k in diag_keys}
    robot = stack("robot")
    assert robot is not None
    return Estimate(
        timestamps=np.array(timestamps, dtype=float), robot=robot, update_seconds=seconds,
        robot_cov=stack("robot_cov"), cameras=stack("cameras"), cameras_cov=stack("cameras_cov"),
        beacons=stack("beacons"), beacons_cov=stack("beacons_cov"),
        range_calibration=stack("range_calibration"), odometry_scale=stack("odometry_scale"),
        camera_time_offset=stack("camera_time_offset"), diagnostics=diagnostics)
