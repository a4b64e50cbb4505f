"""What a command tells its user besides results: slow steps and warnings, one line each.

A command whose step may take long (a first run compiling numba kernels, simulating a long
drive, rendering images) wraps it in :func:`announce_if_slow`; the line appears only when the
step is still running after ``after`` seconds, so quick steps stay quiet. A Python warning is
printed as :func:`one_line_warning` formats it, without the source line Python would quote.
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


def one_line_warning(message: Warning | str, category: type[Warning], filename: str,
                     lineno: int, line: str | None = None) -> str:
    """A warning as one line ``warning: <message> (<category>)``, for
    :data:`warnings.formatwarning`: the default quotes the source line that warned, which
    means nothing to a user of the command line."""
    text = " ".join(str(message).split())
    return f"warning: {text} ({category.__name__})\n"
