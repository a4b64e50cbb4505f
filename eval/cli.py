"""``slac``: the command-line front end. Subcommands live in :mod:`slacbench.eval.commands`.

Each module in ``eval/commands/`` defines ``register(subparsers)``; it adds one subparser and
sets ``func`` (``args -> int``, one of the codes in :mod:`slacbench.eval.commands`). Errors a
user can cause (bad names, malformed files, invalid values) are
:class:`~slacbench.core.errors.InputError`; they and a missing or unreadable file become one line
on stderr and exit code 2. Any other exception is a bug: it keeps its traceback (exit code 1).
When the reader of stdout goes away (``slac list | head``) the command stops quietly with
:data:`EXIT_BROKEN_PIPE`.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import pkgutil
import stat
import sys
import warnings
from collections.abc import Iterator
from typing import Any

from slacbench.core.errors import InputError
from slacbench.core.notice import one_line_warning
from slacbench.eval.commands import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK

#: Exit code when the reader of stdout went away (``slac list | head``): 128 + SIGPIPE, what
#: a shell reports for a command its pipe's reader stopped, printed without an error line.
EXIT_BROKEN_PIPE = 141


def build_parser() -> argparse.ArgumentParser:
    import slacbench.eval.commands as commands

    parser = argparse.ArgumentParser(
        prog="slac",
        description="slacbench: simulate, run and score SLAC estimators (robot localization "
                    "with simultaneous calibration of environmental cameras and beacons).")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"slacbench.eval.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``slac`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return EXIT_INPUT
    try:
        with one_line_warnings():
            code = int(func(args) or EXIT_OK)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError as exc:
        if not _stdout_is_pipe():
            print(f"error: {error_line(exc)}", file=sys.stderr)
            return EXIT_INPUT
        # Nothing more reaches the reader; point stdout at /dev/null so the interpreter's
        # final flush does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (InputError, OSError) as exc:
        print(f"error: {error_line(exc)}", file=sys.stderr)
        return EXIT_INPUT


@contextlib.contextmanager
def one_line_warnings() -> Iterator[None]:
    """While a command runs, every Python warning prints as one line ``warning: ...``
    (:func:`~slacbench.core.notice.one_line_warning`), never with a source line."""

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
             file: Any = None, line: str | None = None) -> None:
        with contextlib.suppress(OSError, ValueError):  # stderr closed: nowhere to say it
            (file or sys.stderr).write(one_line_warning(message, category, filename, lineno))

    with warnings.catch_warnings():  # restores the warning filters and printers after
        warnings.showwarning = show
        yield


def _stdout_is_pipe() -> bool:
    """True when stdout is a pipe or socket (whose reader can go away)."""
    try:
        mode = os.fstat(sys.stdout.fileno()).st_mode
    except (OSError, ValueError):
        return False
    return stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)


def error_line(exc: BaseException) -> str:
    """The one line printed for an input error; a file error names its file."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


if __name__ == "__main__":
    raise SystemExit(main())
