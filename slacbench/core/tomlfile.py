"""Reading a TOML file (a sweep file, a scenario) into a dict, every failure one line.

:func:`read_toml` is the one reader of TOML files: a missing or unreadable file, a file too
large to be a settings file, a binary file, text that is not UTF-8, a TOML syntax error and a
document nested too deeply for the parser (``a = [[[[...``, which makes :mod:`tomllib` recurse
past Python's limit) each raise an :class:`~slacbench.core.errors.InputError` naming the file.
A leading UTF-8 byte-order mark (what some Windows editors write) is dropped, as TOML readers in
other languages do, so such a file loads.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from slacbench.core.errors import InputError

#: A settings file larger than this is refused before it is read (a data file given by mistake).
MAX_TOML_BYTES = 16 * 2**20

_BOM = "\ufeff"


def read_toml(path: str | Path, what: str, error: type[InputError] = InputError
              ) -> dict[str, Any]:
    """The TOML document in the file ``path`` as a dict.

    what: what the file is, for the message (``"sweep file"``, ``"scenario"``). Any failure
    raises ``error`` with one line ``cannot read|parse <what> '<path>': <why>``.
    """
    p = Path(path)

    def refuse(why: str, verb: str = "parse") -> InputError:
        return error(f"cannot {verb} {what} {str(p)!r}: {why}")

    try:
        size = p.stat().st_size
        if size > MAX_TOML_BYTES:
            raise refuse(f"{size:,} bytes, more than the {MAX_TOML_BYTES // 2**20} MiB a "
                         f"{what} may have", "read")
        raw = p.read_bytes()
    except OSError as exc:
        raise refuse(exc.strerror or type(exc).__name__, "read") from None
    if b"\0" in raw:
        raise refuse("not a text file (it holds NUL bytes)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise refuse(f"not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line})") from None
    text = text.removeprefix(_BOM)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise refuse(f"invalid TOML: {_one_line(exc)}") from None
    except RecursionError:
        raise refuse("invalid TOML: arrays or tables nested too deeply") from None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
