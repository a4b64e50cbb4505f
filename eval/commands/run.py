"""``slac run SOURCE --estimator NAME``: run one estimator, print and write its metrics.

Progress goes to stderr: a tqdm bar on a terminal, otherwise (a log file, a CI job) a plain
line every few seconds; the Cramér-Rao bound computation says when it starts and how long it
took. The metrics go to stdout, grouped by what they describe; a group none of whose metrics
has a value (the camera group of a recording without cameras) is left out.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from slacbench.core.errors import InputError
from slacbench.core.notice import SLOW_STEP_S, SlowStepNotice, announce_if_slow
from slacbench.datasets.sources import IMAGES_SUFFIX, SourceSpec
from slacbench.eval import metric_catalogue
from slacbench.eval.commands import EXIT_OK, seed_value
from slacbench.eval.trajectory import Alignment

if TYPE_CHECKING:
    from slacbench.core.recording import Recording
    from slacbench.eval.bound import CramerRaoBound


def parse_scenario_edits(pairs: list[str]) -> dict[str, Any]:
    """``["people.count=1", "clocks.offset_s=0.1"]`` -> ``{"people.count": 1, ...}``: each value
    read as a TOML value (a number, boolean or list), else kept as text."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or key.count(".") != 1 or not all(key.split(".")):
            raise InputError(f"--scenario expects section.key=value, got {pair!r}")
        try:
            value: Any = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        except RecursionError:  # tomllib recurses once per nested array
            raise InputError(f"--scenario {key.strip()}: the value is nested too deeply") from None
        out[key.strip()] = value
    return out


