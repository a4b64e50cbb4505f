"""Run one estimator on one recording and score it: the one run pipeline of slacbench.

:func:`run_estimator` is what ``slac run``, every sweep run (and so ``slac regress`` and
``slac report``) execute; it returns a :class:`~slacbench.eval.run_record.RunRecord`.

Seeds: a simulated source is generated with ``seed``; the estimator's Generator is seeded from
``SeedSequence([seed, ESTIMATOR_STREAM])`` so data and estimator randomness are independent but
both fixed by the one number.
"""

from __future__ import annotations

import dataclasses
import platform
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from slacbench.core.errors import InputError
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import Estimate, Estimator, OnlineEstimator
from slacbench.eval.memory import PeakMemory
from slacbench.eval.run_record import BoundStd, RunRecord, Scene
from slacbench.eval.trajectory import SE2, Alignment

if TYPE_CHECKING:  # the bound module imports gtsam; it is loaded when a bound is computed
    from slacbench.eval.bound import CramerRaoBound

#: Second entry of the estimator's seed sequence (keeps it apart from the simulator's streams).
ESTIMATOR_STREAM = 0x5EED

#: Information the Cramér-Rao bound of slacbench.eval.bound models. An estimator that also uses
#: anything else (a laser on a map, surveyed beacon positions) can legitimately beat that bound,
#: so its error/bound ratios would mislead and are left out (NaN).
BOUND_INFORMATION = frozenset({"odometry", "cameras", "ranges"})

#: Packages whose versions affect the numbers; recorded with every run.
VERSIONED_PACKAGES = ("slacbench", "numpy", "scipy", "gtsam", "filterpy", "opencv-python-headless",
                      "numba", "llvmlite")


class UnsupportedRun(InputError):
    """The estimator cannot use the recording (e.g. map-based MCL on a recording without a map).

    reason: the estimator's own words (``Estimator.supports``).
    """

    def __init__(self, estimator: str, recording: str, reason: str) -> None:
        super().__init__(f"estimator {estimator!r} cannot run on {recording!r}: {reason}")
        self.reason = reason


def bound_applies(estimator: Estimator) -> bool:  # type: ignore[type-arg]
    """True when the estimator uses only information the bound models (see BOUND_INFORMATION)."""
    return set(estimator.uses) <= BOUND_INFORMATION


def estimator_rng(seed: int) -> np.random.Generator:
    """The Generator an estimator gets for run ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([seed, ESTIMATOR_STREAM]))


def versions() -> dict[str, str]:
    """Versions of the packages that affect numbers (``missing`` for one not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in VERSIONED_PACKAGES:
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _compute_bound(recording: Recording) -> CramerRaoBound:
    from slacbench.eval.bound import compute_bound

    return compute_bound(recording)


def _calibrated_bound(recording: Recording, estimate: Estimate) -> CramerRaoBound | None:
    """The bound with the calibration states ``estimate`` estimates; None when it estimates
    none (:class:`~slacbench.eval.bound.BoundStates`)."""
    from slacbench.eval.bound import BoundStates, compute_bound

    states = BoundStates.of(estimate)
    return compute_bound(recording, states) if states.names else None


def _error_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".strip().replace("\n", " ")[:500]


def run_estimator(
    estimator: Estimator,  # type: ignore[type-arg]
    recording: Recording,
    seed: int,
    source: SourceSpec,
    *,
    with_bound: bool = True,
    bound_of: Callable[[Recording], CramerRaoBound] = _compute_bound,
    progress: Callable[[int, int], None] | None = None,
    alignment: Alignment = SE2,
) -> RunRecord:
    """Run ``estimator`` on ``recording`` with the Generator of ``seed``, score it, record it.

    source: the spec the recording was loaded from (kept in the record). with_bound: compute
    the Cramér-Rao bound where it applies (ground truth known, :func:`bound_applies`);
    bound_of: how to get the bound without calibration states (a sweep passes one cached per
    recording). An estimate that calibrates the wheels or the cameras' clocks (it has
    ``odometry_scale`` or ``camera_time_offset``) is scored against the bound with those
    states (:class:`~slacbench.eval.bound.BoundStates`), so its ratios compare it with an
    estimator of the same unknowns: that bound is computed here, never taken from
    ``bound_of`` (whose caches are keyed by the recording alone). A bound that cannot be
    computed is recorded as ``bound_error`` and the metrics stand without it. progress(done, total) is
    called after each update of an online estimator. alignment: the robot trajectory alignment
    of the ``robot_*_aligned_*`` metrics (:class:`~slacbench.eval.trajectory.Alignment`).
    The rise of resident memory during ``estimator.run`` is measured
    (:class:`~slacbench.eval.memory.PeakMemory`) and kept as the ``peak_memory_mb`` metric.
    Raises :class:`UnsupportedRun` when the estimator declines the recording and
    :class:`~slacbench.core.resources.ResourceError` when it would exceed the memory limit
    (:meth:`Estimator.check_resources`); the estimator's own errors propagate.
    """
    from slacbench.eval.score import score

    reason = estimator.supports(recording)
    if reason is not None:
        raise UnsupportedRun(estimator.name, recording.name, str(reason))
    estimator.check_resources(recording)  # before anything large is allocated
    online = estimator if isinstance(estimator, OnlineEstimator) else None
    if progress is not None and online is not None:
        online.progress = progress
    timings: dict[str, float] = {}
    memory = PeakMemory()
    t0 = time.perf_counter()
    try:
        with memory:
            estimate = estimator.run(recording, estimator_rng(seed))
    finally:
        if online is not None:
            online.progress = None
    timings["estimate"] = time.perf_counter() - t0
    applies = bound_applies(estimator)
    bound = None
    bound_error = ""
    if with_bound and applies and recording.ground_truth is not None:
        t0 = time.perf_counter()
        try:
            bound = _calibrated_bound(recording, estimate)
            if bound is None:
                bound = bound_of(recording)
        except (InputError, RuntimeError, np.linalg.LinAlgError) as exc:
            # the data leave the information singular (GTSAM raises RuntimeError for an
            # indeterminant system): the run's metrics stand without the bound; a bug propagates
            bound_error = _error_line(exc)
        timings["bound"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    metrics = score(recording, estimate, bound, alignment=alignment, peak_memory_mb=memory.peak_mb,
                    uses=estimator.uses)
    timings["score"] = time.perf_counter() - t0
    return RunRecord(
        estimator=estimator.name, config=dataclasses.asdict(estimator.config), seed=seed,
        source=source, estimate=estimate, scene=Scene.of(recording), metrics=metrics,
        bound_applies=applies, versions=versions(), timings=timings,
        bound=None if bound is None else BoundStd.of(bound), bound_error=bound_error,
        alignment=alignment.text)
