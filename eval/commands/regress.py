"""``slac regress`` and ``slac baseline``: accuracy regression against reports/baseline.json."""

from __future__ import annotations

import argparse
from pathlib import Path

from slacbench.eval.commands import EXIT_FAILED, EXIT_OK
from slacbench.eval.commands.sweep import add_executor_arguments

DEFAULT_BASELINE = "reports/baseline.json"
DEFAULT_SUBSET = "reports/regress.toml"
#: Metrics printed per entry by ``slac baseline`` (the file holds them all).
SHOWN = ("robot_ate_m", "camera_trans_err_m", "camera_yaw_err_deg", "beacon_trans_err_m",
         "nees_robot")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "regress", help="rerun the regression subset and compare with the committed baseline",
        description="Exit 3 with a table of what got worse beyond tolerance; notes what got "
                    "better, which registered estimators have no baseline yet and which "
                    "baselined ones are not installed.")
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help=f"default {DEFAULT_BASELINE}")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_executor_arguments(p)
    p.set_defaults(func=run_regress)

    b = subparsers.add_parser(
        "baseline", help="run the regression subset and write the baseline file",
        description="Deliberately replace the accuracy baseline that `slac regress` checks.")
    b.add_argument("subset", nargs="?", default=DEFAULT_SUBSET,
                   help=f"sweep file defining the subset (default {DEFAULT_SUBSET})")
    b.add_argument("--baseline", default=DEFAULT_BASELINE, help=f"output, default {DEFAULT_BASELINE}")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--environment", action="append", default=None, metavar="NAME=SPEC",
                   help="a numeric environment to rerun the subset in, to size the tolerances "
                        "from the spread: NAME=VAR=VALUE[,VAR=VALUE] or NAME=@PYTHON (another "
                        "interpreter with slacbench installed); repeatable; default: "
                        "numba for a generic CPU and OpenBLAS's Prescott kernel")
    b.add_argument("--no-environments", action="store_true",
                   help="measure no other environment: tolerances are the rules' floors")
    add_executor_arguments(b)
    b.set_defaults(func=run_baseline)


def run_regress(args: argparse.Namespace) -> int:
    from slacbench.eval.orchestration import make_executor
    from slacbench.eval.regress import Baseline, check_regression

    baseline = Baseline.load(args.baseline)
    with make_executor(args.workers, args.scheduler) as executor:
        report = check_regression(baseline, executor, progress=not args.no_progress)
    print(report.text())
    return EXIT_OK if report.passed else EXIT_FAILED


def run_baseline(args: argparse.Namespace) -> int:
    from slacbench.core.output import check_apart, check_file
    from slacbench.eval.orchestration import make_executor
    from slacbench.eval.plan import load_sweep
    from slacbench.eval.regress import (
        BASELINE_FILE,
        DEFAULT_ENVIRONMENTS,
        Environment,
        make_baseline,
    )

    if args.no_environments:
        environments: tuple[Environment, ...] = ()
    elif args.environment:
        environments = tuple(Environment.parse(t) for t in args.environment)
    else:
        environments = DEFAULT_ENVIRONMENTS
    # the output refused before minutes of runs, not after them
    check_file(args.baseline, BASELINE_FILE)
    check_apart(args.baseline, [args.subset])
    plan = load_sweep(args.subset)
    plan.validate()  # every run checked before the first starts
    with make_executor(args.workers, args.scheduler) as executor:
        baseline = make_baseline(plan, executor, progress=not args.no_progress,
                                 sweep_name=args.subset, sweep_file=args.subset,
                                 environments=environments, workers=args.workers)
    path = baseline.save(Path(args.baseline))
    for e in baseline.entries:
        shown = ", ".join(f"{k}={e.metrics[k]:.4g}" for k in SHOWN if k in e.metrics)
        print(f"{e.status:<11} {e.name}: {shown}{' ' + e.error if e.error else ''}")
        if e.unreproducible:
            print(f"{'':<11} not reproducible across environments, not compared: "
                  f"{', '.join(sorted(e.unreproducible))}")
    measured = ", ".join(baseline.environments) or "none"
    print(f"wrote {path} ({len(baseline.entries)} entries; spread measured in: {measured})")
    return EXIT_OK
