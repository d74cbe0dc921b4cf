"""Progress of long steps on a terminal: `stage  42%  3.1 s` on stderr, only when stderr is a TTY."""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager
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


HEARTBEAT_S = 5.0  # a long stage says it is still working this often


class StageLog:
    """Stage lines with the elapsed time, `[  3.1 s] plan     planning`, on stderr as `cell demo` prints them; while
    a long stage runs (`working`), a line every `heartbeat_s` says it still does. Only on a terminal unless
    `enabled` says otherwise, so a failure's one-line reason stays first in a pipe."""

    def __init__(self, stream: TextIO | None = None, enabled: bool | None = None, clock=time.monotonic,
                 heartbeat_s: float = HEARTBEAT_S):
        self._stream = stream
        self._enabled = enabled
        self._clock = clock
        self._t0 = clock()
        self.heartbeat_s = heartbeat_s
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        if self._enabled is None:
            self._enabled = bool(getattr(self._stream or sys.stderr, "isatty", lambda: False)())
        return self._enabled

    def say(self, stage: str, message: str) -> None:
        """One line: elapsed seconds, stage, message."""
        if not self.enabled:
            return
        with self._lock:
            stream = self._stream or sys.stderr
            stream.write(f"[{self._clock() - self._t0:6.1f} s] {stage:<10} {message}\n")
            stream.flush()

    @contextmanager
    def working(self, stage: str, message: str):
        """Say `message`, then `still <message>` every heartbeat until the block ends."""
        self.say(stage, message)
        done = threading.Event()
        start = self._clock()

        def beat():
            while not done.wait(self.heartbeat_s):
                self.say(stage, f"still {message} ({self._clock() - start:.0f} s)")

        thread = threading.Thread(target=beat, daemon=True) if self.enabled else None
        if thread is not None:
            thread.start()
        try:
            yield self
        finally:
            done.set()
            if thread is not None:
                thread.join(timeout=1.0)