def parse_settings(pairs: list[str]) -> dict[str, str]:
    """``["a=1", "b=x"]`` -> ``{"a": "1", "b": "x"}``; a pair without '=' is an error."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set expects key=value, got {pair!r}")
        out[key.strip()] = value.strip()
    return out


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "run", help="run one estimator on a scenario, recording or data set",
        description="Run an estimator and write metrics.json, estimate_tum.txt, "
                    "groundtruth_tum.txt, cameras.json, run.png and the run record "
                    "(run.json + run.npz) into --out, replacing the folder of an earlier run "
                    "whole; an existing folder holding other files is refused.")
    p.add_argument("source", help="scenario name or TOML (suffix +images: detections from "
                                  "rendered images), recording directory, or data set name")
    p.add_argument("--estimator", "-e", required=True, help="registered estimator name")
    p.add_argument("--seed", type=seed_value, default=0,
                   help="seed of simulation and estimator (a non-negative integer)")
    p.add_argument("--out", required=True,
                   help="output directory: new, empty, or an earlier run's (replaced whole)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="override an estimator config field (repeatable)")
    p.add_argument("--scenario", dest="scenario_edits", action="append", default=[],
                   metavar="SECTION.KEY=VALUE",
                   help="edit a simulated source's scenario, as a sweep study's set does, e.g. "
                        "people.count=1, bump.translation_m=0.1, clocks.offset_s=0.1 "
                        "(repeatable)")
    p.add_argument("--no-bound", action="store_true", help="skip the Cramér-Rao bound")
    p.add_argument("--alignment", default="se2", metavar="KIND",
                   help="robot trajectory alignment of the *_aligned metrics: se2 (default, least "
                        "squares), sim2 (with scale), origin (first pose), none; se2:N / sim2:N "
                        "fit on the first N poses")
    p.add_argument("--no-plot", action="store_true", help="skip run.png")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress output (the metrics are still printed)")
    p.set_defaults(func=run)


#: Metrics printed on the terminal, by group (all of them go to metrics.json). Per-sensor
#: patterns (``camera{k}_...``) stand for every camera, beacon or calibration group present.
SUMMARY: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("robot", ("robot_ate_m", "robot_ate_aligned_m", "robot_heading_rmse_deg",
               "robot_ate_over_bound", "robot_ate_aligned_over_bound")),
    ("cameras", ("camera_trans_err_m", "camera_yaw_err_deg", "camera_rot_err_deg",
                 "camera_trans_err_aligned_m", "camera_yaw_err_aligned_deg",
                 "camera_rot_err_aligned_deg", "camera_trans_err_over_bound",
                 "camera_yaw_err_over_bound", "camera_rot_err_over_bound",
                 "camera_trans_err_aligned_over_bound", "camera_yaw_err_aligned_over_bound",
                 "camera_rot_err_aligned_over_bound", "camera{k}_trans_err_m",
                 "camera{k}_yaw_err_deg", "camera{k}_rot_err_deg", "camera{k}_trans_err_over_bound",
                 "camera{k}_yaw_err_over_bound", "camera{k}_rot_err_over_bound",
                 "convergence_update")),
    ("beacons", ("beacon_trans_err_m", "beacon_trans_err_aligned_m",
                 "beacon_trans_err_over_bound", "beacon{j}_trans_err_m",
                 "beacon{j}_trans_err_aligned_m", "beacon{j}_trans_err_over_bound")),
    ("range calibration", ("calibration{g}_scale_err", "calibration{g}_offset_err_m",
                           "calibration{g}_scale_err_over_bound",
                           "calibration{g}_offset_err_over_bound")),
    ("consistency", ("nees_robot", "nees_cameras", "nees_cameras6", "nees_beacons")),
    ("faults", ("camera_worst_err_over_bound", "camera_worst_err_aligned_over_bound",
                "camera_recovery_updates", "camera_recovered", "camera{k}_recovery_updates",
                "camera{k}_recovered", "camera_recovery_updates_aligned",
                "camera_recovered_aligned", "camera{k}_recovery_updates_aligned",
                "camera{k}_recovered_aligned", "robot_recovery_updates", "robot_recovered",
                "odometry_trans_scale_err", "odometry_trans_scale_bound",
                "odometry_trans_scale_err_over_bound", "odometry_rot_scale_err",
                "odometry_rot_scale_bound", "odometry_rot_scale_err_over_bound",
                "camera_time_offset_err_ms", "camera_time_offset_bound_ms",
                "camera_time_offset_err_over_bound", "camera{k}_time_offset_err_ms",
                "camera{k}_time_offset_err_over_bound")),
    ("divergence", ("residual_p75", "diverged")),
    ("timing", ("ms_per_update", "realtime_factor")),
    ("memory", ("peak_memory_mb",)),
)


def summary_lines(metrics: Mapping[str, float]) -> list[str]:
    """The terminal's metric lines: a heading per :data:`SUMMARY` group with a value, then
    ``name value`` for each of its metrics with a value; NaN ones (no cameras, no bound, never
    converged) are left out here and kept in metrics.json."""
    groups = [(group, [n for pattern in patterns for n in _named(metrics, pattern)
                       if math.isfinite(metrics[n])]) for group, patterns in SUMMARY]
    width = max([34] + [len(n) + 1 for _, names in groups for n in names])
    lines: list[str] = []
    for group, names in groups:
        if names:
            lines.append(f"{group}:")
            lines += [f"  {n:{width}s} {metrics[n]:.4g}" for n in names]
    return lines


def _named(metrics: Mapping[str, float], pattern: str) -> list[str]:
    """The names of ``metrics`` that are ``pattern`` or, for a per-sensor pattern, one of it."""
    if "{" not in pattern:
        return [pattern] if pattern in metrics else []
    return [n for n in metrics
            if (spec := metric_catalogue.find(n)) is not None and spec.name == pattern]


def divergence_warning(metrics: Mapping[str, float]) -> str:
    """The one-line warning of a run whose estimate diverged (``diverged`` 1), else ''."""
    from slacbench.eval.divergence import divergence_reason

    if not metrics.get("diverged", 0.0) > 0:
        return ""
    return (f"warning: the estimate diverged ({divergence_reason(metrics.get('residual_p75'))}): "
            "it no longer explains its own measurements; its errors are not the estimator's "
            "accuracy")


class ProgressLines:
    """A progress callback ``(frames done, frames total)`` that prints a plain line at most
    every ``every`` seconds and at the last frame, for a stream that is not a terminal.

    clock: seconds (``time.monotonic``; a test passes its own).
    """

    def __init__(self, label: str, stream: TextIO, every: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.label = label
        self.stream = stream
        self.every = every
        self.clock = clock
        self.started = clock()
        self.printed = self.started

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if done < total and now - self.printed < self.every:
            return
        self.printed = now
        elapsed = now - self.started
        rate = f"{done / elapsed:.1f} frames/s" if elapsed > 0 else "- frames/s"
        share = f" ({100.0 * done / total:.0f} %)" if total > 0 else ""
        print(f"{self.label}: {done}/{total} frames{share}, {rate}, {elapsed:.0f} s",
              file=self.stream, flush=True)


def _after(quiet: bool) -> float:
    return math.inf if quiet else SLOW_STEP_S


def first_update_notice(name: str, estimator: object, stream: TextIO | None) -> SlowStepNotice:
    """A started notice, cancelled by the first progress call, saying what a first update that
    takes more than two seconds does: a numba kernel compiles on the first run after an install
    (about 40 s for ``sir``) and loads from its cache in later runs."""
    compiled = getattr(getattr(estimator, "config", None), "kernel", "") == "numba"
    why = (" (the first run after installing compiles its numba kernels, about 40 s; later runs "
           "load them from the cache)" if compiled else "")
    notice = SlowStepNotice(f"{name}: first update running{why} ...", stream,
                            after=_after(stream is None))
    return notice.start()


def announced_bound(stream: TextIO | None) -> Callable[[Recording], CramerRaoBound]:
    """The Cramér-Rao bound computation, saying on ``stream`` (None: nowhere) when it starts
    and how long it took (it can take longer than the run itself)."""
    from slacbench.eval.bound import compute_bound

    def bound_of(recording: Recording) -> CramerRaoBound:
        if stream is None:
            return compute_bound(recording)
        print("computing the Cramér-Rao bound ...", file=stream, flush=True)
        t0 = time.perf_counter()
        try:
            return compute_bound(recording)
        finally:
            print(f"Cramér-Rao bound: {time.perf_counter() - t0:.1f} s", file=stream,
                  flush=True)

    return bound_of


def run(args: argparse.Namespace) -> int:
    from slacbench.estimators import registry
    from slacbench.eval.pipeline import run_estimator
    from slacbench.eval.run_files import EXPORTS_SKIPPED, check_output_folder, write_run_files

    # the source as a path (a recording folder, a scenario file; "+images" read off a scenario):
    # --out may not be it, hold it or lie inside it, as replacing --out would delete it
    inputs = (args.source, args.source.strip().removesuffix(IMAGES_SUFFIX))
    check_output_folder(args.out, inputs)  # refused before the run, not after it
    settings = parse_settings(args.settings)
    alignment = Alignment.parse(args.alignment)
    spec = SourceSpec.parse(args.source)
    edits = parse_scenario_edits(args.scenario_edits)
    if edits:
        spec = dataclasses.replace(spec, label="", scenario_set=tuple(edits.items()))
        spec.scenario()  # a bad key or value, or edits of a recording, fail in one line here
    estimator = registry.create(args.estimator, settings)  # a bad name fails before loading
    with announce_if_slow(f"loading {spec.label} (seed {args.seed}) ...",
                          None if args.quiet else sys.stderr, after=_after(args.quiet)):
        recording = spec.load(args.seed)
    if alignment.first_n is not None and alignment.first_n > recording.n_frames:
        raise InputError(f"--alignment {args.alignment}: the source has only "
                         f"{recording.n_frames} frames to fit on")
    progress: Callable[[int, int], None] | None = None
    bar = None
    first = first_update_notice(args.estimator, estimator, None if args.quiet else sys.stderr)
    if not args.quiet:
        if sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(total=0, unit="frame", desc=args.estimator, leave=False)

            def progress(done: int, total: int) -> None:
                first.cancel()
                bar.total = total
                bar.n = done
                bar.refresh()
        else:
            lines = ProgressLines(args.estimator, sys.stderr)

            def progress(done: int, total: int) -> None:
                first.cancel()
                lines(done, total)

    try:
        record = run_estimator(estimator, recording, args.seed, spec,
                               with_bound=not args.no_bound, progress=progress, alignment=alignment,
                               bound_of=announced_bound(None if args.quiet else sys.stderr))
    finally:
        first.cancel()
        if bar is not None:
            bar.close()
    out = write_run_files(record, args.out, plot=not args.no_plot, recording=recording,
                          inputs=inputs)
    print(f"{record.estimator} on {record.source.label} (seed {record.seed}): "
          f"{record.wall_seconds:.2f} s; wrote {out}")
    if record.bound_error:
        print(f"note: no Cramér-Rao bound ({record.bound_error})", file=sys.stderr)
    warning = divergence_warning(record.metrics)
    if warning:
        print(warning, file=sys.stderr)
    skipped = Path(out) / EXPORTS_SKIPPED
    if skipped.exists():
        print(f"note: no calibration exports ({skipped.read_text().strip()})", file=sys.stderr)
    for line in summary_lines(record.metrics):
        print(line)
    return EXIT_OK
