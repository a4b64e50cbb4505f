"""``slac report [SWEEP.toml] [--quick]``: run the report's sweep (resuming) and render it."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from slacbench.core.errors import InputError
from slacbench.eval.commands import EXIT_FAILED, EXIT_OK
from slacbench.eval.commands.sweep import (
    add_allow_failures_argument,
    add_executor_arguments,
    check_executor_arguments,
    report_outcome,
)

DEFAULT_SWEEP = "reports/default.toml"


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "report", help="run the report sweep and render reports/README.md with figures",
        description="Runs whatever the results table still lacks, then renders the markdown "
                    "report and PNG figures from the saved results only. The sweep is checked "
                    "before the first run (exit 2 naming a bad study, source or key). Exits 3 "
                    "when a run of the sweep failed or has no result (the report is rendered "
                    "anyway), unless --allow-failures.")
    p.add_argument("sweep", nargs="?", default=DEFAULT_SWEEP, help=f"default {DEFAULT_SWEEP}")
    p.add_argument("--quick", action="store_true",
                   help="the reduced [quick] variant, written to a separate directory")
    p.add_argument("--render-only", action="store_true",
                   help="render from the existing results table, run nothing")
    p.add_argument("--results", metavar="STORE", help="results store (default: from the file)")
    p.add_argument("--retry-failed", action="store_true", help="rerun runs recorded as failed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_allow_failures_argument(p)
    add_executor_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from slacbench.estimators import registry
    from slacbench.eval.orchestration import make_executor, run_sweep
    from slacbench.eval.plan import load_sweep
    from slacbench.eval.report import check_output, render_report, report_settings
    from slacbench.eval.store import ResultsStore

    started = time.perf_counter()
    check_executor_arguments(args)
    plan = load_sweep(args.sweep)
    if args.quick:
        plan = plan.quick_plan()
    results = Path(args.results) if args.results else plan.results
    timing: dict[str, float] = {}
    # a bad [report] table, or an output folder the report may not write, fails before any run
    check_output(report_settings(plan, quick=args.quick))
    plan.check_size(registry.available())
    if not args.render_only:
        runs = plan.validate()  # every run checked before the first starts
        with make_executor(args.workers, args.scheduler) as executor:
            summary = run_sweep(runs, results, executor, retry_failed=args.retry_failed,
                                progress=not args.no_progress)
        timing["sweep"] = summary.seconds
        code = report_outcome(summary, args.allow_failures)
    else:
        _check_store_matches(plan, results)
    readme = render_report(plan, results, quick=args.quick, timing=timing, started=started)
    print(f"report: {readme} ({time.perf_counter() - started:.0f} s)")
    if args.render_only:
        # runs of an estimator no longer registered count as without a result
        named = {n for s in plan.studies for n in s.estimators if n != "*"}
        with ResultsStore(results) as store:
            tally = store.tally(plan.runs(sorted(set(registry.available()) | named)))
        if not tally.complete:
            print(tally.line(), file=sys.stderr)
        code = EXIT_OK if tally.complete or args.allow_failures else EXIT_FAILED
    return code


def _check_store_matches(plan: Any, results: Path) -> None:
    """A store whose runs are all of another code version renders as an empty report: refuse
    it, saying which version its runs are of (runs are keyed by the code version)."""
    from slacbench.eval.orchestration import CODE_VERSION_ENV, code_version
    from slacbench.eval.store import read_results

    if not results.exists():
        return
    df = read_results(results)
    if df.empty or df["key"].isin([r.key for r in plan.runs()]).any():
        return
    theirs = sorted({str(c) for c in df.get("git_commit", []) if isinstance(c, str) and c})
    raise InputError(f"{results}: none of its {len(df)} runs are of this code version "
                     f"({code_version()}); they are of {', '.join(theirs) or 'another version'} "
                     f"(render them with {CODE_VERSION_ENV}=<that version>)")

