"""Running a sweep: runs go to an executor, each finished run becomes a row of the results store.

:func:`run_sweep` claims every run not yet in the results store (:mod:`slacbench.eval.store`),
submits it to a ``concurrent.futures`` executor (:func:`make_executor`: a local process pool,
or a Dask cluster's executor through ``distributed.Client(address).get_executor()``; the code
path is the same) and records each run as it finishes, in one transaction, so a killed sweep
loses no finished run, a rerun skips what is done, and two sweeps on one store run nothing
twice. Only the sweep process writes the store and the run records: workers, local or on
other machines, send back a :class:`RunOutcome`. In the worker, :func:`execute_run` loads the
recording and runs the pipeline (:func:`slacbench.eval.pipeline.run_estimator`); a run that
raises becomes a ``failed`` row with its one-line error, one the estimator declines an
``unsupported`` row. Local workers exit with the sweep process, however it ends. Each run's
randomness depends on its seed alone, so the metrics do not depend on the number of workers or
on the order runs finish in.

Workers keep the last few recordings and bounds in memory (runs sharing a recording are
submitted together), and recordings whose detections come from rendered images are saved once
per sweep under ``<artifacts>/recordings/`` and read back by later runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import multiprocessing
import os
import re
import shutil
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

from slacbench.core.errors import InputError
from slacbench.core.notice import one_line_warning
from slacbench.core.recording import Recording, RecordingError, load_recording, save_recording
from slacbench.datasets.sources import SourceSpec
from slacbench.eval.divergence import divergence_reason
from slacbench.eval.pipeline import UnsupportedRun, run_estimator, versions
from slacbench.eval.run_record import RunRecord
from slacbench.eval.store import ResultsStore, RowError, Tally, error_text, record_row

if TYPE_CHECKING:
    from slacbench.eval.bound import CramerRaoBound
    from slacbench.eval.plan import RunSpec


class ExecutorError(InputError):
    """An executor cannot be made (bad worker count, unreachable Dask scheduler)."""


def git_commit(cwd: Path | None = None) -> str:
    """HEAD of the checkout the code runs from, or '' outside git."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                             text=True, timeout=10, cwd=cwd or Path(__file__).resolve().parent)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


#: Environment variable naming the code version instead of git (see :func:`code_version`).
CODE_VERSION_ENV = "SLACBENCH_CODE_VERSION"


@functools.cache
def code_version() -> str:
    """The code a run's numbers come from, part of every run's key: ``$SLACBENCH_CODE_VERSION``
    when set (to resume a store across a commit that changes no numbers, or to give processes
    started at different times one version), else the git commit of the checkout slacbench runs
    from, else ``slacbench <version>`` when it is installed outside git. Fixed for the life of
    the process, so one sweep's keys agree; uncommitted changes are not part of it (commit, or
    start a fresh store, when they matter)."""
    pinned = os.environ.get(CODE_VERSION_ENV, "").strip()
    if pinned:
        return pinned
    commit = git_commit()
    if commit:
        return commit
    try:
        return f"slacbench {importlib.metadata.version('slacbench')}"
    except importlib.metadata.PackageNotFoundError:
        return "slacbench"


# ----------------------------------------------------------------------------------------------
# One run, in a worker process
# ----------------------------------------------------------------------------------------------

_RECORDINGS: dict[tuple[SourceSpec, int], Recording] = {}
_BOUNDS: dict[tuple[SourceSpec, int], CramerRaoBound] = {}
_CACHE_SIZE = 6


def _cached(cache: dict[Any, Any], key: Any, make: Callable[[], Any]) -> Any:
    if key not in cache:
        if len(cache) >= _CACHE_SIZE:
            cache.pop(next(iter(cache)))
        cache[key] = make()
    return cache[key]


def _load_whole(spec: SourceSpec, seed: int, cache_dir: Path | None) -> Recording:
    """``spec.load_whole(seed)``, image-derived recordings through the sweep's disk cache."""
    if spec.detections == "ideal" or cache_dir is None:
        return spec.load_whole(seed)
    ident = json.dumps([spec.source, spec.n_cameras, [list(kv) for kv in spec.scenario_set],
                        spec.detections, seed], default=str)
    path = cache_dir / hashlib.sha1(ident.encode()).hexdigest()[:16]
    if (path / "recording.json").is_file():
        with contextlib.suppress(RecordingError):
            return load_recording(path)
    recording = spec.load_whole(seed)
    tmp = cache_dir / f".{path.name}.tmp{os.getpid()}"
    save_recording(recording, tmp)
    with contextlib.suppress(OSError):  # another worker got there first: theirs is equal
        os.replace(tmp, path)
    if tmp.exists():
        shutil.rmtree(tmp, ignore_errors=True)
    return recording


