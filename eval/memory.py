"""Peak memory of a block of code: how far the process's resident memory rose above its start.

:class:`PeakMemory` is a context manager around ``estimator.run``: it reads the resident set
size (RSS) at the start, then a daemon thread reads it again every :data:`SAMPLE_SECONDS`
from ``/proc/self/statm`` (one small read, no allocation tracing: ``tracemalloc`` would slow
every estimator several-fold and misses memory numba, GTSAM and other native code allocate).
So it measures any estimator, plugins included, as the operating system sees it.

On Linux the kernel also keeps the high-water mark of the RSS (``VmHWM`` in
``/proc/self/status``); it is reset at the start (writing ``5`` to ``/proc/self/clear_refs``)
when the kernel allows, so a spike shorter than the sampling interval is still caught. The
peak is the larger of the two. Without ``/proc`` (macOS) the peak is the rise of
``resource.getrusage``'s lifetime maximum, which undercounts a run whose peak stays below an
earlier one of the same process.

Before the start is read, garbage is collected and, with glibc, ``malloc_trim(0)`` hands the
heap's free pages back to the kernel: memory an earlier run of the same process freed would
otherwise be reused without raising the RSS, and a sweep worker's second run would look free.
What stays resident from earlier work (imported modules, compiled kernels, caches a library
keeps) is not counted again, so the first run of a process, which pays for them, reads higher.

Resident memory is the process's, not the estimator's alone: another thread allocating at the
same time is counted too, and memory the allocator keeps from earlier work can be reused
without showing up. The figure is the increase in MB (2^20 bytes), never negative.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import math
import os
import resource
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

#: Seconds between two reads of the resident memory.
SAMPLE_SECONDS = 0.005
#: Bytes in one MB of ``peak_memory_mb``.
MB = 2.0**20

_STATM = Path("/proc/self/statm")
_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def resident_bytes() -> float:
    """The process's resident memory now (bytes), NaN where ``/proc`` is missing."""
    try:
        return float(_STATM.read_text().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return math.nan


def _high_water_bytes() -> float:
    """The kernel's peak resident memory of the process (``VmHWM``, bytes), NaN if unknown."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) * 1024.0
    except (OSError, IndexError, ValueError):
        pass
    return math.nan


def _reset_high_water() -> bool:
    """Reset ``VmHWM`` to the current RSS; False where the kernel does not allow it."""
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        return False
    return True


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, None on other C libraries."""
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        trim: Callable[[int], int] = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    return trim


def release_free_memory() -> None:
    """Collect garbage and give the allocator's free pages back to the kernel (glibc)."""
    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _lifetime_max_bytes() -> float:
    """``getrusage``'s maximum resident set size of the process (bytes)."""
    peak = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak if sys.platform == "darwin" else peak * 1024.0  # macOS reports bytes, Linux KiB


class PeakMemory:
    """Measure the peak rise of resident memory inside a ``with`` block (module docstring).

    After the block, :attr:`peak_mb` is the rise in MB (>= 0), NaN if nothing could be read.
    interval: seconds between samples.
    """

    def __init__(self, interval: float = SAMPLE_SECONDS) -> None:
        self.interval = interval
        self.peak_mb = math.nan

    def __enter__(self) -> PeakMemory:
        self._stop = threading.Event()
        release_free_memory()
        self._start = resident_bytes()
        self._peak = self._start
        self._hwm = _reset_high_water()
        self._lifetime = _lifetime_max_bytes()
        self._thread: threading.Thread | None = None
        if math.isfinite(self._start):
            self._thread = threading.Thread(target=self._sample, daemon=True,
                                            name="slacbench-peak-memory")
            self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.wait(self.interval):
            self._peak = max(self._peak, resident_bytes())

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if not math.isfinite(self._start):  # no /proc: the lifetime maximum's rise
            self.peak_mb = max(0.0, _lifetime_max_bytes() - self._lifetime) / MB
            return
        peak = max(self._peak, resident_bytes())
        if self._hwm:
            hwm = _high_water_bytes()
            if math.isfinite(hwm):
                peak = max(peak, hwm)
        self.peak_mb = max(0.0, peak - self._start) / MB
