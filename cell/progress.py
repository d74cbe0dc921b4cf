"""Progress of long steps on a terminal: `stage  42%  3.1 s` on stderr, only when stderr is a TTY."""

from __future__ import annotations

import sys
import time
from typing import TextIO

MIN_INTERVAL_S = 0.1  # redraw at most 10 times a second; a planner may report thousands of times


class Progress:
    """Reporter for one stage; a no-op unless the stream is a terminal. Use as a context manager."""

    def __init__(self, stage: str, stream: TextIO | None = None, enabled: bool | None = None, clock=time.monotonic):
        self.stage = stage
        self._stream = stream
        self._enabled = enabled
        self._clock = clock
        self._t0 = 0.0
        self._last_draw = -1.0
        self._width = 0

    @property
    def enabled(self) -> bool:
        if self._enabled is None:
            stream = self._stream or sys.stderr
            self._enabled = bool(getattr(stream, "isatty", lambda: False)())
        return self._enabled

    def __enter__(self) -> Progress:
        self._t0 = self._clock()
        self.update(0.0, force=True)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.update(1.0 if exc is None else None, force=True)
        if self.enabled:
            (self._stream or sys.stderr).write("\n")

    def elapsed_s(self) -> float:
        return self._clock() - self._t0

    def update(self, fraction: float | None, note: str = "", force: bool = False) -> None:
        """Report `fraction` (0..1; None = unknown) of the stage done, with an optional short note."""
        if not self.enabled:
            return
        now = self._clock()
        if not force and now - self._last_draw < MIN_INTERVAL_S:
            return
        self._last_draw = now
        pct = "  ?%" if fraction is None else f"{100 * min(max(fraction, 0.0), 1.0):3.0f}%"
        text = f"{self.stage} {pct} {now - self._t0:6.1f} s {note}".rstrip()
        stream = self._stream or sys.stderr
        # \r and padding redraw the line in place; a shorter line must erase the longer one before it
        stream.write("\r" + text.ljust(self._width))
        stream.flush()
        self._width = len(text)
