"""Writing a command's output so that no data is lost, mixed or half-written.

One rule for every file and folder slacbench writes:

- **Whole or nothing.** A folder is written into a fresh hidden folder beside it
  (``.NAME.new-*``) and swapped in whole (:func:`staged_folder`: the earlier folder renamed
  away, the new one renamed in, the earlier one deleted); a file is written to a hidden file
  beside it (``.NAME.tmp<pid>``), flushed to disk and renamed over the target
  (:func:`write_file`). A write that fails or is interrupted removes its temporary and leaves
  the earlier output as it was, or nothing.
- **Only what the command made.** An existing folder is replaced only when it is empty or is
  of the kind the command writes (a :class:`FolderKind`: a run folder by a run, a recording by
  a recording) and holds nothing that kind does not write; an existing file only when it is of
  the kind the command writes (a :class:`FileKind`, e.g. a results CSV export). Anything else,
  a symbolic link or a file where a folder goes included, is refused untouched
  (:class:`OutputError`).
- **Outputs apart from inputs.** An output may not be one of the command's inputs, contain one
  or lie inside one (:func:`check_apart`), nor be or contain the current folder.
- **One line for a failed write.** An :class:`OSError` while writing (a full disk ``ENOSPC``,
  a quota ``EDQUOT``, a read-only file system ``EROFS``, no permission ``EACCES``, a file size
  limit ``EFBIG``) is raised again naming the file the caller asked for (never the hidden
  temporary), which the command line prints as ``error: FILE: No space left on device``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from slacbench.core.errors import InputError


class OutputError(InputError):
    """An output would replace or mix with data the command did not make."""


@dataclass(frozen=True)
class FolderKind:
    """A kind of output folder, and how to recognise one an earlier command wrote.

    name: what such a folder is, for messages (``"run"``); marker: the file that says so, for
    messages (``"slacbench run.json"``); is_marked: whether a folder's marker file says it
    is one; writes: whether a name in the folder's top level is one this kind writes.
    """

    name: str
    marker: str
    is_marked: Callable[[Path], bool]
    writes: Callable[[str], bool]


@dataclass(frozen=True)
class FileKind:
    """A kind of output file, and how to recognise one an earlier command wrote.

    name: what such a file is, for messages (``"slacbench results CSV export"``); is_kind:
    whether an existing regular file is one.
    """

    name: str
    is_kind: Callable[[Path], bool]


def _absolute(path: str | Path) -> Path:
    return Path(os.path.abspath(path))


def check_folder(path: str | Path, kind: FolderKind) -> Path:
    """``path`` as an absolute path when a command writing a ``kind`` folder may replace it:
    it does not exist, is an empty folder, or is a ``kind`` folder holding only what that
    kind writes. Anything else raises :class:`OutputError` and is left untouched."""
    out = _absolute(path)
    shown = str(path)
    if not out.exists() and not out.is_symlink():
        return out
    if out.is_symlink() or not out.is_dir():
        raise OutputError(f"output folder {shown!r} exists and is not a folder")
    names = sorted(p.name for p in out.iterdir())
    if not names:
        return out
    if not kind.is_marked(out):
        raise OutputError(
            f"output folder {shown!r} holds files and is not the folder of an earlier "
            f"{kind.name} (no {kind.marker}); refusing to replace it: choose a new or empty "
            "folder")
    foreign = [n for n in names if not kind.writes(n)]
    if foreign:
        raise OutputError(
            f"output folder {shown!r} holds {foreign[0]!r}, which a {kind.name} does not "
            "write; refusing to replace it: move that away or choose a new or empty folder")
    return out


def check_file(path: str | Path, kind: FileKind) -> Path:
    """``path`` as an absolute path when a command writing a ``kind`` file may write it: it
    does not exist or is a regular ``kind`` file. Anything else raises :class:`OutputError`."""
    out = _absolute(path)
    shown = str(path)
    if not out.exists() and not out.is_symlink():
        return out
    if out.is_symlink() or not out.is_file():
        raise OutputError(f"output file {shown!r} exists and is not a regular file")
    if not kind.is_kind(out):
        raise OutputError(f"output file {shown!r} exists and is not a {kind.name}; refusing "
                          "to overwrite it: choose a new file or delete it")
    return out


def _inside(path: Path, folder: Path) -> bool:
    return path != folder and path.is_relative_to(folder)


def check_apart(output: str | Path, inputs: Iterable[str | Path | None]) -> None:
    """Refuse (:class:`OutputError`) an output that is one of ``inputs`` (by resolved path or
    as the same file), contains one, or lies inside one; inputs that do not exist on disk
    (a scenario's name) and None are skipped. Nor may a folder output be or contain the
    current folder (replacing it would pull the shell's folder away)."""
    out = Path(os.path.realpath(output))
    for given in inputs:
        if given is None or not os.path.lexists(given):
            continue
        src = Path(os.path.realpath(given))
        same = out == src
        if not same and out.exists():
            with contextlib.suppress(OSError):
                same = os.path.samefile(out, src)
        if same:
            raise OutputError(f"output {str(output)!r} is the input {str(given)!r}; refusing to "
                              "write over it: choose another output")
        if _inside(src, out):
            raise OutputError(f"output {str(output)!r} contains the input {str(given)!r}; "
                              "refusing to replace it: choose an output outside it")
        if _inside(out, src):
            raise OutputError(f"output {str(output)!r} is inside the input {str(given)!r}; "
                              "choose an output outside it")


def _check_not_cwd(output: str | Path) -> None:
    out = Path(os.path.realpath(output))
    cwd = Path(os.path.realpath(os.getcwd()))
    if out == cwd or _inside(cwd, out):
        raise OutputError(f"output folder {str(output)!r} is or contains the current folder; "
                          "choose a folder beside or below it")


def named(exc: OSError, given: Path, wanted: Path) -> OSError:
    """``exc`` naming ``wanted`` where it named ``given`` (a temporary), or naming ``wanted``
    when it named no file: the error the user is shown names the file they asked for."""
    name = exc.filename
    if name is None:
        filename = str(wanted)
    else:
        text = os.fsdecode(name)
        if text == str(given) or text.startswith(str(given) + os.sep):
            filename = str(wanted) + text[len(str(given)):]
        else:
            return exc
    return OSError(exc.errno, exc.strerror or str(exc) or type(exc).__name__, filename)


def raise_named(exc: OSError, given: Path, wanted: Path) -> NoReturn:
    """Raise :func:`named` of ``exc`` (``exc`` itself when it names another file)."""
    new = named(exc, given, wanted)
    if new is exc:
        raise exc
    raise new from exc


@contextlib.contextmanager
def naming(path: str | Path) -> Iterator[None]:
    """Raise an :class:`OSError` of the block that names no file as naming ``path``."""
    try:
        yield
    except OSError as exc:
        raise_named(exc, Path(path), Path(path))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _swap_in(new: Path, out: Path) -> None:
    """Put folder ``new`` in place of ``out`` (absent or replaceable), then delete the old."""
    if not out.exists():
        os.rename(new, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.rename(out, old / out.name)
    try:
        os.rename(new, out)
    except OSError:
        os.rename(old / out.name, out)  # put the earlier folder back
        raise
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def staged_folder(path: str | Path, kind: FolderKind,
                  inputs: Iterable[str | Path | None] = ()) -> Iterator[Path]:
    """A fresh hidden folder beside ``path`` to write a ``kind`` folder's files into; when
    the block ends normally it is swapped in whole for ``path`` (module docstring). ``path``
    is checked (:func:`check_folder`, :func:`check_apart` against ``inputs``) before the block
    runs and again before the swap; on any failure the hidden folder is removed, ``path`` is
    left as it was and an :class:`OSError` names the file under ``path`` it was writing."""
    out = check_folder(path, kind)
    check_apart(out, inputs)
    _check_not_cwd(out)
    with naming(out):
        out.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    except OSError as exc:  # it names the hidden folder; the user knows the folder it is in
        raise OSError(exc.errno, exc.strerror, str(out.parent)) from exc
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp's 0700 would outlive the rename
        yield tmp
        check_folder(out, kind)  # again: the folder may have been filled meanwhile
        _swap_in(tmp, out)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        if isinstance(exc, OSError):
            raise_named(exc, tmp, out)
        raise


def write_file(path: str | Path, write: Callable[[Path], object], *,
               kind: FileKind | None = None) -> Path:
    """Write one file whole: ``write(temporary)`` writes a hidden file beside ``path``, which
    is flushed to disk and renamed over ``path``; return ``path``. With ``kind``, an existing
    ``path`` must be of that kind (:func:`check_file`). On failure the temporary is removed,
    ``path`` is as it was, and an :class:`OSError` names ``path``."""
    target = Path(path)
    if kind is not None:
        check_file(target, kind)
    with naming(target):
        target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)  # a full disk shows here at the latest, before the rename
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise_named(exc, tmp, target)
        raise
    return target


def write_bytes(path: str | Path, data: bytes, *, kind: FileKind | None = None) -> Path:
    """:func:`write_file` of ``data``."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)

    return write_file(path, write, kind=kind)


def write_text(path: str | Path, text: str, *, kind: FileKind | None = None) -> Path:
    """:func:`write_file` of ``text`` as UTF-8, newlines as given."""
    return write_bytes(path, text.encode("utf-8"), kind=kind)


def first_line(path: Path, limit: int = 1 << 16) -> str:
    """The first line of a file (at most ``limit`` bytes, decoded leniently), or ``""``."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(limit)
    except OSError:
        return ""
    return head.split(b"\n", 1)[0].rstrip(b"\r").decode("utf-8", "replace")
