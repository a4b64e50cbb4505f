"""Say what a slow step does: a line on a stream once the step has run for a while.

A command whose step may take long (a first run compiling numba kernels, simulating a long
drive, rendering images) wraps it in :func:`announce_if_slow`; the line appears only when the
step is still running after ``after`` seconds, so quick steps stay quiet.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
from collections.abc import Iterator
from typing import TextIO

#: Seconds of silence after which a step says what it does.
SLOW_STEP_S = 2.0


class SlowStepNotice:
    """A timer that prints ``message`` on ``stream`` after ``after`` seconds unless
    :meth:`cancel` was called first; :attr:`printed` says whether it did."""

    def __init__(self, message: str, stream: TextIO | None = None, after: float = SLOW_STEP_S) -> None:
        self.message = message
        self.stream = stream
        self.after = after
        self.printed = False
        self._cancelled = False
        self._lock = threading.Lock()
        self._timer = threading.Timer(after if math.isfinite(after) else 0.0, self._fire)
        self._timer.daemon = True

    def start(self) -> SlowStepNotice:
        if math.isfinite(self.after):  # an infinite delay: a quiet command, never printed
            self._timer.start()
        return self

    def _fire(self) -> None:
        with self._lock:
            if self._cancelled:  # cancelled while the timer fired
                return
            stream = self.stream if self.stream is not None else sys.stderr
            print(self.message, file=stream, flush=True)
            self.printed = True

    def cancel(self) -> None:
        self._timer.cancel()
        with self._lock:
            self._cancelled = True


@contextlib.contextmanager
def announce_if_slow(message: str, stream: TextIO | None = None,
                     after: float = SLOW_STEP_S) -> Iterator[SlowStepNotice]:
    """Run the ``with`` block; print ``message`` on ``stream`` (default stderr) if it is still
    running after ``after`` seconds (s)."""
    notice = SlowStepNotice(message, stream, after).start()
    try:
        yield notice
    finally:
        notice.cancel()
