"""Helpers shared by the subcommands: progress lines and the argparse types of numbers
(JSON output: :mod:`..files`)."""
from __future__ import annotations

import argparse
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


def finite_float(text: str) -> float:
    """argparse type of every float option: a finite number (``nan``, ``inf`` refused).

    Raises
    ------
    argparse.ArgumentTypeError
        argparse prints it as ``argument --FLAG: ...`` and exits 2.
    """
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'must be a finite number, got {text!r}')
    return value


def time_window(text: str) -> tuple[float | None, float | None]:
    """argparse type of a ``T0:T1`` window in s (either side may be empty; finite, T1 > T0)."""
    parts = str(text).split(':')
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f'expected T0:T1 in seconds, got {text!r}')
    try:
        t0, t1 = (finite_float(p) if p.strip() else None for p in parts)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f'expected T0:T1 in seconds (finite numbers), '
                                         f'got {text!r}') from None
    if t0 is not None and t1 is not None and t1 <= t0:
        raise argparse.ArgumentTypeError(f'T1 must be after T0, got {text!r}')
    return t0, t1