def load_run_recording(spec: SourceSpec, seed: int, cache_dir: Path | None = None) -> Recording:
    """``spec.load(seed)`` through this process's recording cache (and the disk cache)."""
    whole = spec.whole()
    return spec.cut(_cached(_RECORDINGS, (whole, seed), lambda: _load_whole(whole, seed,
                                                                             cache_dir)))


def _bound_of(spec: SourceSpec, seed: int) -> Callable[[Recording], CramerRaoBound]:
    """The bound of the recording ``spec`` gives, cached: many estimators share it."""
    from slacbench.eval.bound import compute_bound

    key = (dataclasses.replace(spec, label=""), seed)
    return lambda recording: _cached(_BOUNDS, key, lambda: compute_bound(recording))


@dataclass(frozen=True)
class RunOutcome:
    """What a worker sends back for one run: its result cells (metrics, config, status, error;
    not the run's identity, which the sweep adds) and, when the spec saves its estimate, the
    run record (the sweep process writes it, so it lands beside the store on any worker)."""

    cells: Mapping[str, Any]
    record: RunRecord | None = None


def execute_run(spec: RunSpec, cache_dir: str | None = None) -> RunOutcome:
    """Run one spec and return its outcome. Never raises for a run's failure.

    cache_dir: where recordings made from rendered images are kept for later runs.
    """
    from slacbench.estimators import registry

    cells: dict[str, Any] = {"versions": json.dumps(versions(), sort_keys=True)}
    record = None
    t_start = time.perf_counter()
    try:
        recording = load_run_recording(spec.source, spec.seed,
                                       None if cache_dir is None else Path(cache_dir))
        cells["n_frames"] = recording.n_frames
        cells["duration_s"] = float(recording.timestamps[-1] - recording.timestamps[0])
        est = registry.create(spec.estimator, dict(spec.params))
        cells["config"] = json.dumps(dataclasses.asdict(est.config), sort_keys=True, default=str)
        record = run_estimator(est, recording, spec.seed, spec.source,
                               with_bound=spec.with_bound, bound_of=_bound_of(spec.source,
                                                                              spec.seed))
        cells.update(record_row(record))
        cells["status"] = "ok"
    except UnsupportedRun as exc:
        cells.update(status="unsupported", error=exc.reason[:500])
    except Exception as exc:
        cells.update(status="failed", error=error_text(exc))
        cells.setdefault("wall_seconds", time.perf_counter() - t_start)
        if os.environ.get("SLACBENCH_SWEEP_TRACEBACK"):
            traceback.print_exc()
    return RunOutcome(cells, record if spec.save_estimate and cells["status"] == "ok" else None)


# ----------------------------------------------------------------------------------------------
# Executors and the sweep loop
# ----------------------------------------------------------------------------------------------


#: Imported once by the fork server; modules that may start threads (gtsam) are left out.
_PRELOAD = ("numpy", "scipy.stats", "pandas", "slacbench.datasets.sources",
            "slacbench.datasets.simulator", "slacbench.estimators.registry",
            "slacbench.eval.pipeline", "slacbench.eval.score", "slacbench.eval.orchestration")


def _exit_when_closed(lifeline: Connection) -> None:
    """Block until the sweep process's end of ``lifeline`` closes, then end this process."""
    with contextlib.suppress(EOFError, OSError):
        while True:
            lifeline.recv_bytes()
    os._exit(1)


def _die_with_sweep(lifeline: Connection) -> None:
    """Worker initializer: the worker ends as soon as the sweep process that made it does.

    The sweep holds the only write end of ``lifeline`` and never writes; the kernel closes it
    when the sweep exits in any way (SIGKILL included), the read blocked in this thread sees
    EOF and the worker exits. With its workers gone the fork server and the resource tracker
    see their pipes close and exit too, so a killed sweep leaves no process behind.
    A warning in the worker is printed as one line (:func:`one_line_warning`).
    """
    warnings.formatwarning = one_line_warning
    threading.Thread(target=_exit_when_closed, args=(lifeline,), daemon=True,
                     name="slacbench-lifeline").start()


#: The schemes of a Dask scheduler's address that :func:`check_scheduler_address` accepts.
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")

_ADDRESS = re.compile(r"(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?"
                      r"(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(?P<port>[0-9]{1,5})")


