"""``slac sweep SWEEP.toml``: run a Monte Carlo sweep into a results store (resumable)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from slacbench.eval.commands import EXIT_FAILED, EXIT_OK

if TYPE_CHECKING:
    from collections.abc import Sequence

    from slacbench.eval.orchestration import SweepSummary
    from slacbench.eval.plan import RunSpec


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--scheduler``, shared by sweep, report, regress and baseline."""
    parser.add_argument("--workers", type=int, default=2, metavar="N",
                        help="local worker processes (default 2)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                        help="run on a Dask cluster instead of local processes")


def add_allow_failures_argument(parser: argparse.ArgumentParser) -> None:
    """``--allow-failures``, shared by sweep and report."""
    parser.add_argument("--allow-failures", action="store_true",
                        help="exit 0 even when runs failed or have no result (they are still "
                             "listed and recorded)")


def check_executor_arguments(args: argparse.Namespace) -> None:
    """Refuse a bad ``--workers`` or ``--scheduler`` before anything is planned or run."""
    from slacbench.eval.orchestration import ExecutorError, check_scheduler_address

    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    elif args.workers < 1:
        raise ExecutorError(f"--workers must be >= 1, got {args.workers}")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "sweep", help="run sources x estimators x seeds x parameter grids from a TOML file",
        description="Run every run of a sweep file not yet in its results store (SQLite); "
                    "each finished run is saved at once, so an interrupted sweep resumes where "
                    "it stopped, and two sweeps on one store run nothing twice. "
                    "Every study, source, grid key and value is checked before the first run "
                    "(exit 2 naming the bad one); exit 3 when a run failed or has no result, "
                    "unless --allow-failures.")
    p.add_argument("sweep", help="sweep TOML file (e.g. reports/default.toml)")
    p.add_argument("--results", metavar="STORE", help="results store (default: from the file)")
    p.add_argument("--quick", action="store_true", help="the file's reduced [quick] variant")
    p.add_argument("--retry-failed", action="store_true", help="rerun runs recorded as failed")
    p.add_argument("--dry-run", action="store_true",
                   help="check the plan and list its runs, run nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_allow_failures_argument(p)
    add_executor_arguments(p)
    p.set_defaults(func=run)


def report_outcome(summary: SweepSummary, allow_failures: bool = False) -> int:
    """Print a sweep's summary and return its exit code: failed when any run of the plan is
    failed or without a result after it, failures recorded by earlier sweeps included, unless
    ``allow_failures``."""
    print(summary.line())
    for line in summary.failures[:20]:
        print(f"  failed: {line}", file=sys.stderr)
    if not summary.complete:
        print(summary.plan.line(), file=sys.stderr)
    return EXIT_OK if summary.complete or allow_failures else EXIT_FAILED


def run(args: argparse.Namespace) -> int:
    from slacbench.eval.orchestration import make_executor, run_sweep
    from slacbench.eval.plan import load_sweep
    from slacbench.eval.report import report_settings
    from slacbench.eval.store import ResultsStore

    check_executor_arguments(args)
    plan = load_sweep(args.sweep)
    if args.quick:
        plan = plan.quick_plan()
    report_settings(plan, quick=args.quick)  # the file's [report] table is checked too
    results = Path(args.results) if args.results else plan.results
    runs = plan.validate()  # every run checked before the first starts
    if args.dry_run:
        todo = runs
        if results.exists() or results.suffix.lower() == ".csv":
            with ResultsStore(results) as store:
                todo = store.todo(runs)
        todo_keys = {r.key for r in todo}
        for r in runs:
            state = "todo" if r.key in todo_keys else "done"
            print(f"{state}  {r.key}  {r.estimator:<28} {r.source.label:<28} seed {r.seed:<3} "
                  f"{r.params_text}")
        print(f"{len(runs)} runs -> {results}")
        return EXIT_OK
    with make_executor(args.workers, args.scheduler) as executor:
        summary = run_sweep(runs, results, executor, retry_failed=args.retry_failed,
                            progress=not args.no_progress)
    code = report_outcome(summary, args.allow_failures)
    print_closeness(results, runs)
    print(f"results: {results}")
    return code


def print_closeness(results: Path, runs: Sequence[RunSpec]) -> None:
    """The closeness table (:func:`slacbench.eval.closeness.closeness_lines`) of the plan's
    runs as the store holds them after the sweep (earlier sweeps' runs of the plan included);
    nothing when no group has cameras and a bound."""
    from slacbench.eval.closeness import closeness_lines
    from slacbench.eval.store import read_results, select

    lines = closeness_lines(select(read_results(results), runs))
    if lines:
        print("\n".join(lines))
