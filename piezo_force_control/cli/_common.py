"""Helpers shared by the subcommands: progress lines (JSON output: :mod:`..files`)."""
from __future__ import annotations

import math
import sys
import time


class Progress:
    """Progress lines on stderr (``[name] 40% ...``), at most one every ``interval`` s."""

    def __init__(self, name: str, interval: float = 1.0, stream=None):
        self.name = name
        self.interval = interval
        self.stream = stream or sys.stderr
        self._last = -math.inf

    def __call__(self, fraction: float, message: str = '', force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last >= self.interval or fraction >= 1.0:
            self._last = now
            print(f'[{self.name}] {100 * fraction:5.1f}% {message}'.rstrip(),
                  file=self.stream, flush=True)
