"""A small progress line for the terminal (stderr), quiet when stderr is not a TTY."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressLine:
    def __init__(self, label: str, stream: TextIO | None = None, width: int = 28) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = self.stream.isatty()
        self._last = -1.0
        self._t0 = time.monotonic()
        self._done = False

    def __call__(self, fraction: float, extra: str = "") -> None:
        fraction = min(1.0, max(0.0, fraction))
        # Without a TTY, only a few lines per run: CI logs stay readable.
        step = 0.0 if self.tty else 0.25
        if fraction < 1.0 and fraction - self._last < step:
            return
        if fraction >= 1.0 and self._done:
            return
        self._last = fraction
        filled = round(fraction * self.width)
        bar = "█" * filled + "·" * (self.width - filled)
        elapsed = time.monotonic() - self._t0
        text = f"{self.label} [{bar}] {fraction * 100:5.1f}% {elapsed:6.1f}s {extra}"
        if self.tty:
            self.stream.write("\r" + text.ljust(100)[:120])
            if fraction >= 1.0:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        if fraction >= 1.0:
            self._done = True
