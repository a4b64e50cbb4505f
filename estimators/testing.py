"""The public conformance suite: checks every estimator, built-in or plugin, must pass.

Plugin authors run it on their own class::

    from slacbench.estimators.testing import check_estimator
    check_estimator(MyFilterEstimator)

or, in pytest, one test per check::

    @pytest.mark.parametrize("check", estimator_checks(MyFilterEstimator), ids=lambda c: c.name)
    def test_conformance(check):
        check()

Checks: the config is a frozen dataclass and the estimator builds from defaults; ``__init__``
stores only the config; ``run`` returns an Estimate whose timestamps and shapes match the
recording; values are finite; covariances are symmetric positive semi-definite; the same seed
gives the same output; inputs (recording arrays, the caller's Generator apart from its use,
numpy's global random state) are not touched; the estimator pickles and the copy gives the same
result. A check that an estimator knowingly fails is declared with a reason in
``expected_failures``, never skipped by name inside the suite.
"""

from __future__ import annotations

import dataclasses
import pickle
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from slacbench.core.recording import Recording, load_recording
from slacbench.estimators.base import Estimate, Estimator


class ConformanceError(AssertionError):
    """An estimator failed a conformance check."""


@dataclass(frozen=True)
class Check:
    """One named check bound to an estimator class, callable with no arguments."""

    name: str
    estimator: type[Estimator]  # type: ignore[type-arg]
    func: Callable[[type[Estimator], Recording], None]  # type: ignore[type-arg]
    recording: Callable[[], Recording]

    def __call__(self) -> None:
        self.func(self.estimator, self.recording())


# ----------------------------------------------------------------------------------------------
# Small recordings the checks run on
# ----------------------------------------------------------------------------------------------


#: The recordings the checks run on, shipped with the package (regenerated from the simulator
#: by ``python -m slacbench.datasets.conformance_data estimators/conformance``).
RECORDINGS_DIR = Path(__file__).with_name("conformance")


@cache
def camera_recording() -> Recording:
    """40 frames of the ``tiny-2cam`` scenario, seed 7: two cameras, laser scans and the map."""
    return load_recording(RECORDINGS_DIR / "camera")


@cache
def range_recording() -> Recording:
    """60 frames of the range-only ``beacons-4`` scenario, seed 7: four beacons, one unknown
    range scale/offset, no cameras."""
    return load_recording(RECORDINGS_DIR / "range")


@cache
def camera6_recording() -> Recording:
    """15 frames of the ``ceiling-4cam`` scenario's first two cameras, seed 7: 6-DOF ceiling
    cameras pitched down through distorting lenses, laser scans and the map."""
    return load_recording(RECORDINGS_DIR / "camera6")


def candidate_recordings() -> list[Callable[[], Recording]]:
    """Recordings tried in turn; an estimator is checked on every one it supports."""
    return [camera_recording, range_recording, camera6_recording]


def _supported(cls: type[Estimator]) -> list[Callable[[], Recording]]:  # type: ignore[type-arg]
    out = []
    for make in candidate_recordings():
        if cls().supports(make()) is None:
            out.append(make)
    return out


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------


def _fail(cls: type, message: str) -> None:
    raise ConformanceError(f"{cls.__name__}: {message}")


def _rng() -> np.random.Generator:
    return np.random.default_rng(20240601)


def _arrays(obj: Any, prefix: str = "") -> Iterator[tuple[str, np.ndarray]]:
    """All numpy arrays reachable through dataclass fields, with dotted names."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            yield from _arrays(getattr(obj, f.name), f"{prefix}{f.name}.")
    elif isinstance(obj, np.ndarray):
        yield prefix.rstrip("."), obj
    elif isinstance(obj, Mapping):
        for k, v in obj.items():
            yield from _arrays(v, f"{prefix}{k}.")


def _same_estimate(a: Estimate, b: Estimate) -> str | None:
    """None if two estimates agree in every array except wall times, else the first difference."""
    skip = {"update_seconds"}
    da = dict(_arrays(a))
    db = dict(_arrays(b))
    if set(da) != set(db):
        return f"different fields: {sorted(set(da) ^ set(db))}"
    for name, arr in da.items():
        if name in skip or name.startswith("diagnostics.") and "seconds" in name:
            continue
        other = db[name]
        if arr.shape != other.shape or not np.array_equal(arr, other, equal_nan=True):
            return f"{name} differs"
    return None


_REFERENCE_RUNS: dict[tuple[type, int], Estimate] = {}


def _run(cls: type[Estimator], rec: Recording, fresh: bool = False) -> Estimate:  # type: ignore[type-arg]
    """The default-config run on rec with the suite's seed; reused across checks unless fresh."""
    key = (cls, id(rec))
    if not fresh and key in _REFERENCE_RUNS:
        return _REFERENCE_RUNS[key]
    est = cls().run(rec, _rng())
    if not isinstance(est, Estimate):
        _fail(cls, f"run() returned {type(est).__name__}, not Estimate")
    if not fresh:
        _REFERENCE_RUNS[key] = est
    return est


