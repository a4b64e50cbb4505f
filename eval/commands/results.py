"""``slac results export STORE --csv OUT.csv`` and ``slac results import STORE --csv IN.csv``:
a results store to CSV and back."""

from __future__ import annotations

import argparse

from slacbench.eval.commands import EXIT_OK


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "results", help="export a sweep's results store as CSV, or import a CSV into one",
        description="A sweep's results live in an SQLite store (the sweep file's `results`). "
                    "`export` writes it as one CSV row per run (the columns of "
                    "slacbench.eval.store.read_results); `import` adds the runs of such a CSV, "
                    "or of the CSV table an older slacbench wrote, to a store, refusing a "
                    "truncated or malformed file.")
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
