"""The results store of a sweep: an SQLite database with one row per run, and the run records
saved beside it.

Format (``meta.format = "slacbench-results"``, ``meta.format_version = 1``), every table
``STRICT`` so SQLite itself refuses a value of the wrong type:

- ``runs``: one row per run, keyed by :attr:`RunSpec.key <slacbench.eval.plan.RunSpec.key>`
  (``key TEXT PRIMARY KEY``, so a run is there at most once), with the :data:`ID_COLUMNS` and
  the :data:`RUN_INFO` columns (text, ``INTEGER`` or ``REAL``);
- ``metrics``: ``(key, name, value REAL)``, primary key ``(key, name)``, one row per metric of
  a run (a non-finite metric other than +-inf is NULL);
- ``claims``: ``(key, owner, claimed_at)``: runs a sweep process has taken on and not yet
  recorded, so two sweeps on one store never run the same run twice; a claim whose owner
  process has died is void.

The file is opened in WAL mode; every finished run is one transaction (its ``runs`` row, its
metrics and the release of its claim), so a killed sweep loses no finished run and a reader
never sees half a run. Opening checks the file (``PRAGMA quick_check`` and the format): a
truncated or corrupt store is a :class:`ResultsError`, never a partial table. The store must be
on a local disk (SQLite's WAL needs shared memory between the processes writing it); workers on
other machines report back through their sweep's process, which alone writes.

Saved estimates are run records (:mod:`slacbench.eval.run_record`) in
``<store stem>_artifacts/<run key>/``; a row's ``artifact`` column names that directory. The
record is written before its row is committed, so a committed row always has its record.

:func:`read_results` gives the store as a pandas DataFrame, :func:`export_csv` writes that as CSV
and :func:`import_csv` reads such a CSV (from an older slacbench, whose stores were CSV files)
into a store, refusing a malformed one.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import socket
import sqlite3
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from slacbench.core.errors import InputError
from slacbench.core.output import FileKind, check_apart, check_file, first_line, write_text
from slacbench.eval.run_record import RunRecord, RunRecordError

if TYPE_CHECKING:
    from slacbench.eval.plan import RunSpec

FORMAT = "slacbench-results"
FORMAT_VERSION = 1

#: Leading columns of the results table, in this order; metric columns follow.
ID_COLUMNS = ("key", "study", "label", "source", "n_cameras", "scenario_set", "estimator",
              "params", "seed", "status", "error")
#: Columns describing how a run was made (after the metrics in a DataFrame or CSV);
#: ``ms_per_update``, ``slowest_update_ms``, ``realtime_factor`` and ``peak_memory_mb`` are
#: metrics placed here.
INFO_COLUMNS = ("config", "n_frames", "duration_s", "wall_seconds", "ms_per_update",
                "slowest_update_ms", "realtime_factor", "peak_memory_mb", "artifact",
                "bound_error", "versions", "git_commit", "finished_at")
#: Columns that measure time or memory and so differ between otherwise identical runs.
TIMING_COLUMNS = ("wall_seconds", "ms_per_update", "slowest_update_ms", "realtime_factor", "peak_memory_mb",
                  "finished_at")
#: Run states: finished with metrics, raised an error, or the estimator declined the recording.
STATUSES = ("ok", "failed", "unsupported")

#: The columns of the ``runs`` table and their SQLite types; every other cell is a metric.
RUN_COLUMNS: dict[str, str] = {
    "key": "TEXT", "study": "TEXT", "label": "TEXT", "source": "TEXT", "n_cameras": "INTEGER",
    "scenario_set": "TEXT", "estimator": "TEXT", "params": "TEXT", "seed": "INTEGER",
    "status": "TEXT", "error": "TEXT", "config": "TEXT", "n_frames": "INTEGER",
    "duration_s": "REAL", "wall_seconds": "REAL", "artifact": "TEXT", "bound_error": "TEXT",
    "versions": "TEXT", "git_commit": "TEXT", "finished_at": "TEXT",
}
#: ``runs`` columns after the ids.
RUN_INFO = tuple(c for c in RUN_COLUMNS if c not in ID_COLUMNS)
#: Columns that may be NULL (absent for a run that failed before they were known).
_NULLABLE = ("n_cameras", "n_frames", "duration_s", "wall_seconds")

_SCHEMA = f"""
CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL) STRICT;
CREATE TABLE runs (
    {", ".join(f"{c} {t}" + ("" if c in _NULLABLE else " NOT NULL")
               for c, t in RUN_COLUMNS.items())},
    PRIMARY KEY (key),
    CHECK (seed >= 0),
    CHECK (status IN ({", ".join(repr(s) for s in STATUSES)}))
) STRICT;
CREATE TABLE metrics (
    key TEXT NOT NULL REFERENCES runs (key) ON DELETE CASCADE,
    name TEXT NOT NULL,
    value REAL,
    PRIMARY KEY (key, name)
) STRICT, WITHOUT ROWID;
CREATE TABLE claims (key TEXT PRIMARY KEY, owner TEXT NOT NULL, claimed_at TEXT NOT NULL) STRICT;
"""

#: Seconds a writer waits for another process's transaction before giving up.
_BUSY_TIMEOUT_S = 120.0


class ResultsError(InputError):
    """A results store or a saved run record cannot be read, or a row cannot be stored."""


class RowError(ResultsError):
    """A row has a cell of the wrong type (a metric that is not a number, an unknown status)."""


def error_text(exc: BaseException) -> str:
    """The ``error`` cell for an exception: one line, at most 500 characters."""
    return f"{type(exc).__name__}: {exc}".strip().replace("\n", " ")[:500]


def record_row(record: RunRecord) -> dict[str, Any]:
    """The metric and info cells of a finished run (ids, status and artifact not included)."""
    row: dict[str, Any] = dict(record.metrics)
    row.update(config=json.dumps(record.config, sort_keys=True, default=str),
               n_frames=record.n_frames, duration_s=record.duration_s,
               wall_seconds=record.wall_seconds,
               versions=json.dumps(dict(record.versions), sort_keys=True))
    if record.bound_error:
        row["bound_error"] = record.bound_error
    return row


@dataclass(frozen=True)
class Tally:
    """How the runs of a plan stand in a results store: counts by status, and those absent;
    diverged: how many of the ``ok`` runs diverged (their ``diverged`` metric is 1,
    :mod:`slacbench.eval.divergence`): finished, so not failures, but not good results."""

    ok: int = 0
    failed: int = 0
    unsupported: int = 0
    missing: int = 0
    diverged: int = 0

    def __post_init__(self) -> None:
        if min(self.ok, self.failed, self.unsupported, self.missing, self.diverged) < 0:
            raise ValueError("tally counts must be non-negative")
        if self.diverged > self.ok:
            raise ValueError("diverged runs are ok runs: diverged <= ok")

    @property
    def total(self) -> int:
        return self.ok + self.failed + self.unsupported + self.missing

    @property
    def complete(self) -> bool:
        """Every run has a result and none failed (unsupported runs are results)."""
        return self.failed == 0 and self.missing == 0

    def line(self) -> str:
        diverged = f" ({self.diverged} diverged)" if self.diverged else ""
        return (f"plan: {self.total} runs, {self.ok} ok{diverged}, {self.failed} failed, "
                f"{self.unsupported} unsupported, {self.missing} without a result")


def artifact_dir(results: str | Path) -> Path:
    """Where the run records of the results store ``results`` are saved."""
    p = Path(results)
    return p.with_name(p.stem + "_artifacts")


def _refuse_csv(path: Path) -> None:
    if path.suffix.lower() == ".csv":
        raise ResultsError(
            f"{path} is a CSV path; results stores are SQLite files (e.g. "
            f"{path.with_suffix('.sqlite').name}): convert an old table with `slac results "
            f"import {path.with_suffix('.sqlite')} --csv {path}`, write CSV with `slac results "
            "export`")


# -- cells -------------------------------------------------------------------------------------


def _number(value: Any, what: str) -> float | None:
    """A REAL cell: a number or numeric text; '' and None are absent, NaN is NULL."""
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    if isinstance(value, bool):
        raise RowError(f"{what} is a boolean, not a number")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise RowError(f"{what} is not a number: {str(value)[:40]!r}") from None
    return None if math.isnan(x) else x


def _integer(value: Any, what: str) -> int | None:
    x = _number(value, what)
    if x is None:
        return None
    if not math.isfinite(x) or x != int(x):
        raise RowError(f"{what} is not an integer: {str(value)[:40]!r}")
    return int(x)


def _validated(row: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, float | None]]:
    """The ``runs`` cells and the metrics of a row, typed; ResultsError when one is invalid."""
    key = str(row.get("key") or "")
    if not key:
        raise RowError("a results row needs a 'key'")
    where = f"run {key}"
    cells: dict[str, Any] = {}
    for col, kind in RUN_COLUMNS.items():
        value = row.get(col)
        if kind == "TEXT":
            cells[col] = "" if value is None else str(value)
        elif kind == "INTEGER":
            cells[col] = _integer(value, f"{where}: {col}")
        else:
            cells[col] = _number(value, f"{where}: {col}")
    if cells["seed"] is None or cells["seed"] < 0:
        raise RowError(f"{where}: seed must be a non-negative integer, got {row.get('seed')!r}")
    if cells["status"] not in STATUSES:
        raise RowError(f"{where}: status must be one of {', '.join(STATUSES)}, got "
                           f"{cells['status']!r}")
    metrics: dict[str, float | None] = {}
    for name, value in row.items():
        if name in RUN_COLUMNS:
            continue
        if not isinstance(name, str) or not name:
            raise RowError(f"{where}: a metric needs a name")
        metrics[name] = _number(value, f"{where}: metric {name!r}")
    return cells, metrics


# -- who holds a claim -------------------------------------------------------------------------


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot), '' where unknown (not
    Linux), None when the process is gone or a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        if Path("/proc/self/stat").exists():
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return ""
    except OSError:
        return ""
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
    return None if fields[0] in ("Z", "X") else fields[19]


def _owner_id() -> str:
    """This process as a claim owner: host, pid and start time (a reused pid is not us)."""
    return f"{socket.gethostname()}/{os.getpid()}/{_process_start(os.getpid())}"


def _owner_alive(owner: str) -> bool:
    host, _, rest = owner.partition("/")
    pid_text, _, start = rest.partition("/")
    if host != socket.gethostname():
        return True  # cannot tell; a store is written from one machine
    try:
        pid = int(pid_text)
    except ValueError:
        return False
    now = _process_start(pid)
    return now is not None and (now == start or "" in (now, start))


# -- the store ---------------------------------------------------------------------------------


class ResultsStore:
    """An open results store (see the module docstring); use as a context manager.

    create: make the file when it does not exist (a sweep); otherwise a missing file is a
    :class:`ResultsError` (a report, an export).
    """

    def __init__(self, path: str | Path, create: bool = False) -> None:
        self.path = Path(path)
        _refuse_csv(self.path)
        if not self.path.exists():
            if not create:
                raise ResultsError(f"no results store {str(self.path)!r}; run the sweep first")
            self._create()
        elif self.path.is_dir():
            raise ResultsError(f"results store {self.path} is a directory")
        elif not self.path.is_file():  # a FIFO or a device: SQLite would block or fail on it
            raise ResultsError(f"results store {self.path} is not a regular file")
        elif self.path.stat().st_size == 0:
            raise ResultsError(f"results store {self.path} is an empty file, not a results "
                               "store; delete it and rerun the sweep")
        self.owner = _owner_id()
        #: saved records read by :meth:`has_record`: artifact -> (its files' stamp, readable)
        self._readable: dict[str, tuple[tuple[tuple[str, int, int], ...], bool]] = {}
        with self._errors("open"):
            self._db = sqlite3.connect(self.path, timeout=_BUSY_TIMEOUT_S, isolation_level=None)
        try:
            self._check()
        except BaseException:
            self._db.close()
            raise

    # -- opening --

    def _create(self) -> None:
        """A new store, built under a temporary name and linked into place: a concurrent
        creator either wins (its file is used) or loses, and nobody sees a half-made file."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        tmp.unlink(missing_ok=True)
        db = sqlite3.connect(tmp, isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript("BEGIN;" + _SCHEMA + "COMMIT;")
            db.executemany("INSERT INTO meta VALUES (?, ?)",
                           [("format", FORMAT), ("format_version", str(FORMAT_VERSION))])
        finally:
            db.close()
        try:
            os.link(tmp, self.path)
        except FileExistsError:
            pass  # another sweep made it first
        finally:
            tmp.unlink(missing_ok=True)

    @contextlib.contextmanager
    def _errors(self, doing: str) -> Iterator[None]:
        try:
            yield
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:
            # SQLite's message may quote a damaged schema over several lines: keep one
            reason = " ".join(str(exc).split())[:200]
            raise ResultsError(f"results store {self.path}: cannot {doing} ({reason}); the file "
                               "is damaged or not a slacbench results store") from None

    def _check(self) -> None:
        with self._errors("read it"):
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.execute("PRAGMA synchronous=FULL")  # a committed run survives a power cut
            problems = [r[0] for r in self._db.execute("PRAGMA quick_check(3)")]
            if problems != ["ok"]:
                found = " ".join("; ".join(str(p) for p in problems).split())[:200]
                raise ResultsError(f"results store {self.path} is corrupt ({found}); restore it "
                                   "or delete it and rerun the sweep")
            tables = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            meta = dict(self._db.execute("SELECT name, value FROM meta")) if "meta" in tables \
                else {}
        if meta.get("format") != FORMAT or not {"runs", "metrics", "claims"} <= tables:
            raise ResultsError(f"{self.path} is not a slacbench results store")
        if meta.get("format_version") != str(FORMAT_VERSION):
            raise ResultsError(f"results store {self.path} has format version "
                               f"{meta.get('format_version')}; this slacbench reads version "
                               f"{FORMAT_VERSION}")
        with self._errors("read it"):
            self._db.execute("PRAGMA journal_mode=WAL")  # as made; a no-op unless changed

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def _write(self, doing: str) -> Iterator[sqlite3.Connection]:
        """One write transaction (taken at once, so concurrent writers queue, never deadlock)."""
        with self._errors(doing):
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    # -- reading --

    @property
    def artifact_dir(self) -> Path:
        return artifact_dir(self.path)

    def _states(self) -> dict[str, tuple[str, str]]:
        with self._errors("read it"):
            return {k: (s, a) for k, s, a in self._db.execute(
                "SELECT key, status, artifact FROM runs")}

    def has_record(self, artifact: str) -> bool:
        """True when ``artifact`` names a saved run record that is there and reads back
        (:meth:`RunRecord.load`): a missing, damaged or older-format record is no record, so
        its run counts as not done and the next sweep or report runs it again and saves it
        anew. Each record is read once per store object (again when its files change)."""
        if not artifact:
            return False
        directory = self.artifact_dir / artifact
        try:
            stamp = tuple((p.name, p.stat().st_mtime_ns, p.stat().st_size)
                          for p in sorted(directory.iterdir()))
        except OSError:
            return False
        known = self._readable.get(artifact)
        if known is not None and known[0] == stamp:
            return known[1]
        try:
            RunRecord.load(directory)
            readable = True
        except RunRecordError:
            readable = False
        self._readable[artifact] = (stamp, readable)
        return readable

    def _done(self, spec: RunSpec, state: tuple[str, str] | None, retry_failed: bool) -> bool:
        if state is None:
            return False
        status, artifact = state
        if retry_failed and status == "failed":
            return False
        return not (spec.save_estimate and status == "ok" and not self.has_record(artifact))

    def done(self, spec: RunSpec, retry_failed: bool = False) -> bool:
        """True when the run has a result; one meant to save its record needs the record too."""
        return self._done(spec, self._states().get(spec.key), retry_failed)

    def todo(self, runs: Iterable[RunSpec], retry_failed: bool = False) -> list[RunSpec]:
        """The runs that have no result yet (or a failed one, with ``retry_failed``)."""
        states = self._states()
        return [r for r in runs if not self._done(r, states.get(r.key), retry_failed)]

    def tally(self, runs: Iterable[RunSpec]) -> Tally:
        """Counts of the runs' statuses in this store (a run without a row is missing)."""
        states = self._states()
        with self._errors("read it"):
            diverged = {k for (k,) in self._db.execute(
                "SELECT key FROM metrics WHERE name = 'diverged' AND value > 0")}
        counts = dict.fromkeys(("ok", "failed", "unsupported", "missing", "diverged"), 0)
        for spec in runs:
            status = states[spec.key][0] if spec.key in states else "missing"
            counts[status] += 1
            counts["diverged"] += status == "ok" and spec.key in diverged
        return Tally(**counts)

    def rows(self) -> dict[str, dict[str, Any]]:
        """Every run by key: text cells as str, integers as int (or None), REAL cells and
        metrics as float (NaN for NULL); a run's dict holds the metrics it has."""
        with self._errors("read it"):
            cur = self._db.execute(f"SELECT {', '.join(RUN_COLUMNS)} FROM runs ORDER BY rowid")
            out = {r[0]: {c: (math.nan if v is None and RUN_COLUMNS[c] == "REAL" else v)
                          for c, v in zip(RUN_COLUMNS, r, strict=True)} for r in cur}
            for key, name, value in self._db.execute("SELECT key, name, value FROM metrics"):
                if key not in out:  # only an edit outside slacbench leaves such a metric
                    raise ResultsError(f"results store {self.path} is damaged: metric {name!r} "
                                       f"of run {key!r}, which has no row")
                out[key][name] = math.nan if value is None else float(value)
        return out

    # -- writing --

    def add(self, row: Mapping[str, Any]) -> None:
        """Record one run (replacing an earlier row of its key) and release its claim, in one
        transaction. A cell of the wrong type (a metric that is not a number) is a
        :class:`ResultsError` and nothing is written."""
        self.add_many([row])

    def add_many(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """:meth:`add` for several rows, all in one transaction."""
        typed = [_validated(r) for r in rows]
        with self._write("write a run") as db:
            for cells, metrics in typed:
                db.execute("DELETE FROM runs WHERE key = ?", (cells["key"],))
                db.execute(f"INSERT INTO runs ({', '.join(cells)}) VALUES "
                           f"({', '.join('?' * len(cells))})", tuple(cells.values()))
                db.executemany("INSERT INTO metrics VALUES (?, ?, ?)",
                               [(cells["key"], n, v) for n, v in metrics.items()])
                db.execute("DELETE FROM claims WHERE key = ?", (cells["key"],))

    def claim(self, runs: Sequence[RunSpec], retry_failed: bool = False
              ) -> tuple[list[RunSpec], list[RunSpec]]:
        """Take on the runs without a result that no live sweep process holds.

        Returns (claimed by this process, held by another live process). Runs with a result are
        in neither list. Claims of dead processes are void and taken over.
        """
        mine: list[RunSpec] = []
        busy: list[RunSpec] = []
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())
        with self._write("claim runs") as db:
            states = {k: (s, a) for k, s, a in db.execute("SELECT key, status, artifact FROM runs")}
            holders = dict(db.execute("SELECT key, owner FROM claims"))
            alive: dict[str, bool] = {}
            for spec in runs:
                if self._done(spec, states.get(spec.key), retry_failed):
                    continue
                owner = holders.get(spec.key)
                if owner is not None and owner != self.owner:
                    if owner not in alive:
                        alive[owner] = _owner_alive(owner)
                    if alive[owner]:
                        busy.append(spec)
                        continue
                mine.append(spec)
            db.executemany("INSERT OR REPLACE INTO claims VALUES (?, ?, ?)",
                           [(s.key, self.owner, stamp) for s in mine])
        return mine, busy

    def held_elsewhere(self, spec: RunSpec) -> bool:
        """True while another live process holds a claim on the run."""
        with self._errors("read claims"):
            row = self._db.execute("SELECT owner FROM claims WHERE key = ?", (spec.key,)).fetchone()
        return row is not None and row[0] != self.owner and _owner_alive(row[0])

    def release(self) -> None:
        """Drop this process's remaining claims (runs it took on and did not record)."""
        with self._write("release claims") as db:
            db.execute("DELETE FROM claims WHERE owner = ?", (self.owner,))


# -- tables ------------------------------------------------------------------------------------

#: Columns of a DataFrame or CSV that hold text (every other column but ``seed`` is a float).
TEXT_COLUMNS = tuple(c for c, t in RUN_COLUMNS.items() if t == "TEXT")


def load_record(results: str | Path, name: str) -> RunRecord:
    """The run record named in a row's ``artifact`` column of the store ``results``."""
    return RunRecord.load(artifact_dir(results) / name)


def _frame(rows: Mapping[str, Mapping[str, Any]]) -> Any:
    import pandas as pd

    metric = sorted({k for r in rows.values() for k in r if k not in RUN_COLUMNS}
                    - set(INFO_COLUMNS))
    columns = list(ID_COLUMNS) + metric + list(INFO_COLUMNS)
    data = {}
    for c in columns:
        values = [r.get(c) for r in rows.values()]
        if c in TEXT_COLUMNS:
            data[c] = pd.Series(["" if v is None else str(v) for v in values], dtype=str)
        elif c == "seed":
            data[c] = pd.Series(values, dtype="int64")
        else:
            data[c] = pd.Series([math.nan if v is None else float(v) for v in values],
                                dtype="float64")
    return pd.DataFrame(data, columns=columns)


def read_results(path: str | Path) -> Any:
    """The results store as a pandas DataFrame: one row per run, the :data:`ID_COLUMNS`, the
    metrics (sorted) and the :data:`INFO_COLUMNS`; text columns as str, ``seed`` as int, every
    other column as float (NaN where a run has no value)."""
    with ResultsStore(path) as store:
        return _frame(store.rows())


def _is_results_csv(path: Path) -> bool:
    return first_line(path).split(",")[:len(ID_COLUMNS)] == list(ID_COLUMNS)


#: What ``export_csv`` may overwrite: a results CSV (an earlier export, or the table an older
#: slacbench wrote), and then only when every run in it is in the store exported.
RESULTS_CSV = FileKind(f"slacbench results CSV (header {','.join(ID_COLUMNS[:3])},...)",
                       _is_results_csv)


def _csv_keys(path: Path) -> set[str] | None:
    """The run keys of a results CSV, or None when it cannot be read as one."""
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            column = next(reader).index("key")
            return {cells[column] for cells in reader if len(cells) > column}
    except (OSError, UnicodeDecodeError, csv.Error, StopIteration, ValueError):
        return None


def _check_export_target(store: Path, out: Path, keys: set[str]) -> None:
    """Refuse an export onto the store (or its WAL, shared memory, journal or records), onto
    a file that is not a results CSV, or onto one holding runs the store lacks."""
    check_apart(out, [store, artifact_dir(store)])
    sidecars = {os.path.realpath(f"{store}{end}") for end in ("-wal", "-shm", "-journal")}
    if os.path.realpath(out) in sidecars:  # SQLite's own files, there or not yet
        raise ResultsError(f"output {str(out)!r} is a file of the store {str(store)!r}; choose "
                           "another output")
    check_file(out, RESULTS_CSV)
    if not out.exists():
        return
    held = _csv_keys(out)
    if held is None:
        raise ResultsError(f"output file {str(out)!r} is not a readable results CSV; refusing to "
                           "overwrite it: choose a new file or delete it")
    lost = held - keys
    if lost:
        raise ResultsError(
            f"output file {str(out)!r} holds {len(lost)} run(s) that are not in {store} (e.g. "
            f"{min(lost)}); refusing to overwrite them: bring them in with `slac results import "
            f"{store} --csv {out}` or choose a new file")


def export_csv(store: str | Path, out: str | Path) -> int:
    """Write the store's DataFrame (:func:`read_results`) as CSV (floats to full precision,
    NaN as an empty cell), atomically (:func:`slacbench.core.output.write_text`: a temporary
    beside ``out`` renamed in; a full disk is an :class:`OSError` naming ``out`` and leaves the
    earlier file); return the number of runs written. ``out`` may not be the store or one of
    its files, and an existing ``out`` is replaced only when it is a results CSV whose every run
    is in the store (an earlier export of it), so no run is lost; anything else is refused."""
    store_path, target = Path(store), Path(out)
    check_apart(target, [store_path])  # before the store is read: a CSV is no store either
    df = read_results(store_path)
    _check_export_target(store_path, target, set(df["key"]))
    write_text(target, df.to_csv(index=False, lineterminator="\n"), kind=RESULTS_CSV)
    return len(df)


def import_csv(source: str | Path, store: str | Path) -> int:
    """Add the runs of a results CSV (an export, or the table an older slacbench wrote) to a
    store, all in one transaction; return how many. A truncated line, a repeated key, a
    missing column, a non-numeric metric or a key the store already has is a
    :class:`ResultsError` naming the line, and nothing is added."""
    src = Path(source)
    if src.exists() and not src.is_dir() and not src.is_file():
        # a FIFO would wait for a writer and a device never end: refused before reading
        raise ResultsError(f"cannot read {src}: not a regular file")
    try:
        with src.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise ResultsError(f"{src} is empty")
            missing = [c for c in ID_COLUMNS if c not in header]
            if missing:
                raise ResultsError(f"{src}: missing column(s) {', '.join(missing)}")
            rows: list[dict[str, str]] = []
            first_line: dict[str, int] = {}
            for cells in reader:
                line = reader.line_num
                if len(cells) != len(header):
                    raise ResultsError(f"{src} line {line}: {len(cells)} of {len(header)} "
                                       "cells (a truncated or malformed file)")
                row = dict(zip(header, cells, strict=True))
                if row["key"] in first_line:
                    raise ResultsError(f"{src} line {line}: run {row['key']} repeats line "
                                       f"{first_line[row['key']]}")
                first_line[row["key"]] = line
                rows.append(row)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ResultsError(f"cannot read {src}: {exc}") from None
    for row, line in zip(rows, first_line.values(), strict=True):
        try:
            _validated(row)
        except ResultsError as exc:
            raise ResultsError(f"{src} line {line}: {exc}") from None
    with ResultsStore(store, create=True) as db:
        present = set(db._states()) & set(first_line)
        if present:
            key = min(present, key=first_line.__getitem__)
            raise ResultsError(f"{src} line {first_line[key]}: run {key} is already in {store}")
        db.add_many(rows)
    return len(rows)


def select(df: Any, runs: Iterable[RunSpec]) -> Any:
    """Rows of a results DataFrame belonging to the given runs (with their study name)."""
    keys = {r.key: r.study for r in runs}
    out = df[df["key"].isin(list(keys))].copy()
    out["study"] = out["key"].map(keys)
    return out