# ----------------------------------------------------------------------------------------------
# The checks
# ----------------------------------------------------------------------------------------------


def check_builds_from_defaults(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """The class has a registry name, a frozen dataclass config and builds with no arguments."""
    if not isinstance(getattr(cls, "name", None), str) or not cls.name:
        _fail(cls, "needs a class attribute `name` (its registry name)")
    cfg_type = getattr(cls, "config_type", None)
    if not (isinstance(cfg_type, type) and dataclasses.is_dataclass(cfg_type)):
        _fail(cls, "config_type must be a dataclass")
    assert cfg_type is not None
    params = cfg_type.__dataclass_params__  # type: ignore[attr-defined]
    if not params.frozen:
        _fail(cls, "config_type must be a frozen dataclass")
    est = cls()
    if not isinstance(est.config, cfg_type):
        _fail(cls, "default instance must hold a config_type instance as .config")
    dataclasses.asdict(est.config)  # the results table records asdict(config)
    repr(est)


def check_init_stores_only_config(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """``__init__`` stores parameters only: learned state is created by ``run``."""
    est = cls()
    extra = set(vars(est)) - {"config"}
    if extra:
        _fail(cls, f"__init__ sets attributes besides config: {sorted(extra)}")


def check_output_shapes(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """Timestamps equal the recording's; every array has the documented shape and is finite."""
    est = _run(cls, rec)
    n_frames, n, m, d = rec.n_frames, rec.n_cameras, rec.n_beacons, rec.camera_dim
    if not np.array_equal(est.timestamps, rec.timestamps):
        _fail(cls, "estimate timestamps differ from the recording's")
    want = {"robot": (n_frames, 3), "update_seconds": (n_frames,),
            "robot_cov": (n_frames, 3, 3), "cameras": (n_frames, n, d),
            "cameras_cov": (n_frames, n, d, d), "beacons": (n_frames, m, 2),
            "beacons_cov": (n_frames, m, 2, 2), "odometry_scale": (n_frames, 2),
            "camera_time_offset": (n_frames, n)}
    for name, shape in want.items():
        value = getattr(est, name)
        if value is None:
            continue
        if value.shape != shape:
            _fail(cls, f"{name} has shape {value.shape}, expected {shape}")
        if not np.all(np.isfinite(value)):
            _fail(cls, f"{name} has NaN or infinite values")
    if n and rec.cameras is not None and "cameras" in cls.uses and est.cameras is None:
        _fail(cls, "uses cameras but returns no camera estimates")
    if m and "ranges" in cls.uses and est.beacons is None:
        _fail(cls, "uses ranges but returns no beacon estimates")
    if est.range_calibration is not None:
        g = rec.ranges.calibration_groups if rec.ranges is not None else 0
        if est.range_calibration.shape != (n_frames, g, 2):
            _fail(cls, f"range_calibration has shape {est.range_calibration.shape}")
    if np.any(est.update_seconds < 0):
        _fail(cls, "update_seconds must be non-negative")
    # The yaw is the last number of a pose: [x, y, yaw] or [x, y, z, roll, pitch, yaw].
    for name in ("robot", "cameras"):
        value = getattr(est, name)
        if value is not None and np.any(np.abs(value[..., -1]) > np.pi + 1e-9):
            _fail(cls, f"{name} yaw must be wrapped to [-pi, pi]")
    if d == 6 and est.cameras is not None:
        if np.any(np.abs(est.cameras[..., 3]) > np.pi + 1e-9):
            _fail(cls, "cameras roll must be wrapped to [-pi, pi]")
        if np.any(np.abs(est.cameras[..., 4]) > 0.5 * np.pi + 1e-9):
            _fail(cls, "cameras pitch must lie within [-pi/2, pi/2]")


def check_covariances_psd(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """Every covariance the estimate gives is symmetric positive semi-definite."""
    est = _run(cls, rec)
    for name in ("robot_cov", "cameras_cov", "beacons_cov"):
        cov = getattr(est, name)
        if cov is None:
            continue
        if not np.allclose(cov, np.swapaxes(cov, -1, -2), atol=1e-9, rtol=1e-6):
            _fail(cls, f"{name} is not symmetric")
        sym = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        eig = np.linalg.eigvalsh(sym)
        scale = np.maximum(np.abs(eig).max(axis=-1, keepdims=True), 1e-12)
        if np.any(eig < -1e-9 * scale - 1e-12):
            _fail(cls, f"{name} is not positive semi-definite (min eigenvalue {eig.min():.3g})")


def check_deterministic(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """The same seed gives the same output, and the global numpy random state is not used."""
    a = _run(cls, rec)
    state: Any = np.random.get_state()  # noqa: NPY002 -- detecting use of the legacy global state
    b = _run(cls, rec, fresh=True)
    after: Any = np.random.get_state()  # noqa: NPY002
    same_state = (state[0] == after[0] and np.array_equal(state[1], after[1])
                  and tuple(state[2:]) == tuple(after[2:]))
    if not same_state:
        _fail(cls, "run() used numpy's global random state; take randomness from rng only")
    diff = _same_estimate(a, b)
    if diff:
        _fail(cls, f"same seed gave different output: {diff}")


@dataclass(frozen=True)
class _CloneRun:
    """A pickled copy of the default estimator run on a writable copy of a recording: the run
    :func:`check_inputs_unchanged` and :func:`check_picklable` both judge (one run, not two)."""

    estimate: Estimate
    modified: tuple[str, ...]  # the recording's arrays the run changed in place
    clone_differs: bool


_CLONE_RUNS: dict[tuple[type, int], _CloneRun] = {}


def _clone_run(cls: type[Estimator], rec: Recording) -> _CloneRun:  # type: ignore[type-arg]
    key = (cls, id(rec))
    if key not in _CLONE_RUNS:
        est = cls()
        clone = pickle.loads(pickle.dumps(est))
        writable = _writable_copy(rec)
        before = {k: v.copy() for k, v in _arrays(writable)}
        estimate = clone.run(writable, _rng())
        modified = tuple(name for name, arr in _arrays(writable)
                         if not np.array_equal(arr, before[name], equal_nan=True))
        _CLONE_RUNS[key] = _CloneRun(estimate, modified,
                                     type(clone) is not cls or clone.config != est.config)
    return _CLONE_RUNS[key]


def check_inputs_unchanged(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """run() leaves the recording (and every array in it) exactly as it was."""
    run = _clone_run(cls, rec)
    if run.modified:
        _fail(cls, f"run() modified the recording's {run.modified[0]}")


def _writable_copy(rec: Recording) -> Recording:
    """The same recording with writable array copies, so an in-place change is not blocked
    by numpy's read-only flag but caught by comparison."""
    def thaw(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            changes = {f.name: thaw(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
            clone = dataclasses.replace(obj, **changes)
            for f in dataclasses.fields(clone):
                value = getattr(clone, f.name)
                if isinstance(value, np.ndarray) and not value.flags.writeable:
                    copy = value.copy()
                    object.__setattr__(clone, f.name, copy)
            return clone
        return obj

    result: Recording = thaw(rec)
    return result


def check_picklable(cls: type[Estimator], rec: Recording) -> None:  # type: ignore[type-arg]
    """The estimator survives pickling (process pools and Dask ship it) and still agrees."""
    run = _clone_run(cls, rec)
    if run.clone_differs:
        _fail(cls, "pickled copy differs")
    diff = _same_estimate(_run(cls, rec), run.estimate)
    if diff:
        _fail(cls, f"pickled copy gives different output: {diff}")


ALL_CHECKS: tuple[Callable[[type[Estimator], Recording], None], ...] = (  # type: ignore[type-arg]
    check_builds_from_defaults, check_init_stores_only_config, check_output_shapes,
    check_covariances_psd, check_deterministic, check_inputs_unchanged, check_picklable,
)


def estimator_checks(
    cls: type[Estimator],  # type: ignore[type-arg]
    recordings: list[Callable[[], Recording]] | None = None,
    expected_failures: Mapping[str, str] | None = None,
) -> list[Check]:
    """The checks for one estimator class, one per (check, supported recording).

    ``expected_failures`` maps a check name to the reason it is known to fail; those checks
    are returned wrapped so that they must fail (pytest callers can mark them xfail).
    """
    recs = recordings if recordings is not None else _supported(cls)
    if not recs:
        raise ConformanceError(f"{cls.__name__}: supports none of the conformance recordings")
    checks = []
    for make in recs:
        for func in ALL_CHECKS:
            label = f"{func.__name__}[{make.__name__}]"
            checks.append(Check(label, cls, func, make))
    known = dict(expected_failures or {})
    unknown = set(known) - {f.__name__ for f in ALL_CHECKS}
    if unknown:
        raise ConformanceError(f"expected_failures names unknown checks: {sorted(unknown)}")
    return checks


def check_estimator(
    cls_or_instance: type[Estimator] | Estimator,  # type: ignore[type-arg]
    recording: Recording | None = None,
    expected_failures: Mapping[str, str] | None = None,
) -> None:
    """Run every check; raise :class:`ConformanceError` on the first unexpected result."""
    cls = cls_or_instance if isinstance(cls_or_instance, type) else type(cls_or_instance)
    recs = None if recording is None else [lambda: recording]
    known = dict(expected_failures or {})
    for check in estimator_checks(cls, recs, known):
        base = check.func.__name__
        if base in known:
            try:
                check()
            except ConformanceError:
                continue
            raise ConformanceError(f"{cls.__name__}: {base} passed but is declared failing "
                                   f"({known[base]})")
        check()
