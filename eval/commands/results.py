"""``slac results export STORE --csv OUT.csv`` and ``slac results import STORE --csv IN.csv``:
a results store to CSV and back; ``slac results summary STORE``: each estimator x source x
parameter set's closeness to the bound (:mod:`slacbench.eval.closeness`)."""

from __future__ import annotations

import argparse

from slacbench.eval.commands import EXIT_OK


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "results", help="export a sweep's results store as CSV, import a CSV into one, or "
                        "summarize its closeness to the bound",
        description="A sweep's results live in an SQLite store (the sweep file's `results`). "
                    "`export` writes it as one CSV row per run (the columns of "
                    "slacbench.eval.store.read_results); `import` adds the runs of such a CSV, "
                    "or of the CSV table an older slacbench wrote, to a store, refusing a "
                    "truncated or malformed file; `summary` prints, per estimator x source x "
                    "parameter set with cameras and a bound, the pooled and worst figures of "
                    "the cameras' gauge-aligned error / bound over the seeds.")
    sub = p.add_subparsers(title="actions", metavar="ACTION", required=True)
    e = sub.add_parser("export", help="write the store as CSV")
    e.add_argument("store", help="results store (.sqlite)")
    e.add_argument("--csv", required=True, metavar="OUT.csv",
                   help="CSV file to write: new, or an earlier export of this store (replaced "
                        "whole); never the store itself nor another file")
    e.set_defaults(func=export)
    i = sub.add_parser("import", help="add the runs of a results CSV to a store")
    i.add_argument("store", help="results store (.sqlite; made when missing)")
    i.add_argument("--csv", required=True, metavar="IN.csv", help="CSV file to read")
    i.set_defaults(func=import_)
    s = sub.add_parser("summary", help="print each estimator x source x parameter set's "
                                       "closeness to the bound (pooled and worst)")
    s.add_argument("store", help="results store (.sqlite)")
    s.set_defaults(func=summary)


def export(args: argparse.Namespace) -> int:
    from slacbench.eval.store import export_csv

    n = export_csv(args.store, args.csv)
    print(f"{n} runs -> {args.csv}")
    return EXIT_OK


def import_(args: argparse.Namespace) -> int:
    from slacbench.core.output import check_apart
    from slacbench.eval.store import import_csv

    check_apart(args.store, [args.csv])
    n = import_csv(args.csv, args.store)
    print(f"{n} runs -> {args.store}")
    return EXIT_OK


def summary(args: argparse.Namespace) -> int:
    from slacbench.eval.closeness import closeness_lines
    from slacbench.eval.store import read_results

    df = read_results(args.store)
    lines = closeness_lines(df)
    finished = int((df["status"] == "ok").sum()) if len(df) else 0
    print(f"{len(df)} runs in {args.store}, {finished} finished")
    print("\n".join(lines) if lines else "no run with cameras and a bound")
    return EXIT_OK