def check_scheduler_address(address: str) -> str:
    """``address`` when it is a Dask scheduler's address ``[SCHEME://]HOST:PORT`` (scheme one
    of :data:`SCHEDULER_SCHEMES`, tcp when left out; port 1-65535), else an
    :class:`ExecutorError` saying what a valid one looks like. Nothing is connected to."""
    m = _ADDRESS.fullmatch(address.strip())
    why = ""
    if m is None:
        why = "not of the form tcp://HOST:PORT"
    elif m["scheme"] and m["scheme"].lower() not in SCHEDULER_SCHEMES:
        why = f"scheme {m['scheme']!r} is none of {', '.join(SCHEDULER_SCHEMES)}"
    elif not 1 <= int(m["port"]) <= 65535:
        why = f"port {int(m['port'])} is outside 1-65535"
    if why:
        raise ExecutorError(f"--scheduler {address!r}: {why} (the address a running `dask "
                            "scheduler` prints, e.g. tcp://10.0.0.5:8786)")
    return address.strip()


@contextlib.contextmanager
def make_executor(workers: int = 1, scheduler: str | None = None,
                  timeout: float = 20.0) -> Iterator[Executor]:
    """A local process pool with ``workers`` processes, or a Dask cluster's executor.

    scheduler: ``tcp://HOST:PORT`` of a running ``dask scheduler``; its workers must have
    slacbench installed. timeout: seconds to wait for the scheduler. Local workers exit when
    the process that made the pool does (:func:`_die_with_sweep`).
    """
    if scheduler is not None:
        scheduler = check_scheduler_address(scheduler)
        try:
            from distributed import Client
        except ImportError as exc:
            raise ExecutorError(f"--scheduler needs the 'distributed' package: {exc}") from None
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ExecutorError(f"cannot connect to Dask scheduler {scheduler}: "
                                f"{_first_line(exc)}") from None
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if workers < 1:
        raise ExecutorError(f"workers must be >= 1, got {workers}")
    # Workers fork from a single-threaded server that has imported the heavy modules once:
    # they start clean (no threads of the caller) and fast (no import per pool).
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(_PRELOAD))
    lifeline, keep_alive = ctx.Pipe(duplex=False)
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_die_with_sweep,
                                 initargs=(lifeline,)) as pool:
            yield pool
    finally:
        keep_alive.close()
        lifeline.close()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@dataclass(frozen=True)
class SweepSummary:
    """What one sweep invocation did, and how the plan's runs stand in the store after it.

    total: runs asked for; skipped: already done before; ok, failed, unsupported: finished
    this time; elsewhere: finished meanwhile by another sweep process on the same store; lost:
    to a crashed worker (no row); seconds: wall time; failures: one line per run that failed
    this time; plan: the store's tally of the runs after the sweep; divergences: one line per
    run finished this time whose estimate diverged (``diverged`` metric 1, counted in ``ok``:
    a result, not a failure, but never to be averaged with the good runs).
    """

    total: int
    skipped: int
    ok: int
    failed: int
    unsupported: int
    lost: int
    seconds: float
    failures: tuple[str, ...]
    plan: Tally
    elsewhere: int = 0
    divergences: tuple[str, ...] = ()

    @property
    def complete(self) -> bool:
        """Every run of the plan has a result and none failed, this time or before."""
        return self.plan.complete

    def line(self) -> str:
        diverged = f" ({len(self.divergences)} diverged)" if self.divergences else ""
        text = (f"{self.total} runs: {self.skipped} already done, {self.ok} ok{diverged}, "
                f"{self.failed} failed, {self.unsupported} unsupported in {self.seconds:.1f} s")
        if self.elsewhere:
            text += f"; {self.elsewhere} finished by another sweep on the same store"
        if self.lost:
            text += f"; {self.lost} lost to a crashed worker (rerun to retry)"
        earlier = self.plan.failed - self.failed
        if earlier > 0:
            text += f"; {earlier} failed run(s) recorded earlier (--retry-failed reruns them)"
        diverged_before = self.plan.diverged - len(self.divergences)
        if diverged_before > 0:
            text += f"; {diverged_before} diverged run(s) recorded earlier"
        return text


#: Seconds between looks at runs another sweep process is running.
_POLL_S = 0.5


