"""The run record: everything one estimator run on one recording produced, and its files.

A :class:`RunRecord` holds the estimate, the metrics, the estimator's resolved config, the
seed, the source spec, package versions, timings, whether the Cramér-Rao bound applies and
(where it was computed) the bound's standard deviations, plus the :class:`Scene`: what the
figures and output files need of the recording (truth, priors, camera geometry, the map), so
a saved record is read without the recording. :func:`slacbench.eval.pipeline.run_estimator`
makes one; ``slac run`` saves it beside its user-facing files, a sweep saves one per run it
keeps an estimate of, and the report draws its figures from loaded records.

On-disk format, version 1 (:data:`FORMAT_VERSION`) for planar cameras and version 2
(:data:`FORMAT_VERSION_6DOF`) for 6-DOF ones: a directory with two files.

``run.json``::

    {"format": "slacbench-run", "format_version": 1,
     "estimator": "sir", "config": {...resolved config...}, "seed": 0,
     "source": {"source": "paper-3cam", "label": "paper-3cam", "n_cameras": null, "set": {},
                "detections": "ideal", "window": null},
     "recording": "paper-3cam",
     "versions": {"python": "3.11.9", "numpy": "...", ...},
     "timings_s": {"estimate": 41.2, "bound": 0.6, "score": 0.01},
     "bound_applies": true, "bound_error": "", "alignment": "se2",
     "metrics": {"robot_ate_m": 0.103, "nees_beacons": "nan", ...},
     "beacon_ids": ["0", "1"], "room_m": [8.0, 6.0],
     "diagnostics": ["particles", "clouds", ...],
     "arrays": {"file": "run.npz", "sha256": "..."}}

Non-finite metrics are the strings ``"nan"``, ``"inf"`` and ``"-inf"``; ``room_m`` is
``[width, depth]`` or null; ``bound_error`` is the one-line error of a bound that could not be
computed (the metrics then have no bound ratios); ``alignment`` is the robot trajectory
alignment of the ``robot_*_aligned_*`` metrics (:class:`slacbench.eval.trajectory.Alignment`
text; ``se2`` when absent).

A record of 6-DOF cameras is version 2 and adds to ``run.json``::

     "camera_dof": 6, "point_height_m": 0.25,
     "lenses": [{"fx": 300.0, "fy": 302.0, "cx": 322.0, "cy": 238.0, "skew": 0.0,
                 "width": 640, "height": 480, "k1": -0.25, "k2": 0.06, "p1": 0.001,
                 "p2": -0.0005, "k3": 0.0}, ...]

(the lens of each camera, :class:`slacbench.core.models.LensIntrinsics`, and the height of the
robot's detected point above the floor, m); a planar record has none of the three keys. The
version tells a reader before it looks at the arrays whether it can read them: a reader of
planar records only refuses a 6-DOF one in one line naming both versions.

``run.npz`` (arrays; absent optional ones are simply missing): ``estimate.<field>`` for the
:class:`~slacbench.estimators.base.Estimate` fields (``timestamps`` (T,) s, ``robot`` (T, 3),
``update_seconds`` (T,) s, ``robot_cov``, ``cameras`` (T, n, d), ``cameras_cov``, ``beacons``
(T, m, 2), ``beacons_cov``, ``range_calibration`` (T, g, 2), ``odometry_scale`` (T, 2),
``camera_time_offset`` (T, n) s); ``diagnostics.<name>`` for each
name in ``diagnostics``; ``scene.<field>`` for the :class:`Scene` arrays; ``bound.<field>``
for the :class:`BoundStd` arrays. Robot poses and planar cameras (d = 3) are (x m, y m, yaw
rad); 6-DOF cameras (d = 6) are (x, y, z m, roll, pitch, yaw rad), z above the floor.

:meth:`RunRecord.save` writes ``run.npz`` and then ``run.json``, each under a temporary name
renamed into place; ``run.json`` carries the SHA-256 of ``run.npz``, so :meth:`RunRecord.load`
refuses a pair that does not belong together (a save interrupted between the two files).
A ``format_version`` this code does not know, or one that does not match the record's cameras,
is an error naming the versions.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slacbench.core.errors import InputError
from slacbench.core.models import LensIntrinsics
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceError, SourceSpec
from slacbench.estimators.base import Estimate

#: Version of the on-disk format :meth:`RunRecord.save` writes for planar cameras.
FORMAT_VERSION = 1
#: Version written for 6-DOF cameras (the lenses and the detected point's height added).
FORMAT_VERSION_6DOF = 2
#: Value of ``run.json``'s ``format`` key.
FORMAT_NAME = "slacbench-run"
RECORD_FILE = "run.json"
ARRAYS_FILE = "run.npz"

FloatArray = NDArray[np.float64]

_SCENE_ARRAYS = ("timestamps", "prior_cameras", "prior_camera_cov", "prior_beacons",
                 "camera_heights", "camera_half_fov")
_SCENE_OPTIONAL = ("truth_robot", "truth_cameras", "truth_beacons", "truth_range_calibration",
                   "map_image", "map_extent")
#: The fields of a :class:`LensIntrinsics`, in ``run.json``'s ``lenses`` entries.
_LENS_FIELDS = tuple(f.name for f in dataclasses.fields(LensIntrinsics))
_ESTIMATE_ARRAYS = ("timestamps", "robot", "update_seconds", "robot_cov", "cameras",
                    "cameras_cov", "beacons", "beacons_cov", "range_calibration",
                    "odometry_scale", "camera_time_offset")


class RunRecordError(InputError):
    """A saved run record is missing, malformed, incomplete or of an unknown format version."""


def _optional(value: Any) -> FloatArray | None:
    return None if value is None else np.asarray(value, dtype=float)


@dataclass(frozen=True)
class Scene:
    """What a run's figures and files need of its recording. T frames, n cameras, m beacons.

    name: the recording's name. timestamps ``(T,)`` s. camera_dim d: 3 for planar cameras
    ``[x, y, yaw]`` (m, rad), 6 for 6-DOF ones ``[x, y, z, roll, pitch, yaw]`` (m, rad; z above
    the floor). truth_robot ``(T, 3)``, truth_cameras ``(n, d)``, truth_beacons ``(m, 2)``,
    truth_range_calibration ``(g, 2)`` (scale, offset m): ground truth where known, else None.
    prior_cameras ``(n, d)`` and prior_camera_cov ``(n, d, d)``: the hand-measured cameras;
    prior_beacons ``(m, 2)``. Planar cameras: camera_heights ``(n,)`` m above the detected point;
    camera_half_fov ``(n,)`` rad, half the horizontal field of view. 6-DOF cameras: lenses, one
    per camera; point_height, the robot's detected point's height above the floor (m);
    camera_heights and camera_half_fov are empty (a 6-DOF camera's height is in its pose, its
    view is its lens's). beacon_ids: the beacons' names in the source data. room:
    ``(width, depth)`` m of a simulated room, else None. map_image ``(H, W)`` (1 occupied, 0.5
    unknown, 0 free, row 0 at the bottom) and map_extent ``(4,)`` ``(x_min, x_max, y_min,
    y_max)`` m, where there is a map.
    """

    name: str
    timestamps: FloatArray
    prior_cameras: FloatArray
    prior_camera_cov: FloatArray
    prior_beacons: FloatArray
    camera_heights: FloatArray
    camera_half_fov: FloatArray
    truth_robot: FloatArray | None = None
    truth_cameras: FloatArray | None = None
    truth_beacons: FloatArray | None = None
    truth_range_calibration: FloatArray | None = None
    beacon_ids: tuple[str, ...] = ()
    room: tuple[float, float] | None = None
    map_image: FloatArray | None = None
    map_extent: FloatArray | None = None
    camera_dim: int = 3
    lenses: tuple[LensIntrinsics, ...] = ()
    point_height: float | None = None

    def __post_init__(self) -> None:
        self._check_camera_model()
        for name in _SCENE_ARRAYS:
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        for name in _SCENE_OPTIONAL:
            object.__setattr__(self, name, _optional(getattr(self, name)))
        if self.timestamps.ndim != 1:
            raise RunRecordError(f"scene timestamps has shape {self.timestamps.shape}, "
                                 "expected (T,)")
        t = self.timestamps.shape[0]
        d = self.camera_dim
        n = self.prior_cameras.shape[0] if self.prior_cameras.ndim == 2 else -1
        # 6-DOF cameras carry their heights in their poses and their views in their lenses.
        per_camera = n if d == 3 else 0
        checks = [("prior_cameras", self.prior_cameras, (n, d)),
                  ("prior_camera_cov", self.prior_camera_cov, (n, d, d)),
                  ("camera_heights", self.camera_heights, (per_camera,)),
                  ("camera_half_fov", self.camera_half_fov, (per_camera,))]
        if d == 6 and len(self.lenses) != n:
            raise RunRecordError(f"scene has {len(self.lenses)} lenses for {n} 6-DOF cameras")
        if self.truth_robot is not None:
            checks.append(("truth_robot", self.truth_robot, (t, 3)))
        if self.truth_cameras is not None:
            checks.append(("truth_cameras", self.truth_cameras, (n, d)))
        if self.map_extent is not None:
            checks.append(("map_extent", self.map_extent, (4,)))
        for name, arr, shape in checks:
            if arr.shape != shape:
                raise RunRecordError(f"scene {name} has shape {arr.shape}, expected {shape}")
        if self.prior_beacons.ndim != 2 or self.prior_beacons.shape[1:] != (2,):
            raise RunRecordError(f"scene prior_beacons has shape {self.prior_beacons.shape}, "
                                 "expected (m, 2)")
        if (self.map_image is None) != (self.map_extent is None):
            raise RunRecordError("scene map_image and map_extent go together")
        object.__setattr__(self, "beacon_ids", tuple(str(b) for b in self.beacon_ids))
        if self.room is not None:
            object.__setattr__(self, "room", (float(self.room[0]), float(self.room[1])))

    def _check_camera_model(self) -> None:
        if isinstance(self.camera_dim, bool) or self.camera_dim not in (3, 6):
            raise RunRecordError(f"scene camera_dim must be 3 (planar cameras) or 6 (6-DOF "
                                 f"cameras), got {self.camera_dim!r}")
        object.__setattr__(self, "lenses", tuple(self.lenses))
        if self.camera_dim == 3:
            if self.lenses or self.point_height is not None:
                raise RunRecordError("scene lenses and point_height describe 6-DOF cameras; a "
                                     "planar scene has camera_heights and camera_half_fov")
            return
        for k, lens in enumerate(self.lenses):
            if not isinstance(lens, LensIntrinsics):
                raise RunRecordError(f"scene lens {k} must be LensIntrinsics, got "
                                     f"{type(lens).__name__}")
        height = self.point_height
        if (isinstance(height, bool) or not isinstance(height, (int, float, np.floating))
                or not math.isfinite(height)):
            raise RunRecordError(f"a scene of 6-DOF cameras needs point_height, the detected "
                                 f"point's height above the floor (m), got {height!r}")
        object.__setattr__(self, "point_height", float(height))

    @classmethod
    def of(cls, recording: Recording) -> Scene:
        """The scene of a recording."""
        n = recording.n_cameras
        six_dof = recording.camera_dim == 6
        heights = np.zeros(0 if six_dof else n)
        half_fov = np.zeros(0 if six_dof else n)
        lenses: tuple[LensIntrinsics, ...] = ()
        point_height = None
        if recording.cameras is not None and six_dof:
            lenses = recording.cameras.lenses
            point_height = recording.cameras.point_height
        elif recording.cameras is not None:
            heights = np.asarray(recording.cameras.heights, dtype=float)
            half_fov = np.array([math.atan2(i.width / 2.0, i.f)
                                 for i in recording.cameras.intrinsics])
        gt = recording.ground_truth
        meta = dict(recording.metadata)
        room = ((float(meta["room_width"]), float(meta["room_depth"]))
                if "room_width" in meta and "room_depth" in meta else None)
        occupancy = recording.occupancy
        return cls(
            name=recording.name, timestamps=np.asarray(recording.timestamps),
            prior_cameras=np.asarray(recording.prior.camera_mean),
            prior_camera_cov=np.asarray(recording.prior.camera_cov),
            prior_beacons=np.asarray(recording.prior.beacon_mean),
            camera_heights=heights, camera_half_fov=half_fov,
            truth_robot=None if gt is None else _optional(gt.robot),
            truth_cameras=None if gt is None else _optional(gt.cameras),
            truth_beacons=None if gt is None else _optional(gt.beacons),
            truth_range_calibration=None if gt is None else _optional(gt.range_calibration),
            beacon_ids=tuple(recording.ranges.beacon_ids) if recording.ranges is not None else (),
            room=room,
            map_image=None if occupancy is None else occupancy.occupied_image(),
            map_extent=None if occupancy is None else np.asarray(occupancy.extent(), dtype=float),
            camera_dim=recording.camera_dim, lenses=lenses, point_height=point_height)


@dataclass(frozen=True)
class BoundStd:
    """Standard deviations of the Cramér-Rao bound, the part of it figures draw.

    camera ``(n, d)`` and camera_per_update ``(T, n, d)``: over each camera's parameters, x, y
    (m) and yaw (rad) for planar cameras, x, y, z (m), roll, pitch, yaw (rad) for 6-DOF ones;
    robot ``(T, 3)``: the smoothing bound of x, y (m) and yaw (rad); beacon ``(m, 2)`` m.
    """

    camera: FloatArray
    camera_per_update: FloatArray
    robot: FloatArray
    beacon: FloatArray

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, np.asarray(getattr(self, f.name), dtype=float))
        if self.camera_per_update.ndim != 3 or self.camera_per_update.shape[1:] != \
                self.camera.shape:
            raise RunRecordError(f"bound camera_per_update has shape "
                                 f"{self.camera_per_update.shape}, expected (T, "
                                 f"{', '.join(str(s) for s in self.camera.shape)})")

    @classmethod
    def of(cls, bound: Any) -> BoundStd:
        """From a :class:`slacbench.eval.bound.CramerRaoBound`."""
        return cls(camera=bound.camera_std, camera_per_update=bound.camera_std_per_update,
                   robot=bound.robot_std, beacon=bound.beacon_std)


@dataclass(frozen=True)
class RunRecord:
    """One estimator run on one recording. See the module docstring for the files.

    estimator: registered name; config: its resolved config (JSON-ready values); seed: the run's
    seed (data and estimator); source: what was read; estimate and scene: the arrays; metrics:
    :func:`slacbench.eval.score.score`'s flat dict (NaN where a metric does not apply);
    bound_applies: whether the estimator uses only information the bound models; bound: its
    standard deviations when it was computed; bound_error: why it could not be, else "";
    timings: seconds by step (``estimate``, ``bound``, ``score``); versions: package versions;
    alignment: how the robot trajectory was aligned for its ``_aligned`` metrics (``se2``,
    ``sim2``, ``origin``, ``none``, ``se2:N`` / ``sim2:N``).
    """

    estimator: str
    config: Mapping[str, Any]
    seed: int
    source: SourceSpec
    estimate: Estimate
    scene: Scene
    metrics: Mapping[str, float]
    bound_applies: bool
    versions: Mapping[str, str]
    timings: Mapping[str, float] = field(default_factory=dict)
    bound: BoundStd | None = None
    bound_error: str = ""
    alignment: str = "se2"

    def __post_init__(self) -> None:
        if not self.estimator:
            raise RunRecordError("a run record needs the estimator's name")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise RunRecordError(f"run record seed must be an integer, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        t = np.asarray(self.estimate.timestamps).shape[0]
        if t != self.scene.timestamps.shape[0]:
            raise RunRecordError(f"estimate has {t} frames, the scene "
                                 f"{self.scene.timestamps.shape[0]}")
        object.__setattr__(self, "metrics", {str(k): float(v) for k, v in self.metrics.items()})
        object.__setattr__(self, "timings", {str(k): float(v) for k, v in self.timings.items()})
        object.__setattr__(self, "versions", {str(k): str(v) for k, v in self.versions.items()})
        object.__setattr__(self, "config", _jsonable(dict(self.config)))

    @property
    def wall_seconds(self) -> float:
        """Wall time of the estimator's run (s)."""
        return self.timings.get("estimate", math.nan)

    @property
    def n_frames(self) -> int:
        return int(self.scene.timestamps.shape[0])

    @property
    def duration_s(self) -> float:
        """Duration of the recording (s)."""
        t = self.scene.timestamps
        return float(t[-1] - t[0])

    # -- files ------------------------------------------------------------------------------

    def save(self, directory: str | Path) -> Path:
        """Write ``run.npz`` and ``run.json`` into ``directory`` (created); return it."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        arrays = self._arrays()
        tmp = out / f".{ARRAYS_FILE}.tmp{os.getpid()}.npz"
        np.savez_compressed(tmp, **arrays)  # type: ignore[arg-type]
        digest = _sha256(tmp)
        os.replace(tmp, out / ARRAYS_FILE)
        six_dof = self.scene.camera_dim == 6
        doc: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION_6DOF if six_dof else FORMAT_VERSION,
            "estimator": self.estimator, "config": self.config, "seed": self.seed,
            "source": self.source.to_dict(), "recording": self.scene.name,
            "versions": dict(self.versions), "timings_s": dict(self.timings),
            "bound_applies": self.bound_applies, "bound_error": self.bound_error,
            "alignment": self.alignment,
            "metrics": {k: _metric_json(v) for k, v in sorted(self.metrics.items())},
            "beacon_ids": list(self.scene.beacon_ids),
            "room_m": None if self.scene.room is None else list(self.scene.room),
            "diagnostics": sorted(self.estimate.diagnostics),
            "arrays": {"file": ARRAYS_FILE, "sha256": digest},
        }
        if six_dof:
            doc["camera_dof"] = 6
            doc["point_height_m"] = self.scene.point_height
            doc["lenses"] = [_jsonable(dataclasses.asdict(lens)) for lens in self.scene.lenses]
        text = json.dumps(doc, indent=1, default=str) + "\n"
        tmp_json = out / f".{RECORD_FILE}.tmp{os.getpid()}"
        tmp_json.write_text(text)
        os.replace(tmp_json, out / RECORD_FILE)
        return out

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {}
        for name in _ESTIMATE_ARRAYS:
            v = getattr(self.estimate, name)
            if v is not None:
                arrays[f"estimate.{name}"] = np.asarray(v)
        for name, v in self.estimate.diagnostics.items():
            arrays[f"diagnostics.{name}"] = np.asarray(v)
        for f in dataclasses.fields(Scene):
            v = getattr(self.scene, f.name)
            if isinstance(v, np.ndarray):
                arrays[f"scene.{f.name}"] = v
        if self.bound is not None:
            for f in dataclasses.fields(BoundStd):
                arrays[f"bound.{f.name}"] = getattr(self.bound, f.name)
        return arrays

    @classmethod
    def load(cls, directory: str | Path) -> RunRecord:
        """Read a record :meth:`save` wrote; any problem is a :class:`RunRecordError`."""
        d = Path(directory)
        path = d / RECORD_FILE
        if not path.is_file():
            raise RunRecordError(f"no run record in {str(d)!r} (no {RECORD_FILE})")
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunRecordError(f"cannot read {path}: {exc}") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
            raise RunRecordError(f"{path} is not a slacbench run record")
        _check_version(path, doc)
        try:
            arrays_doc = doc["arrays"]
            npz_path = d / str(arrays_doc["file"])
            if not npz_path.is_file():
                raise RunRecordError(f"{path}: its arrays {npz_path.name} are missing")
            if _sha256(npz_path) != arrays_doc["sha256"]:
                raise RunRecordError(f"{path}: {npz_path.name} does not belong to it (a save "
                                     "was interrupted); run again")
            with np.load(npz_path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            return cls._from(doc, arrays)
        except RunRecordError:
            raise
        except (SourceError, InputError) as exc:  # a source spec or a lens of the record
            raise RunRecordError(f"{path}: {exc}") from None
        except (KeyError, TypeError, ValueError, OSError) as exc:
            raise RunRecordError(f"malformed run record {path}: {exc!r}") from None

    @classmethod
    def _from(cls, doc: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> RunRecord:
        def part(prefix: str) -> dict[str, np.ndarray]:
            return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}

        est = part("estimate.")
        diagnostics = part("diagnostics.")
        missing = set(doc.get("diagnostics", [])) - set(diagnostics)
        if missing:
            raise RunRecordError(f"run record lacks diagnostics {', '.join(sorted(missing))}")
        estimate = Estimate(**{k: est[k] for k in _ESTIMATE_ARRAYS if k in est},
                            diagnostics=diagnostics)
        room = doc.get("room_m")
        six_dof = doc["format_version"] == FORMAT_VERSION_6DOF
        lenses = tuple(_lens(entry) for entry in doc["lenses"]) if six_dof else ()
        scene = Scene(name=str(doc.get("recording", "")),
                      beacon_ids=tuple(doc.get("beacon_ids", ())),
                      room=None if room is None else (room[0], room[1]),
                      camera_dim=6 if six_dof else 3, lenses=lenses,
                      point_height=doc["point_height_m"] if six_dof else None,
                      **part("scene."))  # type: ignore[arg-type]
        b = part("bound.")
        bound = BoundStd(**b) if b else None
        return cls(
            estimator=str(doc["estimator"]), config=dict(doc.get("config", {})),
            seed=int(doc["seed"]), source=SourceSpec.from_dict(doc["source"]),
            estimate=estimate, scene=scene,
            metrics={str(k): _metric_value(v) for k, v in dict(doc["metrics"]).items()},
            bound_applies=bool(doc["bound_applies"]), versions=dict(doc.get("versions", {})),
            timings=dict(doc.get("timings_s", {})), bound=bound,
            bound_error=str(doc.get("bound_error", "")),
            alignment=str(doc.get("alignment", "se2")))


def _check_version(path: Path, doc: Mapping[str, Any]) -> None:
    """Refuse a format version this code does not read, or one its cameras do not match."""
    version = doc.get("format_version")
    if isinstance(version, bool) or version not in (FORMAT_VERSION, FORMAT_VERSION_6DOF):
        raise RunRecordError(f"{path} has format_version {version!r}; this slacbench reads "
                             f"versions {FORMAT_VERSION} (planar cameras) and "
                             f"{FORMAT_VERSION_6DOF} (6-DOF cameras)")
    dof = doc.get("camera_dof", 3)
    if (version == FORMAT_VERSION_6DOF) != (dof == 6) or dof not in (3, 6):
        raise RunRecordError(f"{path} has format_version {version!r} with camera_dof {dof!r}; "
                             f"version {FORMAT_VERSION} holds planar cameras, version "
                             f"{FORMAT_VERSION_6DOF} 6-DOF ones (camera_dof 6)")


def _lens(entry: Any) -> LensIntrinsics:
    if not isinstance(entry, Mapping) or set(entry) != set(_LENS_FIELDS):
        raise ValueError(f"a lens entry must have exactly the keys {', '.join(_LENS_FIELDS)}, "
                         f"got {entry!r}")
    return LensIntrinsics(**entry)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _metric_json(v: float) -> float | str:
    # JSON has no NaN or infinity; the strings keep inf apart from nan
    return v if math.isfinite(v) else str(v)


def _metric_value(v: Any) -> float:
    if isinstance(v, str) and v not in ("nan", "inf", "-inf"):
        raise ValueError(f"metric value {v!r} is not a number")
    return float(v)


def _jsonable(value: Any) -> Any:
    """Plain JSON-ready values (tuples become lists, numpy scalars numbers)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value