def run_sweep(
    runs: Sequence[RunSpec],
    results: str | Path,
    executor: Executor,
    *,
    retry_failed: bool = False,
    progress: bool = True,
) -> SweepSummary:
    """Run every spec not yet in the store ``results`` on ``executor``, recording each as it
    finishes (its run record first, when the spec saves its estimate, then its row).

    Runs are claimed in the store before they are submitted; runs another live sweep process
    holds are waited for and counted as ``elsewhere`` when it records them, or claimed and run
    here when it dies without recording them. Each run is attempted at most once per call.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    counts = dict.fromkeys(("ok", "failed", "unsupported", "lost", "elsewhere"), 0)
    failures: list[str] = []
    divergences: list[str] = []
    commit = git_commit()
    with ResultsStore(results, create=True) as store:
        todo = store.todo(runs, retry_failed)
        skipped = len(runs) - len(todo)
        bar = tqdm(total=len(runs), initial=skipped, unit="run", disable=not progress,
                   dynamic_ncols=True, file=sys.stderr)
        cache = str(store.artifact_dir / "recordings")
        attempted: set[str] = set()
        waiting: list[RunSpec] = []
        futures: dict[Future[RunOutcome], RunSpec] = {}
        try:
            while todo or waiting:
                mine, busy = store.claim(todo, retry_failed)
                attempted.update(r.key for r in mine)
                # runs sharing a recording go out together, so workers' caches hit
                mine.sort(key=lambda r: (r.source.label, r.seed))
                futures = {executor.submit(execute_run, spec, cache): spec for spec in mine}
                for fut in as_completed(futures):
                    spec = futures[fut]
                    status = _record(store, spec, fut, commit, failures, divergences)
                    counts[status] += 1
                    if status != "lost":
                        bar.update(1)
                    bar.set_postfix(ok=counts["ok"], failed=counts["failed"], refresh=False)
                finished = {r.key for r in todo} - {r.key for r in mine} - {r.key for r in busy}
                counts["elsewhere"] += len(finished)  # recorded by another sweep meanwhile
                bar.update(len(finished))
                if counts["lost"]:
                    break  # the pool is broken: nothing more can run in this call
                waiting, todo = _waiting(store, waiting + busy, attempted, counts, bar)
                if waiting and not todo:
                    time.sleep(_POLL_S)
        finally:
            bar.close()
            for fut in futures:
                fut.cancel()
            store.release()
        tally = store.tally(runs)
    return SweepSummary(total=len(runs), skipped=skipped, ok=counts["ok"],
                        failed=counts["failed"], unsupported=counts["unsupported"],
                        lost=counts["lost"], seconds=time.perf_counter() - t0,
                        failures=tuple(failures), plan=tally, elsewhere=counts["elsewhere"],
                        divergences=tuple(divergences))


def _waiting(store: ResultsStore, held: Sequence[RunSpec], attempted: set[str],
             counts: dict[str, int], bar: Any) -> tuple[list[RunSpec], list[RunSpec]]:
    """Sort runs another process held: (still held, free again without a result: to run).
    Those it recorded count as ``elsewhere``; those attempted here already are dropped."""
    still: list[RunSpec] = []
    free: list[RunSpec] = []
    for spec in held:
        if store.held_elsewhere(spec):
            still.append(spec)
        elif store.done(spec):
            counts["elsewhere"] += 1
            bar.update(1)
        elif spec.key not in attempted:
            free.append(spec)
    return still, free


def _record(store: ResultsStore, spec: RunSpec, fut: Future[RunOutcome], commit: str,
            failures: list[str], divergences: list[str]) -> str:
    """Store one finished future's run (its record first) and return its status, or 'lost';
    a line for a failed run goes to ``failures``, for a diverged one to ``divergences``."""
    try:
        outcome = fut.result()
    except BrokenProcessPool:
        return "lost"
    except Exception as exc:  # the executor itself failed to run the task
        outcome = RunOutcome({"status": "failed", "error": error_text(exc)})
    row: dict[str, Any] = {**outcome.cells, **spec.id_row(), "study": spec.study,
                           "git_commit": commit,
                           "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())}
    row.setdefault("status", "failed")
    if outcome.record is not None:
        outcome.record.save(store.artifact_dir / spec.key)
        row["artifact"] = spec.key
    try:
        store.add(row)
    except RowError as exc:  # e.g. a plugin's metric that is not a number
        store.add({**spec.id_row(), "study": spec.study, "git_commit": commit,
                   "finished_at": row["finished_at"], "status": "failed",
                   "error": error_text(exc), "versions": row.get("versions", ""),
                   "config": row.get("config", "")})
        row["status"], row["error"] = "failed", error_text(exc)
    status = str(row["status"])
    if status not in ("ok", "unsupported"):
        failures.append(f"{spec.estimator} on {spec.source.label} seed {spec.seed}: "
                        f"{row.get('error', '')}")
        return "failed"
    if status == "ok" and _is_diverged(row):
        divergences.append(f"{spec.estimator} on {spec.source.label} seed {spec.seed}: "
                           f"{divergence_reason(row.get('residual_p75'))}")
    return status


def _is_diverged(row: Mapping[str, Any]) -> bool:
    value = row.get("diverged")
    return isinstance(value, (int, float)) and value > 0

